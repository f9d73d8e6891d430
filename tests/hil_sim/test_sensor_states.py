"""λ sensor warm-up and the fault kinds of a scenario, seen on the bus."""

from __future__ import annotations

import pytest

from hil_sim import load_scenario
from tests.hil_sim.conftest import DB, Rig, reference_checksum, steady

SNA = 0xFFFF
OK, WARMUP, FAULT = 0, 1, 2
WINDOW = (1.5, 2.0)


def in_window(t: float) -> bool:
    return WINDOW[0] <= t < WINDOW[1]


def run_with_fault(make_rig, kind: str) -> Rig:
    rig: Rig = make_rig(steady(faults=[{"kind": kind, "start_s": WINDOW[0], "end_s": WINDOW[1]}]))
    rig.run_to(3.0)
    return rig


def raw(rig: Rig, name: str, signal: str) -> list[tuple[float, int]]:
    message = DB.get_message_by_name(name)
    return [
        (f.timestamp, message.decode(f.data, scaling=False, decode_choices=False)[signal])
        for f in rig.of(name)
    ]


def test_lambda_is_sna_with_state_warmup_until_warmup_s_then_ok(make_rig) -> None:
    rig: Rig = make_rig(steady())
    rig.run_to(2.0)
    for (t, state), (_, value) in zip(
        raw(rig, "LAMBDA", "SensorState"), raw(rig, "LAMBDA", "Lambda"), strict=True
    ):
        assert (state, value == SNA) == ((WARMUP, True) if t < 1.0 else (OK, False)), t


def test_lambda_fault_reports_fault_while_still_sending_a_plausible_lambda(make_rig) -> None:
    rig = run_with_fault(make_rig, "lambda_fault")
    for t, values in rig.decoded("LAMBDA"):
        if t >= 1.0:
            assert values["SensorState"] == (FAULT if in_window(t) else OK)
            assert 0.6 <= values["Lambda"] <= 5.0


@pytest.mark.parametrize(
    ("kind", "name"), [("lambda_silent", "LAMBDA"), ("maf_silent", "MAF"), ("speed_silent", "ENGINE_SPEED")]
)
def test_silent_faults_stop_exactly_that_message_and_it_resumes_after(make_rig, kind: str, name: str) -> None:
    rig = run_with_fault(make_rig, kind)
    silent = [f.timestamp for f in rig.of(name)]
    assert not any(in_window(t) for t in silent)
    assert silent[-1] == 3.0
    others = [f.timestamp for f in rig.frames if f.arbitration_id != DB.get_message_by_name(name).frame_id]
    assert sum(in_window(t) for t in others) > 0
    assert rig.engine.stats.frames_suppressed == 50


def test_bad_checksum_fault_corrupts_only_lambda_frames_in_its_window(make_rig) -> None:
    rig = run_with_fault(make_rig, "lambda_bad_checksum")
    for frame in rig.frames:
        bad = frame.arbitration_id == 0xC2 and in_window(frame.timestamp)
        assert (frame.data[0] != reference_checksum(frame.data, frame.arbitration_id)) == bad


def test_frozen_counter_fault_repeats_the_lambda_counter(make_rig) -> None:
    rig = run_with_fault(make_rig, "lambda_frozen_counter")
    counters = raw(rig, "LAMBDA", "Counter")
    frozen = {c for t, c in counters if in_window(t)}
    assert len(frozen) == 1
    after = [c for t, c in counters if t >= WINDOW[1]]
    assert after[0] == (frozen.pop() + 1) % 16


def test_out_of_range_fault_sends_lambda_5_5_with_state_ok(make_rig) -> None:
    rig = run_with_fault(make_rig, "lambda_out_of_range")
    for t, values in rig.decoded("LAMBDA"):
        if in_window(t):
            assert (values["Lambda"], values["SensorState"]) == (5.5, OK)
        elif t >= 1.0:
            assert values["Lambda"] < 4.5


def test_maf_sna_fault_sends_the_sna_raw_value(make_rig) -> None:
    rig = run_with_fault(make_rig, "maf_sna")
    assert all((value == SNA) == in_window(t) for t, value in raw(rig, "MAF", "AirMassFlow"))


def test_limp_faults_scenario_recovers_to_clean_frames(make_rig) -> None:
    rig: Rig = make_rig(load_scenario("limp-faults"))
    rig.run_to(30.0)
    late = [f for f in rig.frames if f.timestamp >= 22.2]
    assert {f.arbitration_id for f in late} == {0xC0, 0xC1, 0xC2, 0xC3, 0x7F0}
    assert all(f.data[0] == reference_checksum(f.data, f.arbitration_id) for f in late)
    assert all(values["SensorState"] == OK for t, values in rig.decoded("LAMBDA") if t >= 22.2)
