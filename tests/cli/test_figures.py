"""What `sim --out` and `replay --out` draw and say they wrote: the scenario's fault windows and
the settle time on the sim figure, the knock-matrix figure, the logged live ECU over a replay, and
no truth lines for a rig log without HIL_TRUTH."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import pytest
from matplotlib.figure import Figure

import hil_sim
from ecu_runtime.calibration import load_calibration
from ecu_runtime.can.contract import load_contract
from ecu_runtime.cli.main import main
from ecu_runtime.cli.sim_cmd import DEFAULT_CALIBRATION
from ecu_runtime.console.outputs import MANIFEST
from ecu_runtime.simulation import plots
from ecu_runtime.simulation.capture import Capture, capture_scenario

from ..simulation.test_knock_sim import SMALL_MATRIX


@pytest.fixture
def drawn(monkeypatch: pytest.MonkeyPatch) -> list[Figure]:
    """The figures `plot_run` returns while a command runs (it is imported at drawing time)."""
    figures: list[Figure] = []
    real: Callable[..., Figure] = plots.plot_run

    def keep(*args: object, **kwargs: object) -> Figure:
        figures.append(real(*args, **kwargs))
        return figures[-1]

    monkeypatch.setattr(plots, "plot_run", keep)
    return figures


def legend_labels(figure: Figure) -> set[str]:
    return {text.get_text() for ax in figure.axes if ax.get_legend() for text in ax.get_legend().get_texts()}


def annotations(figure: Figure) -> set[str]:
    return {text.get_text() for ax in figure.axes for text in ax.texts}


def wrote(stdout: str) -> list[str]:
    return [line.removeprefix("wrote ") for line in stdout.splitlines() if line.startswith("wrote ")]


def test_sim_shades_and_names_the_scenarios_fault_windows(tmp_path: Path, drawn: list[Figure], capsys):
    assert main(["sim", "--scenario", "limp-faults", "--out", str(tmp_path)]) == 0
    (figure,) = drawn
    kinds = {fault.kind for fault in hil_sim.load_scenario("limp-faults").faults}
    assert kinds == {"lambda_fault", "maf_silent", "lambda_bad_checksum"}
    assert kinds <= annotations(figure)
    assert "fault window (scenario)" in legend_labels(figure)
    written = [str(tmp_path / n) for n in ("afr.png", "trace.mf4", "metrics.json")]
    assert wrote(capsys.readouterr().out) == written
    assert json.loads((tmp_path / "metrics.json").read_text())["outputs"] == {
        "plots": [str(tmp_path / "afr.png")],
        "trace": str(tmp_path / "trace.mf4"),
    }


def test_sim_marks_when_alpha_settled_on_the_runs_clock(tmp_path: Path, drawn: list[Figure], capsys):
    assert main(["sim", "--scenario", "fuel-switch-step", "--out", str(tmp_path)]) == 0
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    settled = metrics["fuel_switch_s"] + metrics["alpha_settle_time_s"]
    (figure,) = drawn
    assert f"settled (2 %) at {settled:.1f} s" in legend_labels(figure)
    text = capsys.readouterr().out
    assert f"fuel switch at                {metrics['fuel_switch_s']:.2f} s from the start" in text
    assert f"{metrics['alpha_settle_time_s']:.2f} s after the fuel switch (at {settled:.2f} s)" in text


def test_sim_of_the_knock_matrix_writes_its_figure(tmp_path: Path, capsys):
    shipped = Path(hil_sim.__file__).parent / "scenarios" / "knock-matrix.toml"
    text = shipped.read_text()
    scenario = tmp_path / "small-matrix.toml"
    scenario.write_text(text[: text.index("[matrix]")] + SMALL_MATRIX)
    out = tmp_path / "out"
    assert main(["sim", "--scenario", str(scenario), "--out", str(out)]) == 0
    assert (out / "knock-matrix.png").stat().st_size > 10_000
    assert json.loads((out / MANIFEST).read_text())["files"] == ["knock-matrix.png", "metrics.json"]
    assert wrote(capsys.readouterr().out) == [str(out / "knock-matrix.png"), str(out / "metrics.json")]


def test_sim_of_a_diesel_scenario_prints_its_knock_results(tmp_path: Path, capsys):
    scenario = tmp_path / "short-diesel.toml"
    shipped = Path(hil_sim.__file__).parent / "scenarios" / "diesel-blend-switch.toml"
    scenario.write_text(shipped.read_text().replace("duration_s = 60.0", "duration_s = 3.0"))
    assert main(["sim", "--scenario", str(scenario), "--out", str(tmp_path / "out")]) == 0
    text = capsys.readouterr().out
    knock = json.loads((tmp_path / "out" / "metrics.json").read_text())["knock"]
    assert (
        f"{knock['cycles']} ({knock['valid_cycles']} valid, MFB75 found in {knock['detected_cycles']})"
        in text
    )
    assert f"MFB75 MAD                     {knock['mfb75_mad_deg']:.2f}°" in text
    assert f"{knock['knock_int_mean']:.2f} V·°" in text


@pytest.fixture(scope="module")
def live_log(tmp_path_factory: pytest.TempPathFactory) -> Capture:
    path = tmp_path_factory.mktemp("capture") / "steady.log"
    return capture_scenario(
        load_calibration(DEFAULT_CALIBRATION), hil_sim.load_scenario("steady-gasoline"), path
    )


def test_a_replay_draws_the_logged_live_ecu_over_the_replayed_one(
    live_log: Capture, tmp_path: Path, drawn: list[Figure], capsys
):
    out = tmp_path / "out"
    assert main(["replay", str(live_log.path), "--out", str(out)]) == 0
    (figure,) = drawn
    labels = legend_labels(figure)
    assert {"α̂ (live ECU)", "pulse (live ECU)", "α̂ (ECU)", "pulse (ECU)"} <= labels
    assert {"α true", "λ true (exhaust)"} <= labels  # the virtual engine's HIL_TRUTH is in this log
    assert wrote(capsys.readouterr().out) == [
        str(out / n) for n in ("replay.log", "afr.png", "trace.mf4", "metrics.json")
    ]


def test_a_rig_log_without_truth_draws_no_truth(live_log: Capture, tmp_path: Path, drawn: list[Figure]):
    truth = f" {load_contract().get_message_by_name('HIL_TRUTH').frame_id:03X}#"
    rig = tmp_path / "rig.log"
    lines = live_log.path.read_text().splitlines(keepends=True)
    rig.write_text("".join(line for line in lines if truth not in line))
    assert len(rig.read_text().splitlines()) < len(lines)
    assert main(["replay", str(rig), "--out", str(tmp_path / "out")]) in (0, 3)
    (figure,) = drawn
    labels = legend_labels(figure)
    assert "α̂ (live ECU)" in labels
    assert not {"α true", "λ true (exhaust)", "±2 % of α"} & labels
    assert {"speed the ECU used", "air the ECU used (MAF, else estimate)"} <= labels  # from the log's frames
