"""The run recorder keeps each step's status and truth as given, up to its length, and goes back
to a replay's checkpoint (its length then) to record the steps run again."""

from __future__ import annotations

import math
import uuid

import can
import numpy as np
import pytest

from ecu_runtime.can.contract import load_contract
from ecu_runtime.runtime.afr_task import AfrStatus, AfrTask
from ecu_runtime.runtime.app import build_runtime
from ecu_runtime.runtime.clock import SimulatedClock
from ecu_runtime.runtime.modes import Mode
from ecu_runtime.simulation.recorder import FIELDS, Recorder, TruthSample


@pytest.fixture
def afr(calibration):
    bus = can.Bus(interface="virtual", channel=f"recorder-{uuid.uuid4().hex}")
    yield build_runtime(calibration, bus, SimulatedClock(), load_contract()).afr
    bus.shutdown()


def status(t_s: float, mode: Mode, lambda_measured: float | None, alpha_hat: float) -> AfrStatus:
    return AfrStatus(
        t_s,
        mode,
        1.0,
        lambda_measured,
        1.01,
        alpha_hat,
        30.0,
        0.7,
        3.25,
        12.5,
        1490.0,
        4.8,
        True,
        True,
        True,
        True,
    )


def step(recorder: Recorder, afr: AfrTask, t_s: float, mode: Mode, measured: float | None) -> None:
    afr.status = status(t_s, mode, measured, alpha_hat=0.9 + t_s)
    recorder.on_step(t_s)


def test_each_step_is_kept_as_given_and_the_length_bounds_the_record(afr):
    truths = iter([TruthSample(0.95, 1.02, 1500.0, True), TruthSample(0.96, 0.99, 1510.0, False)] * 2)
    recorder = Recorder(afr, lambda: next(truths), steps=2, period_s=0.025)
    assert len(recorder.trace().t) == 0
    step(recorder, afr, 0.0, Mode.REGEN, 0.98)
    step(recorder, afr, 0.025, Mode.LIMP, None)
    step(recorder, afr, 0.05, Mode.OPEN_LOOP, 1.5)  # past the length: not kept
    trace = recorder.trace()
    assert all(hasattr(trace, name) for name in FIELDS) and trace.period_s == 0.025
    assert trace.t.tolist() == [0.0, 0.025] and trace.mode.tolist() == [int(Mode.REGEN), int(Mode.LIMP)]
    assert trace.mode.dtype == np.int64
    assert trace.lambda_measured[0] == 0.98 and math.isnan(trace.lambda_measured[1])
    assert trace.alpha_hat.tolist() == [0.9, 0.925] and trace.lambda_reference.tolist() == [1.0, 1.0]
    assert trace.phi_command.tolist() == [0.7, 0.7] and trace.pulse_ms.tolist() == [3.25, 3.25]
    assert trace.alpha_true.tolist() == [0.95, 0.96] and trace.lambda_true.tolist() == [1.02, 0.99]
    assert trace.speed_rpm.tolist() == [1500.0, 1510.0] and trace.regen_true.tolist() == [1.0, 0.0]
    assert trace.ecu_speed_rpm.tolist() == [1490.0, 1490.0] and trace.ecu_air_g_per_s.tolist() == [4.8, 4.8]


def test_going_back_to_a_checkpoint_keeps_the_rows_before_it_and_records_the_steps_again(afr):
    truth = TruthSample(math.nan, math.nan, math.nan, False)
    recorder = Recorder(afr, lambda: truth, steps=10, period_s=0.025)
    step(recorder, afr, 0.0, Mode.OPEN_LOOP, 1.4)
    saved = len(recorder)
    step(recorder, afr, 0.025, Mode.OPEN_LOOP, 1.3)
    step(recorder, afr, 0.05, Mode.OPEN_LOOP, 1.2)
    recorder.restore(saved)
    assert len(recorder) == 1 and recorder.trace().lambda_measured.tolist() == [1.4]
    step(recorder, afr, 0.025, Mode.REGEN, 1.0)
    assert recorder.trace().lambda_measured.tolist() == [1.4, 1.0]
    assert recorder.trace().mode.tolist() == [int(Mode.OPEN_LOOP), int(Mode.REGEN)]
