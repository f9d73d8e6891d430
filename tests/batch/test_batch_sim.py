"""`ecu-runtime batch sim` end to end on the embedded cluster, against the single `sim --json`
runs of the same combinations; the grid's parsing and its errors before any run."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from ecu_runtime.batch.grid import Sweep, combinations, parse_seeds, parse_sweep
from ecu_runtime.batch.sim_task import flatten
from ecu_runtime.batch.summary import metric_stats, percentile
from ecu_runtime.batch.targets import TARGETS
from ecu_runtime.cli.main import main
from ecu_runtime.console.commands import missing_extra

SCENARIO = str(Path(__file__).resolve().parents[1] / "replay" / "scenarios" / "switch-and-regen-20s.toml")
WALL_CLOCK = ("wall_time_s", "sim_speed_x", "timing.lateness_", "timing.execution_")
"""What depends on the machine's load, not on the simulation."""


def test_seeds_and_sweeps_parse_into_the_cartesian_grid():
    assert parse_seeds("1-3,7") == [1, 2, 3, 7]
    assert parse_sweep("adaptation.gain_regular=0.01, 0.02") == Sweep("adaptation.gain_regular", (0.01, 0.02))
    assert parse_sweep("adaptation.scheme=regular,dual-gain").values == ("regular", "dual-gain")
    assert parse_sweep("a.b=[1, 2],[3, 4]").values == ([1, 2], [3, 4])
    grid = combinations([Sweep("a.x", (1, 2)), Sweep("a.y", ("p", "q", "r"))])
    assert grid[:2] == [{"a.x": 1, "a.y": "p"}, {"a.x": 1, "a.y": "q"}] and len(grid) == 6
    assert combinations([]) == [{}]


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("5-1", "'5-1' is not a range of seeds >= 0, first <= last"),
        ("1,x", "'x' is not a seed or a range FIRST-LAST"),
        ("1-3,2", "seed 2 is listed twice"),
    ],
)
def test_bad_seeds_are_one_line_errors(text, message):
    with pytest.raises(ValueError, match=message):
        parse_seeds(text)


def test_a_bad_value_is_refused_before_any_run(tmp_path, capsys):
    out = tmp_path / "out"
    line = ["batch", "sim", "--scenario", SCENARIO, "--seeds", "1", "--out", str(out)]
    assert main([*line, "--set", "adaptation.gain_regular=0.01,-1"]) == 2
    assert (
        capsys.readouterr()
        .err.strip()
        .endswith("with --set adaptation.gain_regular=-1: adaptation.gain_regular = -1: must be >= 0")
    )
    assert main([*line, "--set", "adaptation.nope=1,2"]) == 2
    assert "adaptation.nope: unknown parameter" in capsys.readouterr().err
    assert main([*line, "--set", "a.b=1,1"]) == 2
    assert "the value 1 is listed twice" in capsys.readouterr().err
    assert main([*line, "--scheme", "regular", "--set", "adaptation.scheme=dual-gain"]) == 2
    assert "give the schemes once" in capsys.readouterr().err
    assert main([*line[:3], "knock-matrix", *line[4:]]) == 2
    assert "knock-matrix: a knock test matrix" in capsys.readouterr().err
    assert not out.exists()


def test_a_missing_extra_names_the_batch_extra():
    error = ModuleNotFoundError("No module named 'distributed'", name="distributed")
    assert missing_extra(error) == "needs distributed: pip install 'ecu-runtime[batch]'"


def test_summary_statistics_worst_and_targets():
    assert percentile([3.0, 1.0, 2.0, 10.0], 95) == pytest.approx(np.percentile([3, 1, 2, 10], 95))
    runs = [{"error": None, "sim_speed_x": v, "alpha_settle_time_s": s} for v, s in ((300, 5.0), (150, None))]
    assert metric_stats("sim_speed_x", runs)["worst"] == 150
    settle = metric_stats("alpha_settle_time_s", runs)
    assert (settle["worst"], settle["missing"], settle["median"]) == (None, 1, 5.0)
    reach = next(t for t in TARGETS if t.metric == "alpha_reach_time_s")
    assert reach.met({"error": None, "fuel_switch_s": 9.0, "alpha_reach_time_s": 6.5}) is True
    assert reach.met({"error": None, "fuel_switch_s": 9.0, "alpha_reach_time_s": None}) is False
    assert reach.met({"error": None, "fuel_switch_s": None, "alpha_reach_time_s": None}) is None
    assert reach.met({"error": "ValueError: x", "fuel_switch_s": None}) is False


def single_run(gain: float, seed: int, capsys) -> dict:
    line = ["sim", "--scenario", SCENARIO, "--set", f"adaptation.gain_regular={gain}", "--seed", str(seed)]
    assert main([*line, "--json"]) == 0
    return flatten(json.loads(capsys.readouterr().out))


def deterministic(metrics: dict) -> dict:
    return {k: v for k, v in metrics.items() if not k.startswith(WALL_CLOCK) and k != "scenario"}


def test_batch_sim_rows_and_summary_equal_the_single_sim_runs(tmp_path, capsys):
    out = tmp_path / "out"
    line = ["batch", "sim", "--scenario", SCENARIO, "--seeds", "6-7", "--out", str(out), "--workers", "2"]
    assert main([*line, "--set", "adaptation.gain_regular=0.01,0.02"]) == 0
    printed = capsys.readouterr().out
    assert f"scenario={SCENARIO} adaptation.gain_regular=0.01: 2 runs" in printed
    assert "target alpha_reach_time_s <= 7: " in printed
    plot = out / "alpha_settle_time_s-vs-adaptation.gain_regular.png"
    for path in (out / "results.parquet", out / "results.csv", out / "summary.json", plot):
        assert f"wrote {path}" in printed and path.stat().st_size > 0

    rows = pq.read_table(out / "results.parquet").to_pylist()
    assert [(r["adaptation.gain_regular"], r["seed"]) for r in rows] == [
        (0.01, 6),
        (0.01, 7),
        (0.02, 6),
        (0.02, 7),
    ]
    singles = {(g, s): single_run(g, s, capsys) for g in (0.01, 0.02) for s in (6, 7)}
    for row in rows:
        assert row["error"] is None and row["scenario"] == SCENARIO
        single = singles[row["adaptation.gain_regular"], row["seed"]]
        assert deterministic({k: row[k] for k in single}) == deterministic(single)
    assert len((out / "results.csv").read_text().splitlines()) == 5

    sets = json.loads((out / "summary.json").read_text())["sets"]
    assert [s["parameters"]["adaptation.gain_regular"] for s in sets] == [0.01, 0.02]
    for entry in sets:
        gain = entry["parameters"]["adaptation.gain_regular"]
        values = [singles[gain, seed]["lambda_mad"] for seed in (6, 7)]
        assert entry["metrics"]["lambda_mad"]["median"] == pytest.approx(np.median(values))
        assert entry["metrics"]["lambda_mad"]["worst"] == max(values)
        met = next(t for t in entry["targets"] if t["target"] == "alpha_reach_time_s <= 7")
        assert met["met"] == sum(singles[gain, s]["alpha_reach_time_s"] <= 7 for s in (6, 7))

    # the same batch again: every run is in --out, nothing runs (the scheduler named is never reached)
    again = [*line[:-2], "--set", "adaptation.gain_regular=0.01,0.02", "--scheduler", "tcp://127.0.0.1:9"]
    assert main(again) == 0
    assert "4 of 4 runs already in" in capsys.readouterr().err
    # another batch into the same --out: refused in one line
    assert main([*line, "--set", "adaptation.gain_regular=0.03"]) == 2
    assert "holds another batch" in capsys.readouterr().err
