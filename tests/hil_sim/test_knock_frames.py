"""The diesel engine on the bus: knock windows as CRANK_SYNC + KNOCK_SAMPLES, combustion truth page."""

from __future__ import annotations

import numpy as np
import pytest
from crccheck.crc import Crc8SaeJ1850

from hil_sim import load_scenario
from hil_sim.model.ticks import NEVER
from tests.hil_sim.conftest import DB, Rig, scenario_with

SYNC = DB.get_message_by_name("CRANK_SYNC")
SAMPLES = DB.get_message_by_name("KNOCK_SAMPLES")
TRUTH = DB.get_message_by_name("HIL_TRUTH")


def crc_ok(frame) -> bool:
    """The contract's checksum with crccheck, independent of hil_sim's E2E code."""
    return frame.data[0] == Crc8SaeJ1850.calc(bytes(frame.data[1:]) + bytes([frame.arbitration_id & 0xFF]))


@pytest.fixture
def rig(make_rig) -> Rig:
    rig = make_rig(load_scenario("diesel-blend-switch"))
    rig.run_to(1.0)
    return rig


def test_one_window_per_cycle_with_all_its_samples_and_valid_e2e(rig: Rig) -> None:
    syncs = [SYNC.decode(f.data) for f in rig.of("CRANK_SYNC")]
    assert [s["CycleCounter"] for s in syncs] == list(range(len(syncs)))
    assert len(syncs) == len(rig.engine.diesel.truths) - (rig.engine.diesel.window_end_tick != NEVER)
    sample_frames = rig.of("KNOCK_SAMPLES")
    assert all(f.is_fd and len(f.data) == 64 and crc_ok(f) for f in sample_frames)
    assert all(crc_ok(f) for f in rig.of("CRANK_SYNC"))
    first = [SAMPLES.decode(f.data) for f in sample_frames if SAMPLES.decode(f.data)["CycleCounter"] == 0]
    assert [h["FrameIndex"] for h in first] == list(range(len(first)))
    assert sum(h["SamplesInFrame"] for h in first) == syncs[0]["SampleCount"]
    assert syncs[0]["SampleRate"] == 60_000 and syncs[0]["WindowStart"] == -30


def test_the_samples_are_the_sensor_signal_at_the_sent_scale(rig: Rig) -> None:
    cycle = rig.engine.diesel.recent[-1]
    counter = cycle.cycle_index % 4096
    frames = [
        SAMPLES.decode(f.data)
        for f in rig.of("KNOCK_SAMPLES")
        if SAMPLES.decode(f.data)["CycleCounter"] == counter
    ]
    volts = np.concatenate(
        [[f[f"Sample{i:02d}"] * f["SampleScale"] * 1e-6 for i in range(f["SamplesInFrame"])] for f in frames]
    )
    np.testing.assert_allclose(volts, cycle.knock_samples_v, atol=cycle.knock_full_scale_v / 32768 + 1e-9)


def test_the_combustion_truth_page_follows_each_window(rig: Rig) -> None:
    pages = [TRUTH.decode(f.data) for f in rig.of("HIL_TRUTH")]
    combustion = [p for p in pages if p["TruthPage"] == 1]
    truths = {t.cycle: t for t in rig.engine.diesel.truths}
    assert len(combustion) == len(rig.of("CRANK_SYNC"))
    for page in combustion:
        truth = truths[page["TrueCycleCounter"]]
        assert page["TrueMfb75"] == pytest.approx(truth.true_mfb75_deg, abs=0.05)
        assert page["TrueBlend"] == 0.0 and page["TrueImep"] == pytest.approx(truth.imep_bar, abs=0.01)


def test_the_ecu_pulse_sets_the_main_injection_unless_the_bench_fixes_it(make_rig) -> None:
    ecu_fuelled = make_rig(load_scenario("diesel-blend-switch"))
    ecu_fuelled.command(0.4)
    ecu_fuelled.run_to(0.3)
    assert ecu_fuelled.engine.diesel.truths[-1].main_pulse_ms == pytest.approx(0.4, abs=1e-3)
    bench = make_rig(scenario_with("diesel-blend-switch", diesel={"main_pulse_ms": 0.5}))
    bench.command(0.4)
    bench.run_to(0.3)
    assert bench.engine.diesel.truths[-1].main_pulse_ms == 0.5


def test_a_fuel_cut_makes_motored_cycles_and_the_engine_runs_on(make_rig) -> None:
    # an ECU that has not seen the engine turn yet sends pulse 0: the engine must not stop
    rig = make_rig(load_scenario("diesel-blend-switch"))
    rig.command(0.5)
    rig.run_to(0.3)
    rig.command(0.0)
    rig.run_to(0.8)
    cut = [t for t in rig.engine.diesel.truths if t.main_pulse_ms == 0.0]
    assert len(cut) >= 4
    assert all(t.misfire and t.fuel_mg == 0.0 and np.isnan(t.true_mfb75_deg) for t in cut)
    assert all(t.imep_bar < 0.0 for t in cut)  # motored: only wall and pumping losses
    pages = [TRUTH.decode(f.data) for f in rig.of("HIL_TRUTH")]
    assert {p["TrueCycleCounter"] for p in pages if p["TruthPage"] == 1 and p["TrueMfb75"] == "SNA"}
    rig.command(0.5)
    rig.run_to(1.3)
    assert not rig.engine.diesel.truths[-1].misfire
    assert rig.engine.diesel.truths[-1].true_mfb75_deg > 0.0


def test_the_blend_step_reaches_the_cylinder_and_lowers_alpha(make_rig) -> None:
    rig = make_rig(load_scenario("diesel-blend-switch"))
    rig.run_to(20.5, keep=False)
    assert rig.engine.diesel.truths[-1].biodiesel_fraction == 1.0
    assert rig.engine.truth.alpha == pytest.approx(12.5 / 14.5, rel=0.02)
