"""Offline replay of a log recorded from the in-process closed loop reproduces that run.

Tolerance: none. The replayed runtime sees the same frame bytes at the same releases as the live
one, so its mode sequence and α̂ trajectory are identical to the last bit; the truth-based metrics
agree to the DBC's quantisation of HIL_TRUTH (1e-4 in α and λ).
"""

from __future__ import annotations

import dataclasses
import gc
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest

import hil_sim
from ecu_runtime.calibration import Calibration
from ecu_runtime.can.codec import TxMessage
from ecu_runtime.can.contract import load_contract
from ecu_runtime.replay import following
from ecu_runtime.replay.log_reader import read_log
from ecu_runtime.replay.log_writer import write_log
from ecu_runtime.replay.offline import LiveInputs, ReplayResult, release_origin, replay_offline
from ecu_runtime.runtime.input_latch import DEFAULT_GUARD_S
from ecu_runtime.simulation.capture import Capture, capture_scenario
from ecu_runtime.simulation.lockstep import run_scenario
from tests.replay.conftest import SCENARIO


@pytest.fixture(scope="module")
def replayed(calibration: Calibration, captured: Capture) -> ReplayResult:
    return replay_offline(calibration, read_log(captured.path))


def test_the_capture_is_the_lockstep_simulation(calibration: Calibration, captured: Capture):
    sim = run_scenario(calibration, str(SCENARIO))
    np.testing.assert_array_equal(captured.trace.mode, sim.trace.mode)
    np.testing.assert_array_equal(captured.trace.alpha_hat, sim.trace.alpha_hat)


def test_replay_reproduces_modes_and_alpha_hat_exactly(captured: Capture, replayed: ReplayResult):
    live, replay = captured.trace, replayed.trace
    assert len(replay.t) == len(live.t) == 800
    assert replayed.origin_s == pytest.approx(DEFAULT_GUARD_S), "the live ECU's first release"
    np.testing.assert_allclose(replayed.origin_s + replay.t, live.t, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(replay.mode, live.mode)
    np.testing.assert_array_equal(replay.alpha_hat, live.alpha_hat)
    np.testing.assert_array_equal(replay.pulse_ms, live.pulse_ms)
    assert set(np.unique(live.mode)) == {0, 1, 2, 3}  # INIT, OPEN_LOOP, REGEN and LIMP all replayed


def test_replay_matches_the_live_ecu_frames_in_the_log(replayed: ReplayResult):
    live = replayed.comparison
    assert live.same_mode_sequence
    assert live.live_mode_sequence[:3] == ["INIT", "OPEN_LOOP", "REGEN"]
    assert live.mode_agreement == 1.0 and live.command_agreement == 1.0 and live.commands_compared == 800
    assert live.first_difference_s is None
    assert live.alpha_hat_compared == 200 and live.alpha_hat_max_abs_diff == 0.0
    assert live.transition_time_max_diff_s < 1e-9


def test_truth_metrics_come_from_hil_truth(calibration: Calibration, replayed: ReplayResult):
    sim = run_scenario(calibration, str(SCENARIO)).metrics
    got = replayed.metrics
    assert replayed.truth_frames == 800 and replayed.truth_dropped == 0
    assert got.fuel_switch_s == sim.fuel_switch_s
    assert got.regenerations == sim.regenerations == 1
    assert got.limp_time_s == sim.limp_time_s
    assert got.alpha_settle_time_s == pytest.approx(sim.alpha_settle_time_s, abs=0.026)  # one step
    assert got.alpha_error_mad == pytest.approx(sim.alpha_error_mad, abs=1e-4)
    assert got.lambda_mad == pytest.approx(sim.lambda_mad, abs=1e-4)


def test_e2e_faults_of_the_scenario_are_rejected_and_counted_in_replay(replayed: ReplayResult):
    assert replayed.rx_counters["LAMBDA"]["checksum_errors"] == 20  # the 15.0-15.2 s burst
    assert replayed.task_faults == 0 and replayed.before_start == 0


def test_blf_gives_the_same_replay(calibration: Calibration, captured: Capture, replayed, tmp_path: Path):
    blf = tmp_path / "run.blf"
    write_log(blf, read_log(captured.path).frames)
    again = replay_offline(calibration, read_log(blf))
    np.testing.assert_array_equal(again.trace.alpha_hat, replayed.trace.alpha_hat)
    np.testing.assert_array_equal(again.trace.mode, replayed.trace.mode)


def test_a_log_of_relative_times_is_not_followed_as_latched(
    calibration: Calibration, captured: Capture, tmp_path: Path
):
    """python-can's .asc counts from the first frame: the latched ECU's grid cannot be placed on it,
    which the replay says instead of giving releases the wrong frames; it follows arrival instead."""
    asc = tmp_path / "run.asc"
    write_log(asc, read_log(captured.path).frames)
    log = read_log(asc)
    assert log.relative_times and not read_log(captured.path).relative_times
    with pytest.raises(ValueError, match=r"not on the bus clock.*--live-inputs arrival"):
        replay_offline(calibration, log)
    followed = replay_offline(calibration, log, live=LiveInputs.ARRIVAL)
    assert followed.live_inputs == "arrival" and followed.comparison is not None


def test_malformed_lines_foreign_frames_and_bad_frames_change_nothing(
    calibration: Calibration, captured: Capture, replayed: ReplayResult, tmp_path: Path
):
    lines = captured.path.read_text().splitlines(keepends=True)
    noisy = []
    for i, line in enumerate(lines):
        noisy.append(line)
        if i % 500 == 250:
            t = line.split()[0]
            noisy += [
                "(garbage\n",
                f"{t} vcan0 0C2#00ZZ\n",  # not hex
                f"{t} vcan0 7AB#0102030405060708\n",  # an id nobody consumes
                f"{t} vcan0 000000C2#0102030405060708\n",  # extended id with LAMBDA's number
                f"{t} vcan0 0C2#FF01000000000000\n",  # LAMBDA with a bad checksum
            ]
    path = tmp_path / "noisy.log"
    path.write_text("".join(noisy))
    log = read_log(path)
    result = replay_offline(calibration, log)
    np.testing.assert_array_equal(result.trace.alpha_hat, replayed.trace.alpha_hat)
    np.testing.assert_array_equal(result.trace.mode, replayed.trace.mode)
    inserted = sum(1 for i in range(len(lines)) if i % 500 == 250)
    assert log.skipped_count == 2 * inserted
    assert result.ignored_by_id == {0x7AB: inserted, 0xC2: inserted}
    base = replayed.rx_counters["LAMBDA"]["checksum_errors"]
    assert result.rx_counters["LAMBDA"]["checksum_errors"] == base + inserted


def test_without_truth_or_ecu_frames_only_runtime_metrics(
    calibration: Calibration, captured: Capture, replayed: ReplayResult, tmp_path: Path
):
    sensors_only = [m for m in read_log(captured.path).frames if m.arbitration_id in (0xC0, 0xC1, 0xC2, 0xC3)]
    path = tmp_path / "sensors.log"
    write_log(path, sensors_only)
    result = replay_offline(calibration, read_log(path))
    assert result.metrics is None and result.comparison is None
    assert result.runtime_metrics["regenerations"] == 1
    assert result.runtime_metrics["mode_time_s"]["LIMP"] == pytest.approx(replayed.metrics.limp_time_s)
    np.testing.assert_array_equal(result.trace.mode, replayed.trace.mode[: len(result.trace.mode)])
    assert np.isnan(result.trace.alpha_true).all()


def test_a_log_without_sensor_frames_is_refused(calibration: Calibration, tmp_path: Path):
    path = tmp_path / "other.log"
    write_log(path, [can.Message(timestamp=1.0, arbitration_id=0x7AB, data=bytes(8), is_extended_id=False)])
    with pytest.raises(
        ValueError, match=r"1 frames, none of an id the runtime consumes \(ENGINE_SPEED 0x0C0"
    ):
        replay_offline(calibration, read_log(path))


@pytest.mark.parametrize("first_late_s", [0.0, 0.0125, 0.02])
def test_release_phase_follows_the_live_commands(first_late_s: float):
    rng = np.random.default_rng(3)
    k = np.arange(400)
    lateness = 0.0013 + rng.exponential(0.0004, size=k.size)  # wake-up jitter, one-sided
    lateness[0] = lateness.min()  # the first command on time: the earliest of all
    lateness[1::50] += 0.02  # an occasional very late release
    lateness[0] += first_late_s
    commands = 1000.0 + 0.025 * k + lateness
    typical = np.median(lateness[1:][lateness[1:] < 0.01])
    assert release_origin(commands, 999.0, 0.025) == pytest.approx(1000.0 + typical, abs=2e-4)


def test_without_live_commands_the_replay_starts_at_the_first_frame():
    assert release_origin(np.zeros(0), 999.0, 0.025) == 999.0


@pytest.mark.parametrize("latched", [False, True])
def test_a_late_waking_live_ecu_is_followed_release_by_release(
    calibration: Calibration, tmp_path: Path, latched: bool
):
    """A live ECU that wakes 0-8 ms late drains the frames up to its wake-up. Without the latch
    it uses them all, and the replay following it up to its commands (ARRIVAL) drains the same
    ones; latched, it holds those stamped after the release for the next one, and so does the
    replay on the grid (LATCHED). Either way the replay is bit for bit the live run, and the
    other way of following is not (nor, unlatched, ignoring the live ECU; latched, that takes
    frames up to the commands' typical 4 ms delay, where this engine sends none)."""
    lateness = np.random.default_rng(7).uniform(0.0, 0.008, size=1000)
    scenario = hil_sim.load_scenario(str(SCENARIO))
    capture = capture_scenario(
        calibration,
        scenario,
        tmp_path / "late.log",
        wake_lateness_s=lambda k: float(lateness[k]),
        latched=latched,
    )
    log = read_log(capture.path)
    live, other = (
        (LiveInputs.LATCHED, LiveInputs.ARRIVAL) if latched else (LiveInputs.ARRIVAL, LiveInputs.LATCHED)
    )
    followed = replay_offline(calibration, log, live=live)
    assert followed.live_inputs == live.value
    np.testing.assert_array_equal(followed.trace.mode, capture.trace.mode)
    np.testing.assert_array_equal(followed.trace.alpha_hat, capture.trace.alpha_hat)
    for mismatched in (other,) if latched else (other, LiveInputs.IGNORED):
        replayed = replay_offline(calibration, log, live=mismatched).trace.alpha_hat
        n = min(len(replayed), len(capture.trace.alpha_hat))
        assert np.max(np.abs(replayed[:n] - capture.trace.alpha_hat[:n])) > 1e-3


def replayed_identically(
    calibration: Calibration, path: Path, **options: Any
) -> tuple[Capture, ReplayResult]:
    """A capture of SCENARIO made with `options`, and its replay with the defaults, which must
    have the live run's modes and α̂ exactly."""
    capture = capture_scenario(calibration, hil_sim.load_scenario(str(SCENARIO)), path, **options)
    followed = replay_offline(calibration, read_log(capture.path))
    np.testing.assert_array_equal(followed.trace.mode, capture.trace.mode)
    np.testing.assert_array_equal(followed.trace.alpha_hat, capture.trace.alpha_hat)
    return capture, followed


def test_a_command_sent_within_the_next_releases_guard_is_dated_to_its_own_release(
    calibration: Calibration, tmp_path: Path
):
    """A latched live ECU woken 24 ms late at a few releases sends those commands 1 ms into the
    next grid period, before the next release (2 ms after its grid point). The replay, knowing
    the guard, dates them to their own releases and is bit for bit the live run; dating by the
    grid point alone (a guard of 0) puts them on the next one and skips their own."""
    late = {100: 0.024, 101: 0.024, 400: 0.024}
    capture, followed = replayed_identically(
        calibration, tmp_path / "into-the-guard.log", wake_lateness_s=lambda k: late.get(k, 0.0)
    )
    assert followed.comparison.command_agreement == 1.0
    misdated = replay_offline(calibration, read_log(capture.path), input_guard_s=0.0)
    assert misdated.comparison.command_agreement < 1.0


STALLS_BEFORE_SENDING = {100: 0.026, 300: 0.026, 302: 0.03, 500: 0.06}
"""Release → how long its step stalled before its frames went out: past the next release (and
for 500 two more), so each command is logged after a later grid point and that release skipped."""


def test_a_step_that_stalled_past_the_next_release_is_read_from_its_command(
    calibration: Calibration, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
):
    """Each stalled command is dated to the grid point after its own release, which reads like
    "the release before was skipped, this one ran". Replaying both readings from a checkpoint and
    keeping the one whose command is the live one gives the live run bit for bit, also for 302,
    which stalled right after 300's stall; keeping the first reading does not."""
    capture, followed = replayed_identically(
        calibration,
        tmp_path / "stalled-before-sending.log",
        send_delay_s=lambda k: STALLS_BEFORE_SENDING.get(k, 0.0),
    )
    assert followed.comparison.command_agreement == 1.0
    assert followed.timing.overruns == len(STALLS_BEFORE_SENDING)
    monkeypatch.setattr(following, "same_command", lambda replayed, live: True)
    as_dated = replay_offline(calibration, read_log(capture.path))
    assert as_dated.comparison.command_agreement < 0.999


def test_the_replay_runs_without_the_cyclic_collector_and_makes_no_cycles(
    calibration: Calibration, tmp_path: Path
):
    """The collector is paused for a replay (its collections would traverse every frame the
    replay keeps) and restored after, also when the replay fails; pausing loses no memory
    because the replay, the checkpoints of stalls and their discarding included, leaves no
    reference cycles for it to find."""
    capture = capture_scenario(
        calibration,
        hil_sim.load_scenario(str(SCENARIO)),
        tmp_path / "stalled-before-sending.log",
        send_delay_s=lambda k: STALLS_BEFORE_SENDING.get(k, 0.0),
    )
    log = read_log(capture.path)
    collecting: list[bool] = []
    gc.collect()
    replayed = replay_offline(calibration, log, on_runtime=lambda runtime: collecting.append(gc.isenabled()))
    assert gc.collect() == 0, "objects only the cyclic collector could free"
    assert collecting == [False] and gc.isenabled()
    assert replayed.comparison.command_agreement == 1.0, "the stalls were read from checkpoints"
    with pytest.raises(ValueError, match="none of an id the runtime consumes"):
        replay_offline(calibration, dataclasses.replace(log, table=log.table.take(np.zeros(0, dtype=int))))
    assert gc.isenabled()


@pytest.mark.parametrize("guard_s", [DEFAULT_GUARD_S, 0.0])
def test_frames_handed_over_late_still_reach_their_release_through_the_guard(
    calibration: Calibration, tmp_path: Path, guard_s: float
):
    """The kernel hands every frame to the ECU's socket 1 ms after stamping it (a loaded CPU).
    With the guard, the latched live ECU still takes each frame at the release it is stamped
    for, and the replay is bit for bit the live run. Without one, the frames stamped in the last
    millisecond before a release come after its drain: counted late, used a release later, and
    the replay, which gives them to their own release, differs."""
    scenario = hil_sim.load_scenario(str(SCENARIO))
    capture = capture_scenario(
        calibration,
        scenario,
        tmp_path / "handed-late.log",
        latched=True,
        guard_s=guard_s,
        delivery_delay_s=0.001,
    )
    replayed = replay_offline(calibration, read_log(capture.path))
    difference = np.max(np.abs(replayed.trace.alpha_hat - capture.trace.alpha_hat))
    if guard_s > 0.001:
        assert capture.late_frames == 0
        np.testing.assert_array_equal(replayed.trace.mode, capture.trace.mode)
        assert difference == 0.0
    else:
        assert capture.late_frames > 100
        assert difference > 1e-3


def test_releases_the_live_ecu_skipped_are_skipped_in_replay(calibration: Calibration, tmp_path: Path):
    """A live ECU stalled at three releases (steps of 30, 30 and 60 ms: overruns that skip one,
    one and two releases); the replay steps exactly when it did, so modes and α̂ stay identical."""
    stalls = {50: 0.03, 200: 0.03, 333: 0.06}
    capture, followed = replayed_identically(
        calibration, tmp_path / "stalled.log", step_time_s=lambda k: stalls.get(k, 0.0)
    )
    np.testing.assert_allclose(followed.origin_s + followed.trace.t, capture.trace.t, rtol=0, atol=1e-9)
    assert followed.timing.overruns == 3
    on_grid = replay_offline(calibration, read_log(capture.path), live=LiveInputs.IGNORED)
    assert len(on_grid.trace.t) == len(capture.trace.t) + 4


def test_the_services_safe_last_command_is_no_release_to_replay(
    calibration: Calibration, captured: Capture, replayed: ReplayResult, tmp_path: Path
):
    frames = read_log(captured.path).frames
    safe = TxMessage(load_contract().get_message_by_name("INJECTOR_CMD")).frame(
        {"Mode": 3, "InjectorPulse": 2.0, "FuelMass": 9.0, "PhiCommand": 0.77}
    )
    safe.timestamp = frames[-1].timestamp + 0.025
    path = tmp_path / "with-safe-command.log"
    write_log(path, [*frames, safe])
    result = replay_offline(calibration, read_log(path))
    assert result.live_safe_command and not replayed.live_safe_command
    assert len(result.trace.t) == len(replayed.trace.t)
    assert result.comparison.same_mode_sequence and result.comparison.commands_compared == 800
