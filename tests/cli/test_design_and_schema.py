"""`ecu-runtime design` and `schema`: the acceptance numbers, JSON shape and error handling."""

from __future__ import annotations

import json
import subprocess
import sys
import tomllib

import jsonschema
import numpy as np
import pytest

from ecu_runtime.cli.main import main
from tests.conftest import ROOT, SHIPPED


def run_json(capsys, *argv: str) -> dict:
    assert main(list(argv)) == 0
    return json.loads(capsys.readouterr().out)


def test_design_json_gives_the_paper_gains(capsys):
    out = run_json(capsys, "design", "--calibration", str(SHIPPED), "--json")
    assert np.round(out["Kx"], 4).tolist() == [0.3426, 0.2944, 1.1345]
    assert round(out["Ke"], 4) == 0.1526
    assert np.round(out["Kf"], 4).tolist() == [4.0543, 3.2287, 0.6476]
    assert out["Kr"] == 2.2992
    assert out["Kr_printed_formula"] == pytest.approx(0.0, abs=1e-12)
    assert np.round(out["closed_loop_eig_abs"], 3).tolist() == [0.659, 0.728, 0.891, 0.891]
    assert out["speed_table"]["points"] == 50
    assert out["speed_table"]["max_closed_loop_radius"] < 1.0


def test_design_json_follows_a_changed_calibration(capsys, tmp_path):
    text = SHIPPED.read_text().replace("tau3_s = 0.2 ", "tau3_s = 0.3 ").replace("V = 0.0005", "V = 0.002")
    changed = tmp_path / "aged.toml"
    changed.write_text(text)
    shipped = run_json(capsys, "design", "--calibration", str(SHIPPED), "--json")
    aged = run_json(capsys, "design", "--calibration", str(changed), "--json")
    assert aged["Kf"] != shipped["Kf"]
    assert aged["Kx"] != shipped["Kx"]


def test_design_text_names_every_gain(capsys):
    assert main(["design", "--calibration", str(SHIPPED)]) == 0
    text = capsys.readouterr().out
    for label in ("A =", "B =", "Kf =", "Kx =", "Ke =", "Kr =", "|eig(", "Speed table"):
        assert label in text


def test_schema_is_a_json_schema_that_accepts_the_shipped_calibration(capsys):
    schema = run_json(capsys, "schema")
    jsonschema.Draft202012Validator.check_schema(schema)
    jsonschema.validate(tomllib.loads(SHIPPED.read_text()), schema)
    assert set(schema["properties"]) >= {"plant", "lqg", "adaptation", "references", "injector"}


def test_missing_file_is_one_clear_line_and_status_2(capsys, tmp_path):
    assert main(["design", "--calibration", str(tmp_path / "nope.toml")]) == 2
    err = capsys.readouterr().err
    assert "nope.toml" in err
    assert len(err.strip().splitlines()) == 1


def test_invalid_calibration_names_the_field(capsys, tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(SHIPPED.read_text().replace("R = 100.0", "R = -1.0"))
    assert main(["design", "--calibration", str(bad)]) == 2
    assert "lqg.R = -1.0" in capsys.readouterr().err


def test_console_entry_point_prints_no_traceback(tmp_path):
    result = subprocess.run(
        [sys.executable, "-m", "ecu_runtime.cli.main", "design", "--calibration", str(tmp_path / "x.toml")],
        capture_output=True,
        text=True,
        cwd=ROOT,
        check=False,
    )
    assert result.returncode == 2
    assert "Traceback" not in result.stderr
    assert "error" in result.stderr
