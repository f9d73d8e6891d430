"""`ecu-runtime sim`: the main job's JSON metrics, files and errors."""

from __future__ import annotations

import json
from pathlib import Path

from ecu_runtime.cli.main import main

ROOT = Path(__file__).resolve().parents[2]

REQUIRED = (
    "alpha_settle_time_s",
    "alpha_error_mad",
    "lambda_mad",
    "lambda_mad_regen",
    "deadline_misses",
    "sim_speed_x",
)


def test_sim_json_has_the_required_metrics(capsys):
    assert main(["sim", "--scenario", "steady-gasoline", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(REQUIRED) <= set(out)
    assert out["scenario"] == "steady-gasoline"
    assert out["deadline_misses"] == 0
    assert out["sim_speed_x"] > 1.0


def test_sim_writes_plots_and_metrics(tmp_path, capsys):
    assert (
        main(["sim", "--scenario", "steady-gasoline", "--scheme", "dual-gain", "--out", str(tmp_path)]) == 0
    )
    assert "lambda MAD" in capsys.readouterr().out
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["scheme"] == "dual-gain"
    assert (tmp_path / "afr.png").stat().st_size > 10_000


def test_unknown_scenario_is_a_clear_error(capsys):
    assert main(["sim", "--scenario", "no-such-scenario"]) == 2
    err = capsys.readouterr().err
    assert "no-such-scenario" in err and len(err.strip().splitlines()) == 1


def test_set_overrides_a_calibration_parameter(capsys):
    args = ["sim", "--scenario", "steady-gasoline", "--json", "--transport", "virtual"]
    assert (
        main([*args, "--set", "references.open_loop_lambda=1.25", "--set", "adaptation.scheme=scheduled"])
        == 0
    )
    out = json.loads(capsys.readouterr().out)
    assert out["scheme"] == "scheduled"
    assert out["transport"] == "virtual"


def test_set_with_an_invalid_value_is_a_one_line_error(capsys):
    assert main(["sim", "--scenario", "steady-gasoline", "--set", "adaptation.gain_regular=-1"]) == 2
    err = capsys.readouterr().err
    assert "adaptation.gain_regular = -1: must be >= 0" in err and len(err.strip().splitlines()) == 1


def test_json_output_has_no_nan_literals(capsys):
    """A metric that does not exist (no fuel switch here) is null, not the invalid literal NaN."""
    assert main(["sim", "--scenario", "steady-gasoline", "--json"]) == 0
    text = capsys.readouterr().out
    assert "NaN" not in text and "Infinity" not in text
    assert json.loads(text)["alpha_settle_time_s"] is None


def test_sim_out_must_be_new_or_empty_and_force_leaves_no_stale_file(tmp_path, capsys):
    """A diesel run's knock.png must not stay beside a later gasoline run's plots; the user's
    own files stay, and without --force nothing is touched."""
    out = tmp_path / "out"
    out.mkdir()
    (out / "knock.png").write_bytes(b"of an earlier diesel run")
    (out / "notes.txt").write_text("mine")
    argv = ["sim", "--scenario", "steady-gasoline", "--out", str(out)]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "not empty (knock.png, notes.txt); choose a new directory or pass --force" in err
    assert len(err.splitlines()) == 1 and (out / "knock.png").read_bytes() == b"of an earlier diesel run"
    assert main([*argv, "--force"]) == 0
    names = {p.name for p in out.iterdir()}
    assert names == {"afr.png", "metrics.json", "trace.mf4", "notes.txt", ".ecu-runtime-outputs.json"}


def test_sim_refuses_an_out_directory_holding_its_calibration_as_an_output_name(tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    calibration = out / "metrics.json"  # an input that an output would replace
    calibration.write_bytes((ROOT / "calibrations" / "lean_burn_e85.toml").read_bytes())
    argv = ["sim", "--scenario", "steady-gasoline", "--calibration", str(calibration), "--out", str(out)]
    assert main([*argv, "--force"]) == 2
    assert "is this command's input" in capsys.readouterr().err
    assert calibration.read_bytes() == (ROOT / "calibrations" / "lean_burn_e85.toml").read_bytes()
