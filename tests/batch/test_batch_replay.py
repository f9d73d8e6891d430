"""`ecu-runtime batch replay`: a calibration's replay of rig logs against the live ECU and a baseline."""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import pyarrow.parquet as pq
import pytest

import hil_sim
from ecu_runtime.batch.replay_task import replay_args, replay_row
from ecu_runtime.batch.tolerances import TOLERANCES, exceedances, with_overrides
from ecu_runtime.calibration import Calibration, with_updates
from ecu_runtime.cli.main import main
from ecu_runtime.simulation.capture import capture_scenario

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = ROOT / "tests" / "replay" / "scenarios" / "switch-and-regen-20s.toml"
SHIPPED = ROOT / "calibrations" / "lean_burn_e85.toml"
FASTER_ADAPTATION = {"adaptation.gain_regular": 0.03}
"""Twice the shipped gain: α̂ follows the E85 step faster, so the commands differ from 1 s on."""


@pytest.fixture(scope="module")
def rig_log(calibration: Calibration, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 20 s rig log (regeneration, fuel step, LAMBDA faults) of the shipped calibration's ECU."""
    path = tmp_path_factory.mktemp("rig") / "switch-and-regen.log"
    capture_scenario(calibration, hil_sim.load_scenario(str(SCENARIO)), path)
    return path


def test_the_baseline_itself_as_new_calibration_differs_in_nothing(
    rig_log: Path, calibration: Calibration
) -> None:
    row = replay_row(replay_args(rig_log, calibration, calibration))
    assert row["new_live_commands_equal_pct"] == 100.0 and row["baseline_live_commands_equal_pct"] == 100.0
    assert row["new_live_alpha_hat_max_abs_diff"] == 0.0
    assert row["diff_releases"] == 800 and row["diff_commands_equal_pct"] == 100.0
    assert row["diff_alpha_hat_max_abs_diff"] == 0.0 and row["diff_pulse_max_abs_diff_ms"] == 0.0
    assert row["diff_first_command_difference_s"] is None and row["diff_first_mode_difference"] is None
    assert [run[0] for run in row["new_modes"]] == [
        "INIT", "OPEN_LOOP", "REGEN", "OPEN_LOOP", "LIMP", "OPEN_LOOP", "LIMP", "OPEN_LOOP"
    ]  # fmt: skip
    assert row["new_modes"] == row["baseline_modes"]
    assert row["new_limp_s"] == row["baseline_limp_s"] > 0 and row["diff_limp_increase_s"] == 0.0
    assert exceedances(row) == []
    json.dumps(row)  # plain data, as a task's result must be


def test_a_changed_calibration_differs_from_the_baseline_and_a_tight_tolerance_flags_it(
    rig_log: Path, calibration: Calibration
) -> None:
    row = replay_row(replay_args(rig_log, with_updates(calibration, FASTER_ADAPTATION), calibration))
    assert row["baseline_live_commands_equal_pct"] == 100.0  # the baseline reproduces the rig
    assert row["diff_commands_equal_pct"] < 50.0
    assert row["diff_first_command_difference_s"] == pytest.approx(1.05)
    assert row["diff_alpha_hat_max_abs_diff"] > 0.05 and row["diff_alpha_hat_mean_abs_diff"] > 0.0
    assert row["diff_pulse_max_abs_diff_ms"] > 0.05 and row["diff_pulse_mean_abs_diff_ms"] > 0.0
    flagged = {e.tolerance: e for e in exceedances(row)}
    assert set(flagged) == {"alpha_hat_max_abs_diff", "pulse_max_abs_diff_ms"}
    assert flagged["alpha_hat_max_abs_diff"].describe() == (
        f"{rig_log}: alpha_hat_max_abs_diff = {row['diff_alpha_hat_max_abs_diff']:.6g} (limit <= 0.02)"
    )
    loose = with_overrides(["alpha_hat_max_abs_diff=0.5", "pulse_max_abs_diff_ms=1"])
    assert exceedances(row, loose) == []


def test_without_a_baseline_the_row_is_what_replay_json_reports_and_is_judged_against_the_live_ecu(
    rig_log: Path, calibration: Calibration, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    changed = with_updates(calibration, FASTER_ADAPTATION)
    row = replay_row(replay_args(rig_log, changed))
    assert not any(name.startswith(("diff_", "baseline_")) for name in row)
    cal_file = tmp_path / "faster.toml"
    cal_file.write_text(SHIPPED.read_text().replace("gain_regular = 0.015", "gain_regular = 0.03"))
    assert main(["replay", str(rig_log), "--calibration", str(cal_file), "--json"]) == 3
    live = json.loads(capsys.readouterr().out)["live"]
    assert row["new_live_commands_equal_pct"] == 100 * live["command_agreement"] < 99.0
    assert row["new_live_alpha_hat_max_abs_diff"] == live["alpha_hat_max_abs_diff"]
    assert row["new_live_first_difference_s"] == live["first_difference_s"]
    assert {e.tolerance for e in exceedances(row)} == {
        "live_commands_equal_pct",
        "live_alpha_hat_max_abs_diff",
    }


def test_a_log_sent_as_bytes_gives_the_row_of_the_log_by_path(
    rig_log: Path, calibration: Calibration
) -> None:
    by_path = replay_row(replay_args(rig_log, calibration, calibration))
    by_bytes = replay_row(replay_args(rig_log, calibration, calibration, send_bytes=True))
    assert by_bytes == by_path


def test_a_corrupt_log_raises_one_line_naming_it(tmp_path: Path, calibration: Calibration) -> None:
    garbage = tmp_path / "garbage.log"
    garbage.write_bytes(bytes(range(256)) * 8)
    for args in (replay_args(garbage, calibration), replay_args(garbage, calibration, send_bytes=True)):
        with pytest.raises(ValueError) as raised:
            replay_row(args)
        assert str(raised.value).startswith(f"{garbage}: ") and "\n" not in str(raised.value)
        assert "ecu-batch-" not in str(raised.value)  # the log as sent, not the worker's copy


def test_an_error_row_fails_the_gate_by_itself() -> None:
    row = {"key": "a.log", "log": "a.log", "error": "LogFileError: a.log: empty file"}
    (found,) = exceedances(row)
    assert found.describe() == "a.log: error: LogFileError: a.log: empty file"


def test_tolerance_overrides_are_checked_in_one_line() -> None:
    assert with_overrides([]) == TOLERANCES
    assert with_overrides(["limp_increase_s=0.5"])[4].limit == 0.5
    for text, message in (
        ("alpha=1", "NAME one of live_commands_equal_pct, "),
        ("limp_increase_s", "expected NAME=VALUE"),
        ("limp_increase_s=abc", "'abc' is not a number"),
        ("limp_increase_s=nan", "must be finite"),
    ):
        with pytest.raises(ValueError, match=message):
            with_overrides([text])


def batch_replay(argv: list[str]) -> int:
    return main(["batch", "replay", *argv])


@pytest.fixture
def calibrations(tmp_path: Path) -> tuple[Path, Path]:
    """The shipped calibration (the rig's) and one with twice its adaptation gain."""
    faster = tmp_path / "faster.toml"
    faster.write_text(SHIPPED.read_text().replace("gain_regular = 0.015", "gain_regular = 0.03"))
    return faster, SHIPPED


def test_the_command_over_a_directory_and_a_glob_on_two_workers_gates_and_resumes(
    rig_log: Path, tmp_path: Path, calibrations: tuple[Path, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    rig, more = tmp_path / "rig", tmp_path / "more"
    rig.mkdir()
    more.mkdir()
    shutil.copy(rig_log, rig / "run1.log")
    (rig / "notes.txt").write_text("not a log: a directory gives only its logs")
    shutil.copy(rig_log, more / "run2.log")
    (more / "garbage.log").write_bytes(bytes(range(256)) * 8)
    new, baseline = (str(p) for p in calibrations)
    out = tmp_path / "out"
    common = ["--calibration", new, "--baseline-calibration", baseline, "--out", str(out)]
    assert batch_replay([str(rig), str(more / "*.log"), *common, "--workers", "2"]) == 1
    printed = capsys.readouterr().out
    lines = printed.splitlines()
    garbage, run1, run2 = (str(more / "garbage.log"), str(rig / "run1.log"), str(more / "run2.log"))
    assert lines[0].split()[:3] == ["log", "live", "eq"]
    verdicts = {line.split()[0]: line.split()[-1] for line in lines[1:4]}
    assert verdicts == {run1: "pulse_max_abs_diff_ms", run2: "pulse_max_abs_diff_ms", garbage: "error"}
    beyond = lines[lines.index("beyond tolerances (3 of 3 logs):") + 1 :]
    assert f"  {run1}: alpha_hat_max_abs_diff = " in beyond[0] and beyond[0].endswith("(limit <= 0.02)")
    errors = [line for line in beyond if line.startswith(f"  {garbage}: error: ")]
    assert len(errors) == 1
    assert errors[0].startswith(f"  {garbage}: error: LogFileError: {garbage}: not a candump log")
    table = pq.read_table(out / "results.parquet").to_pylist()
    assert [row["log"] for row in table] == [run1, garbage, run2]  # the arguments' order, a glob's sorted
    with (out / "results.csv").open() as file:
        assert [row["log"] for row in csv.DictReader(file)] == [run1, garbage, run2]
    assert table[0]["diff_alpha_hat_max_abs_diff"] == table[2]["diff_alpha_hat_max_abs_diff"] > 0.02
    assert table[1]["error"].startswith("LogFileError: ") and table[1]["diff_releases"] is None
    assert json.loads(table[0]["new_modes"])[0][0] == "INIT"
    summary = json.loads((out / "summary.json").read_text())
    assert (summary["logs"], summary["errors"], summary["passed"]) == (3, 1, False)

    # The same --out again, the two logs alone and looser limits: nothing runs again, exit 0.
    loose = ["--tolerance", "alpha_hat_max_abs_diff=0.5", "--tolerance", "pulse_max_abs_diff_ms=1"]
    assert batch_replay([str(rig), str(more / "run2.log"), *common, *loose]) == 0
    assert capsys.readouterr().out.splitlines()[-1] == "all 2 logs within tolerances"
    assert json.loads((out / "summary.json").read_text())["passed"]


@pytest.mark.parametrize(
    ("logs", "extra", "message"),
    [
        (["{tmp}/none"], [], "no such log file or directory: {tmp}/none"),
        (["{tmp}/empty"], [], "{tmp}/empty: no log in it"),
        (["{tmp}/*.blf"], [], "no file matches {tmp}/*.blf"),
        (["{log}"], ["--tolerance", "pulse=1"], "--tolerance pulse=1: expected NAME=VALUE"),
        (["{log}"], ["--calibration", "{tmp}/bad.toml"], "must be < 3"),
    ],
)
def test_bad_input_is_one_line_and_exit_status_2_before_any_task(
    rig_log: Path,
    tmp_path: Path,
    logs: list[str],
    extra: list[str],
    message: str,
    capsys: pytest.CaptureFixture[str],
) -> None:
    (tmp_path / "empty").mkdir()
    (tmp_path / "bad.toml").write_text(
        SHIPPED.read_text().replace("open_loop_lambda = 1.3", "open_loop_lambda = 9")
    )
    fill = {"tmp": str(tmp_path), "log": str(rig_log)}
    argv = [s.format(**fill) for s in [*logs, "--calibration", str(SHIPPED), "--out", "{tmp}/out", *extra]]
    assert batch_replay(argv) == 2
    (line,) = capsys.readouterr().err.splitlines()
    assert line.startswith("ecu-runtime batch: error: ") and message.format(**fill) in line
    assert not (tmp_path / "out").exists()


def test_logs_sent_to_an_existing_cluster_give_the_rows_of_logs_by_path(
    rig_log: Path,
    tmp_path: Path,
    calibrations: tuple[Path, Path],
    shared_cluster: str,
    capsys: pytest.CaptureFixture[str],
) -> None:
    new, baseline = (str(p) for p in calibrations)
    common = [str(rig_log), "--calibration", new, "--baseline-calibration", baseline]
    cluster = ["--scheduler", shared_cluster]
    assert batch_replay([*common, "--out", str(tmp_path / "sent"), "--send-logs", *cluster]) == 1
    assert batch_replay([*common, "--out", str(tmp_path / "paths"), *cluster]) == 1
    capsys.readouterr()
    sent, by_path = (pq.read_table(tmp_path / d / "results.parquet").to_pylist() for d in ("sent", "paths"))
    engine_columns = ("worker", "seconds")
    assert [{k: v for k, v in row.items() if k not in engine_columns} for row in sent] == [
        {k: v for k, v in row.items() if k not in engine_columns} for row in by_path
    ]
