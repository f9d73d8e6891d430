"""`ecu-runtime analyze`: the acceptance verdicts on the shipped calibration and a destabilised case."""

from __future__ import annotations

import json

from ecu_runtime.cli.main import main
from tests.conftest import SHIPPED


def analyze(capsys, *extra: str) -> dict:
    assert main(["analyze", "--calibration", str(SHIPPED), "--json", *extra]) == 0
    return json.loads(capsys.readouterr().out)


def test_shipped_design_is_feasible_at_rate_bound_one(capsys):
    out = analyze(capsys, "--rate-bound", "1")
    assert out["feasible"] is True
    assert out["rate_bound"] == 1.0
    assert out["form"] == "predict-update"
    assert out["P"] is not None and len(out["P"]) == 2


def test_printed_closed_loop_is_feasible_at_rate_bound_one(capsys):
    assert analyze(capsys, "--rate-bound", "1", "--form", "printed")["feasible"] is True


def test_delta_range_widened_until_a_vertex_is_unstable_is_infeasible(capsys, tmp_path):
    # σ_BD = 1.2 stretches δ_max to 11.2: the delivered Φ is up to 12× the command the estimator
    # assumes, and the loop at that vertex diverges (ρ ≈ 1.13).
    widened = tmp_path / "widened.toml"
    widened.write_text(SHIPPED.read_text().replace("stoich_afr_blend = 9.7", "stoich_afr_blend = 1.2"))
    assert main(["analyze", "--calibration", str(widened), "--json", "--rate-bound", "0"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["delta_range"][1] > 11.0
    assert out["feasible"] is False
    assert max(out["vertex_spectral_radius"]) > 1.0
    assert out["P"] is None


def test_max_rate_bound_reports_one_for_the_shipped_design(capsys):
    out = analyze(capsys, "--max-rate-bound")
    assert out["feasible"] is True
    assert out["rate_bound"] == 1.0


def test_rate_bound_outside_unit_interval_is_an_error(capsys):
    assert main(["analyze", "--calibration", str(SHIPPED), "--rate-bound", "1.5"]) == 2
    assert "--rate-bound" in capsys.readouterr().err


def test_the_verdict_says_in_words_what_b_and_the_margin_mean(capsys):
    assert main(["analyze", "--calibration", str(SHIPPED), "--rate-bound", "0"]) == 0
    text = capsys.readouterr().out
    assert "FEASIBLE (robustly stable) at b = 0.0" in text
    assert "b is the largest change of the scheduling parameter (δ) between two samples" in text
    assert "b = 1 any variation, b = 0 frozen" in text
    assert "The margin is the smallest eigenvalue of the LMI blocks relative to P's scale" in text
    assert "below 1e-07 it is not trusted" in text


def test_gate_reports_the_shipped_calibration_passing_at_its_rate_bound(capsys):
    out = analyze(capsys, "--gate")
    assert out["passed"] is True
    assert out["rate_bound"] == 1.0
    assert out["breakpoints"] == 50
    assert out["reason"].startswith("robust-stability certificate feasible at b = 1: ")
    assert 0.08 < out["adaptation_rate"]["rate"] < 0.09 and out["adaptation_rate"]["gain"] == 0.015


def test_gate_refuses_gains_faster_than_the_rate_bound(capsys, tmp_path):
    slow_bound = tmp_path / "slow.toml"
    slow_bound.write_text(SHIPPED.read_text().replace("[adaptation]\n", "[adaptation]\nrate_bound = 0.05\n"))
    assert main(["analyze", "--calibration", str(slow_bound), "--gate"]) == 0
    text = capsys.readouterr().out
    assert "moves δ by at most 0.0882 of its range per sample" in text
    assert "REFUSED: adaptation too fast for the robust-stability certificate: Γ = 0.015 " in text


def test_gate_names_the_breakpoint_and_lmi_a_wide_alpha_interval_fails(capsys, tmp_path):
    wide = tmp_path / "wide.toml"
    wide.write_text(SHIPPED.read_text().replace("alpha_min = 0.6\n", "alpha_min = 0.23\n"))
    assert main(["analyze", "--calibration", str(wide), "--gate"]) == 0
    text = capsys.readouterr().out
    assert "δ range from the α limits: [-0.3960, 3.3478]" in text
    assert "REFUSED: robust-stability certificate infeasible at b = 1: LMI (3.5" in text
    assert "b is the largest change of the scheduling parameter (δ)" in text
