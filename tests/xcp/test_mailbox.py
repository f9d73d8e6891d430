"""Applying a calibration between two steps keeps the loop's state (x̂, α̂, the integrator, the last
command) and puts the new values in effect at once: the AFR task's and the knock task's."""

from __future__ import annotations

import threading
import uuid

import can
import pytest

from ecu_runtime.calibration import with_updates
from ecu_runtime.can.codec import decode
from ecu_runtime.can.contract import load_contract
from ecu_runtime.control.from_calibration import build_controller, speed_design_parameters
from ecu_runtime.control.gain_table import GainTable
from ecu_runtime.runtime.app import build_runtime
from ecu_runtime.runtime.clock import SimulatedClock
from ecu_runtime.runtime.from_calibration import mode_settings
from ecu_runtime.runtime.modes import ModeManager, SensorInputs
from ecu_runtime.xcp.mailbox import CalibrationChange, CalibrationMailbox
from ecu_runtime.xcp.runtime_hook import XcpInputStage
from tests.knock.synthetic import knock_window, section
from tests.runtime.test_knock_task import SPEED_RPM, Sender

DB = load_contract()


@pytest.fixture(scope="module")
def table(calibration):
    return GainTable(speed_design_parameters(calibration))


def run_closed_loop(controller, steps: int, lambda_measured: float = 1.02) -> float:
    u = 0.0
    for _ in range(steps):
        u = controller.step(1500.0, 5.0, lambda_measured, 1.0, closed_loop_request=True).u
    return u


def test_mailbox_hands_over_the_newest_change_once():
    mailbox = CalibrationMailbox()
    assert mailbox.take_pending() is None
    first = CalibrationChange(None, None, 1)  # type: ignore[arg-type]
    second = CalibrationChange(None, None, 2)  # type: ignore[arg-type]
    mailbox.post(first)
    mailbox.post(second)
    assert mailbox.take_pending() is second
    assert mailbox.take_pending() is None


def test_mailbox_is_safe_across_threads():
    mailbox = CalibrationMailbox()
    taken = []

    def consume():
        for _ in range(2000):
            change = mailbox.take_pending()
            if change is not None:
                taken.append(change.sequence)

    consumer = threading.Thread(target=consume)
    consumer.start()
    for k in range(2000):
        mailbox.post(CalibrationChange(None, None, k))  # type: ignore[arg-type]
    consumer.join()
    if (last := mailbox.take_pending()) is not None:
        taken.append(last.sequence)
    assert taken == sorted(taken)
    assert taken[-1] == 1999


def test_running_state_moves_to_the_new_controller(calibration, table):
    old = build_controller(calibration, table)
    run_closed_loop(old, 80)
    new = build_controller(with_updates(calibration, {"references.open_loop_lambda": 1.25}), table)
    new.adopt_state(old)
    assert new.estimator is old.estimator
    assert new.adapter.alpha_hat == old.adapter.alpha_hat
    assert new.adapter.z == old.adapter.z
    assert new.tracker.engaged and new.tracker.e == old.tracker.e


def test_swap_without_a_new_design_continues_exactly(calibration, table):
    reference = build_controller(calibration, table)
    swapped = build_controller(calibration, table)
    run_closed_loop(reference, 60)
    run_closed_loop(swapped, 60)
    replacement = build_controller(calibration, table)
    replacement.adopt_state(swapped)
    assert run_closed_loop(replacement, 20) == run_closed_loop(reference, 20)


def test_new_tracker_gains_re_engage_bumplessly(calibration, table):
    old = build_controller(calibration, table)
    last_u = run_closed_loop(old, 80)
    retuned = with_updates(calibration, {"lqg.R": 50.0})
    new = build_controller(retuned, GainTable(speed_design_parameters(retuned)))
    new.adopt_state(old)
    assert not new.tracker.engaged
    first = new.step(1500.0, 5.0, 1.02, 1.0, closed_loop_request=True)
    assert new.tracker.engaged
    assert first.u == pytest.approx(last_u, rel=1e-12)


def test_alpha_estimate_is_clamped_into_new_bounds(calibration, table):
    old = build_controller(calibration, table)
    old.adapter.alpha_hat = 0.7
    new = build_controller(with_updates(calibration, {"adaptation.alpha_min": 0.8}), table)
    new.adopt_state(old)
    assert new.adapter.alpha_hat == 0.8


def test_mode_settings_are_retuned_in_place(calibration):
    modes = ModeManager(mode_settings(calibration))
    inputs = SensorInputs(1500.0, 5.0, 1.3, False, None)
    assert modes.decide(inputs, 0.0).lambda_reference == 1.3
    retuned = with_updates(
        calibration, {"references.open_loop_lambda": 1.25, "modes.air_ratio_time_constant_s": 0.05}
    )
    modes.retune(mode_settings(retuned))
    assert modes.decide(inputs, 0.025).lambda_reference == 1.25
    assert modes._air_ratio_gain == pytest.approx(0.5)


@pytest.fixture
def channel():
    """A virtual bus channel of one test's own: its ECU's bus and a listener."""
    name = f"hand-over-{uuid.uuid4().hex}"
    buses = [can.Bus(interface="virtual", channel=name) for _ in range(2)]
    yield buses
    for bus in buses:
        bus.shutdown()


def test_the_afr_task_takes_a_calibration_with_its_running_state(calibration, table, channel):
    """`AfrTask.configure`: the new values in effect, x̂, α̂ and what the modes learned kept."""
    afr = build_runtime(calibration, channel[0], SimulatedClock(), DB, gain_table=table).afr
    run_closed_loop(afr.controller, 40)
    afr.modes.decide(SensorInputs(1500.0, 5.0, 1.3, False, None), 0.0)
    controller, modes = afr.controller.state(), afr.modes.state()
    old = afr.controller
    afr.configure(with_updates(calibration, {"references.open_loop_lambda": 1.25, "lqg.Kr": 1.1}), table)
    assert afr.controller is not old and afr.controller.Kr == 1.1
    assert afr.modes.settings.open_loop_lambda == 1.25
    assert afr.modes.state() == modes
    x_hat, _, adapter, u_prev, fuel_air, started = controller
    assert afr.controller.state()[0] == x_hat
    assert afr.controller.state()[2:] == (adapter, u_prev, fuel_air, started)
    assert not afr.controller.tracker.engaged, "new tracker gains: engaged again bumplessly on them"


def test_a_knock_parameter_through_the_hand_over_changes_the_next_knock_result(calibration, table, channel):
    """A calibration change taken at a step boundary rebuilds the knock task's detector: the same
    window after it gives an ECU_KNOCK with the new MFB75 offset."""
    cal = with_updates(calibration, {"knock": section().model_dump(mode="json")})
    bus, listener = channel
    runtime = build_runtime(cal, bus, SimulatedClock(), DB, gain_table=table)
    knock = runtime.knock
    assert knock is not None
    mailbox = CalibrationMailbox()
    stage = XcpInputStage(runtime.executive.inputs, runtime.afr, knock, mailbox)
    sender, (volts, start_deg) = Sender(), knock_window(SPEED_RPM, onset_deg=9.0, start_deg=-16.0)
    ecu_knock = DB.get_message_by_name("ECU_KNOCK")

    def knock_result(cycle: int) -> dict:
        for frame in sender.frames(cycle, volts, start_deg):
            knock.on_frame(frame, 0.0)
        msg = listener.recv(timeout=1.0)
        assert msg is not None and msg.arbitration_id == ecu_knock.frame_id
        return decode(ecu_knock, bytes(msg.data))

    before = knock_result(7)
    new = with_updates(cal, {"knock.offset_deg": 2.0, "references.open_loop_lambda": 1.25})
    mailbox.post(CalibrationChange(new, build_controller(new, table), 1))
    stage.before_step(0.025)
    after = knock_result(8)
    assert before["KnockValid"] == after["KnockValid"] == 1
    assert after["Mfb75Angle"] == pytest.approx(before["Mfb75Angle"] + 2.0)
    assert after["KnockIntegral"] == pytest.approx(before["KnockIntegral"])
    assert runtime.afr.modes.settings.open_loop_lambda == 1.25, "the AFR task took the same change"
