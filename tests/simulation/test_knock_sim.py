"""The diesel engine with both ECU tasks in lockstep, and the knock test matrix (Tables 4-2, 4-3)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import hil_sim
from ecu_runtime.calibration import Calibration, load_calibration, with_updates
from ecu_runtime.cli.main import main
from ecu_runtime.cli.sim_cmd import DEFAULT_DIESEL_CALIBRATION
from ecu_runtime.simulation.knock_matrix import matrix_tests, run_matrix
from ecu_runtime.simulation.lockstep import run_scenario

SMALL_MATRIX = """
[matrix]
speeds_rpm = [1500.0]
biodiesel_percent = [0.0, 100.0]
cycles = 6
settle_cycles = 2
injections = [{ main_timing_deg_btdc = 10.0, main_pulse_ms = 0.5 }]
"""


@pytest.fixture(scope="module")
def diesel() -> Calibration:
    return load_calibration(DEFAULT_DIESEL_CALIBRATION)


@pytest.fixture
def small_matrix(tmp_path: Path) -> Path:
    shipped = Path(hil_sim.__file__).parent / "scenarios" / "knock-matrix.toml"
    text = shipped.read_text()
    path = tmp_path / "small-matrix.toml"
    path.write_text(text[: text.index("[matrix]")] + SMALL_MATRIX)
    return path


def test_the_knock_task_answers_every_cycle_beside_the_afr_loop(diesel: Calibration) -> None:
    scenario = hil_sim.load_scenario("diesel-blend-switch").model_copy(update={"duration_s": 24.0})
    result = run_scenario(diesel, scenario)
    knock = result.knock
    assert knock is not None
    assert knock.valid[:-1].all()  # the last window may still be on its way when the run ends
    assert np.isfinite(knock.knock_int[:-1]).all()
    assert result.task_faults == 0 and result.metrics.deadline_misses == 0
    t, alpha_hat = result.trace.t, result.trace.alpha_hat
    # B0 -> B100 at 20 s: α̂ heads for 12.5/14.5 = 0.862 (slowly: at λ 2.9 the regressor is small)
    assert alpha_hat[t > 23.9].mean() < alpha_hat[(t > 19.0) & (t < 20.0)].mean() - 0.01
    examples = result.knock_examples
    assert examples and examples[-1].result.knock_int_ca.size == 50
    # the trace keeps every cycle's KnockIntCA (what the calibration fit reads), NaN where invalid
    assert knock.first_deg == -10 and knock.knock_int_ca.shape == (knock.cycle.size, 50)
    assert np.isfinite(knock.knock_int_ca[knock.valid]).all()
    assert np.isnan(knock.knock_int_ca[~knock.valid]).all()
    np.testing.assert_allclose(
        knock.knock_int_ca[knock.valid][:, 10:30].sum(axis=1), knock.knock_int[knock.valid]
    )


def test_the_matrix_runs_every_blend_speed_injection_with_its_own_seed(
    diesel: Calibration, small_matrix
) -> None:
    scenario = hil_sim.load_scenario(small_matrix)
    result = run_matrix(diesel, scenario)
    assert [(r.test.speed_rpm, r.test.biodiesel_percent) for r in result.rows] == [
        (1500.0, 0.0),
        (1500.0, 100.0),
    ]
    assert [r.cycles for r in result.rows] == [6, 6]
    b0, b100 = result.rows
    assert b100.mfb75_true_mean_deg < b0.mfb75_true_mean_deg  # B100 burns earlier
    assert b100.knock_int_mean > b0.knock_int_mean  # and knocks more (Table 4-3)
    assert len(matrix_tests(scenario)) == 2


def test_knock_matrix_meets_the_acceptance_figures_with_the_shipped_calibration(diesel: Calibration) -> None:
    """The acceptance figures of docs/knock.md on the whole matrix (30 tests × 40 cycles on the
    matrix's own seeds, ≈ 8 s), with the shipped calibration fitted on other seeds by
    tools/fit_knock_calibration.py."""
    result = run_matrix(diesel, hil_sim.load_scenario("knock-matrix"))
    assert len(result.rows) == 30 and {r.cycles for r in result.rows} == {40}
    assert result.detection_rate >= 0.99
    assert result.mfb75_mad_deg_max <= 2.0
    assert result.mfb75_mad_deg_mean <= 1.0
    assert result.blend_accuracy >= 0.95


def test_the_rule_stays_selectable_in_the_matrix(diesel: Calibration, small_matrix) -> None:
    rule = with_updates(diesel, {"knock.mfb75_method": "rule"})
    result = run_matrix(rule, hil_sim.load_scenario(small_matrix))
    cumulative = run_matrix(diesel, hil_sim.load_scenario(small_matrix))
    # same KnockIntCA, other MFB75: the rule misses cycles that the cumulative crossings locate
    assert [r.knock_int_mean for r in result.rows] == [r.knock_int_mean for r in cumulative.rows]
    assert sum(r.detected_cycles for r in result.rows) < sum(r.detected_cycles for r in cumulative.rows)


def test_sim_prints_the_matrix_metrics_as_json(small_matrix, capsys) -> None:
    assert main(["sim", "--scenario", str(small_matrix), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert {"mfb75_mad_deg_max", "mfb75_mad_deg_mean", "blend_accuracy", "rows"} <= set(out)
    assert len(out["rows"]) == 2 and out["rows"][0]["fuel"] == "B0"


def test_sim_on_a_diesel_scenario_writes_the_knock_figure(tmp_path: Path, capsys) -> None:
    scenario = tmp_path / "short-diesel.toml"
    shipped = Path(hil_sim.__file__).parent / "scenarios" / "diesel-blend-switch.toml"
    scenario.write_text(shipped.read_text().replace("duration_s = 60.0", "duration_s = 3.0"))
    assert main(["sim", "--scenario", str(scenario), "--out", str(tmp_path / "out"), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["knock"]["valid_cycles"] >= out["knock"]["cycles"] - 1
    assert (tmp_path / "out" / "knock.png").stat().st_size > 10_000
