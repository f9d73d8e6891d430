"""Every writable calibration parameter acts at the next release, or is read-only.

Each case runs an ECU in lockstep with the virtual engine against its twin, the same calibration
on the same scenario and seed (one twin per base serves the module), both with XCP attached. At
the case's moment the calibration client writes one parameter over XCP (pyxcp, a real DOWNLOAD
through the slave) to the ECU only. Until then both send the same frames; the write must be handed
over at the very next release, and the first output that shows the parameter (INJECTOR_CMD,
ECU_STATUS, ECU_KNOCK decoded with the DBC, or the measurement memory an UPLOAD or DAQ list reads)
must differ from the twin's. A hand-over that dropped the parameter's section leaves the two
identical, and the case fails.

``LIVE`` is the audit: every writable path of the memory layout (point indices folded to ``[]``)
with what it is written to, when, and the output that shows it. A new parameter fails
``test_every_writable_parameter_is_audited`` until it is listed here or made read-only.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import pytest
from pya2l import model

import hil_sim
from ecu_runtime.calibration import Calibration, load_calibration, with_updates
from ecu_runtime.can.codec import decode
from ecu_runtime.runtime.afr_task import AfrStatus
from ecu_runtime.simulation.lockstep_world import LockstepWorld, lockstep_world
from ecu_runtime.xcp.a2l import generate_a2l
from ecu_runtime.xcp.client import CalibrationClient
from ecu_runtime.xcp.constants import Err, Resource
from ecu_runtime.xcp.layout import READ_ONLY, CalibrationLayout, plain_value
from ecu_runtime.xcp.measurements import measurement_registry
from ecu_runtime.xcp.memory import WORKING_PAGE
from ecu_runtime.xcp.protocol import slave_identity
from ecu_runtime.xcp.runtime_hook import XcpAttachment, attach_xcp
from hil_sim.scenario import Fault

from .conftest import parse_a2l
from .helpers import DB, SECRET, make_stack, served, unique_channel
from .test_protocol import connect, download, err, unlock

CALIBRATIONS = Path(__file__).resolve().parents[2] / "calibrations"
OUTPUTS = {name: DB.get_message_by_name(name) for name in ("INJECTOR_CMD", "ECU_STATUS", "ECU_KNOCK")}
BY_ID = {message.frame_id: message for message in OUTPUTS.values()}
DAQ = "DAQ"
"""The measurement memory (what UPLOAD and the DAQ lists read), as an output of a release."""

RULE_TABLE_THRESHOLD = {
    "speed_rpm": [1000.0, 2000.0],
    "load_imep_bar": [4.0, 6.0],
    "values": [[0.3, 1.15], [1.15, 2.0]],
}
RULE_TABLE_OFFSET = {
    "speed_rpm": [1000.0, 2000.0],
    "load_imep_bar": [4.0, 6.0],
    "values": [[0.0, 4.0], [4.0, 8.0]],
}


@dataclass(frozen=True)
class Base:
    """What an ECU and its twin run: a shipped calibration with some keys set, a scenario with faults."""

    calibration: str
    scenario: str
    updates: dict[str, Any] = field(default_factory=dict)
    faults: tuple[tuple[str, float, float], ...] = ()


E85 = Base("lean_burn_e85.toml", "fuel-switch-step")
DUAL_GAIN = Base("lean_burn_e85.toml", "fuel-switch-step", {"adaptation.scheme": "dual-gain"})
SCHEDULED = Base("lean_burn_e85.toml", "fuel-switch-step", {"adaptation.scheme": "scheduled"})
NO_MAF = Base("lean_burn_e85.toml", "fuel-switch-step", faults=(("maf_silent", 0.0, 80.0),))
MAF_LOST_AT_3_S = Base("lean_burn_e85.toml", "fuel-switch-step", faults=(("maf_silent", 3.0, 80.0),))
DIESEL = Base("diesel_biodiesel.toml", "diesel-blend-switch")
DIESEL_BETWEEN = Base(
    "diesel_biodiesel.toml",
    "diesel-blend-switch",
    {"knock.main_timing_deg_btdc": 11.5, "knock.load_imep_bar": 5.5, "knock.blend_smoothing_cycles": 1},
)
"""Commanding an operating point between the maps' reference points (every point counts), the
blend estimate unsmoothed (each ECU_KNOCK carries its own cycle's)."""
DIESEL_RULE = Base("diesel_biodiesel.toml", "diesel-blend-switch", {"knock.mfb75_method": "rule"})
DIESEL_RULE_TABLES = Base(
    "diesel_biodiesel.toml",
    "diesel-blend-switch",
    {
        "knock.mfb75_method": "rule",
        "knock.mfb75_resolution": "interpolated",
        "knock.threshold": RULE_TABLE_THRESHOLD,
        "knock.offset_deg": RULE_TABLE_OFFSET,
    },
)

WRITE_TIMEOUT_S = 60.0
"""How long the client waits for a write's answer: one the robust-stability gate checks runs its
LMIs first, seconds on a loaded machine."""
LEAN_S = 1.5
"""OPEN_LOOP since 1.025 s in fuel-switch-step (the λ sensor warm-up ends), α̂ adapting."""
REGEN_S = 6.0
"""REGEN since 5.3 s (the trap's request), past the 0.6 s inhibit window: the tracker runs, α̂ adapts."""
INHIBITED_S = 5.4
"""Inside the inhibit window after the switch to closed loop at 5.3 s."""
ALPHA_ABOVE_1_S = 4.5
"""Still lean; α̂ has risen past 1.0 (it is 0.998 at 1.5 s)."""
WARM_UP_S = 0.5
"""INIT: the λ sensor is still warming up."""
KNOCK_S = 1.0
"""Diesel at 1500 rpm, 5 bar: about 12 knock results so far, each window valid."""


def each(op: Callable[[Any], Any]) -> Callable[[Any], Any]:
    """``op`` of every number of the value (lists element-wise), keeping its type."""

    def change(value: Any) -> Any:
        if isinstance(value, list | tuple):
            return [change(v) for v in value]
        return type(value)(op(value))

    return change


def times(factor: float) -> Callable[[Any], Any]:
    return each(lambda v: v * factor)


def plus(delta: float) -> Callable[[Any], Any]:
    return each(lambda v: v + delta)


def to(new: Any) -> Callable[[Any], Any]:
    return lambda _: new


def always(_: AfrStatus) -> bool:
    return True


def maf_invalid(status: AfrStatus) -> bool:
    return not status.maf_valid


@dataclass(frozen=True)
class Live:
    """How a parameter is shown to act: ``change`` its current value at ``at_s`` on ``base``; the
    first ``shows`` (``MESSAGE.Signal`` or ``DAQ.measurement``) of a release where ``when`` holds
    for the AFR task's status, from the hand-over on, differs from the twin's."""

    change: Callable[[Any], Any]
    shows: str
    at_s: float = LEAN_S
    base: Base = E85
    when: Callable[[AfrStatus], bool] = always


def knock(change: Callable[[Any], Any], signal: str, base: Base = DIESEL) -> Live:
    """A knock parameter: written on the diesel at ``KNOCK_S``, shown by the next ECU_KNOCK's ``signal``."""
    return Live(change, f"ECU_KNOCK.{signal}", KNOCK_S, base)


LIVE: dict[str, Live] = {
    # plant: a new τ or speed grid is a new gain table; the estimator's and the regressor's
    # lags change at once, so λ̂ and α̂'s next update do.
    "plant.tau1_s": Live(times(1.5), "DAQ.afr.lambda_estimate"),
    "plant.tau2_s": Live(times(1.5), "DAQ.afr.lambda_estimate"),
    "plant.tau3_s": Live(times(1.5), "DAQ.afr.lambda_estimate"),
    "plant.reference_speed_rpm": Live(to(1200.0), "DAQ.afr.lambda_estimate"),
    "plant.speed_min_rpm": Live(to(1450.0), "DAQ.afr.lambda_estimate"),
    "plant.speed_max_rpm": Live(to(1550.0), "DAQ.afr.lambda_estimate"),
    "plant.speed_table_step_rpm": Live(to(130.0), "DAQ.afr.lambda_estimate"),
    "plant.stoich_afr_base": Live(times(1.1), "INJECTOR_CMD.FuelMass"),
    "plant.stoich_afr_blend": Live(times(0.9), "DAQ.afr.ethanol_percent"),
    "plant.blend_ethanol_percent": Live(to(100.0), "DAQ.afr.ethanol_percent"),
    "plant.cylinders": Live(to(4), "INJECTOR_CMD.FuelMass"),
    # lqg: Q and R are the tracker's gains, W and V the Kalman gain, Kr the feed-forward; the
    # command limits saturate the tracker.
    "lqg.Q": Live(times(4.0), "INJECTOR_CMD.PhiCommand", REGEN_S),
    "lqg.R": Live(times(0.01), "INJECTOR_CMD.PhiCommand", REGEN_S),
    "lqg.W": Live(times(100.0), "DAQ.afr.lambda_estimate"),
    "lqg.V": Live(times(100.0), "DAQ.afr.lambda_estimate"),
    "lqg.Kr": Live(times(1.5), "INJECTOR_CMD.PhiCommand", REGEN_S),
    "lqg.u_min": Live(to(1.3), "INJECTOR_CMD.PhiCommand", REGEN_S),
    "lqg.u_max": Live(to(0.9), "INJECTOR_CMD.PhiCommand", REGEN_S),
    # adaptation: every gain in the scheme that uses it, the bounds by α̂ clamped into them.
    "adaptation.scheme": Live(to("dual-gain"), "ECU_STATUS.Scheme"),
    "adaptation.gain_regular": Live(times(50.0), "DAQ.afr.alpha_hat"),
    "adaptation.gain_open_loop": Live(times(50.0), "DAQ.afr.alpha_hat", base=DUAL_GAIN),
    "adaptation.gain_regen": Live(times(50.0), "DAQ.afr.alpha_hat", REGEN_S, DUAL_GAIN),
    "adaptation.schedule_lambda_error": Live(times(0.5), "DAQ.afr.alpha_hat", base=SCHEDULED),
    "adaptation.schedule_gain": Live(times(50.0), "DAQ.afr.alpha_hat", base=SCHEDULED),
    "adaptation.alpha_initial": Live(to(0.9), "DAQ.afr.alpha_hat"),
    "adaptation.alpha_min": Live(to(0.999), "DAQ.afr.alpha_hat"),
    "adaptation.alpha_max": Live(to(1.0), "DAQ.afr.alpha_hat", ALPHA_ABOVE_1_S),
    "adaptation.normalisation": Live(to(100.0), "DAQ.afr.alpha_hat"),
    "adaptation.inhibit_after_transition_s": Live(to(0.0), "DAQ.afr.alpha_hat", INHIBITED_S),
    # references: the open-loop set-point at once; regen_lambda only stands in for an SNA
    # TargetLambda, which the virtual engine never sends (tests/runtime/test_modes.py).
    "references.open_loop_lambda": Live(to(1.25), "INJECTOR_CMD.PhiCommand"),
    # injector
    "injector.static_flow_g_per_s": Live(times(1.2), "INJECTOR_CMD.InjectorPulse"),
    "injector.dead_time_ms": Live(plus(0.2), "INJECTOR_CMD.InjectorPulse"),
    "injector.min_pulse_ms": Live(to(2.0), "INJECTOR_CMD.InjectorPulse"),
    "injector.max_pulse_ms": Live(to(1.0), "INJECTOR_CMD.InjectorPulse"),
    # modes: the warm-up timeout decides INIT against LIMP; the speed-density fallback acts
    # when the MAF is lost (from the start: the nominal ratio; later: the ratio learned so far).
    "modes.lambda_warmup_timeout_s": Live(to(0.2), "INJECTOR_CMD.Mode", WARM_UP_S),
    "modes.nominal_air_g_per_s_per_krpm": Live(times(1.3), "INJECTOR_CMD.FuelMass", base=NO_MAF),
    "modes.air_ratio_time_constant_s": Live(
        to(0.05), "INJECTOR_CMD.FuelMass", base=MAF_LOST_AT_3_S, when=maf_invalid
    ),
    # knock: the detector is rebuilt from the section at the hand-over.
    "knock.band_low_hz": knock(to(6000.0), "KnockIntegral"),
    "knock.band_high_hz": knock(to(9000.0), "KnockIntegral"),
    "knock.filter_order": knock(to(1), "KnockIntegral"),
    "knock.window_start_deg": knock(to(-2), "Mfb75Angle"),
    "knock.window_end_deg": knock(to(25), "Mfb75Angle"),
    "knock.knock_int_end_deg": knock(to(10.0), "KnockIntegral"),
    "knock.mfb75_method": knock(to("rule"), "Mfb75Angle"),
    "knock.load_imep_bar": knock(to(9.0), "Mfb75Angle"),
    "knock.main_timing_deg_btdc": knock(to(4.0), "Mfb75Angle"),
    "knock.pilot_pulse_ms": knock(to(0.3), "Mfb75Angle"),
    "knock.blend_smoothing": knock(to("ewma"), "BlendEstimate"),
    "knock.blend_smoothing_cycles": knock(to(1), "BlendEstimate"),
    "knock.threshold": knock(times(3.0), "Mfb75Angle", DIESEL_RULE),
    "knock.ratio": knock(to(4.0), "Mfb75Angle", DIESEL_RULE),
    "knock.offset_deg": knock(plus(3.0), "Mfb75Angle", DIESEL_RULE),
    "knock.mfb75_resolution": knock(to("interpolated"), "Mfb75Angle", DIESEL_RULE),
    "knock.threshold.speed_rpm": knock(to([1450.0, 2000.0]), "Mfb75Angle", DIESEL_RULE_TABLES),
    "knock.threshold.load_imep_bar": knock(to([4.9, 6.0]), "Mfb75Angle", DIESEL_RULE_TABLES),
    "knock.threshold.values": knock(times(3.0), "Mfb75Angle", DIESEL_RULE_TABLES),
    "knock.offset_deg.speed_rpm": knock(to([1450.0, 2000.0]), "Mfb75Angle", DIESEL_RULE_TABLES),
    "knock.offset_deg.load_imep_bar": knock(to([4.9, 6.0]), "Mfb75Angle", DIESEL_RULE_TABLES),
    "knock.offset_deg.values": knock(plus(3.0), "Mfb75Angle", DIESEL_RULE_TABLES),
    "knock.blend_map.classes": knock(to([0.0, 0.2, 1.0]), "BlendEstimate", DIESEL_BETWEEN),
    "knock.blend_map.speed_scale_rpm": knock(times(0.1), "BlendEstimate", DIESEL_BETWEEN),
    "knock.blend_map.main_timing_scale_deg": knock(times(0.1), "BlendEstimate", DIESEL_BETWEEN),
    "knock.blend_map.pilot_pulse_scale_ms": knock(times(0.1), "BlendEstimate", DIESEL_BETWEEN),
    "knock.blend_map.points[].speed_rpm": knock(plus(60.0), "BlendEstimate", DIESEL_BETWEEN),
    "knock.blend_map.points[].main_timing_deg_btdc": knock(plus(1.0), "BlendEstimate", DIESEL_BETWEEN),
    "knock.blend_map.points[].pilot_pulse_ms": knock(plus(0.05), "BlendEstimate", DIESEL_BETWEEN),
    "knock.blend_map.points[].knock_int": knock(times(1.5), "BlendEstimate", DIESEL_BETWEEN),
    "knock.blend_map.points[].mfb75_deg": knock(plus(3.0), "BlendEstimate", DIESEL_BETWEEN),
    "knock.blend_map.points[].knock_int_spread": knock(times(3.0), "BlendEstimate", DIESEL_BETWEEN),
    "knock.blend_map.points[].mfb75_spread_deg": knock(times(3.0), "BlendEstimate", DIESEL_BETWEEN),
    "knock.cumulative.fractions": knock(to([0.1, 0.3, 0.5, 0.9]), "Mfb75Angle", DIESEL_BETWEEN),
    "knock.cumulative.min_window_integral": knock(to(1e5), "Mfb75Detected", DIESEL_BETWEEN),
    "knock.cumulative.speed_scale_rpm": knock(times(0.1), "Mfb75Angle", DIESEL_BETWEEN),
    "knock.cumulative.load_scale_bar": knock(times(0.1), "Mfb75Angle", DIESEL_BETWEEN),
    "knock.cumulative.main_timing_scale_deg": knock(times(0.1), "Mfb75Angle", DIESEL_BETWEEN),
    "knock.cumulative.pilot_pulse_scale_ms": knock(times(0.1), "Mfb75Angle", DIESEL_BETWEEN),
    "knock.cumulative.points[].speed_rpm": knock(plus(60.0), "Mfb75Angle", DIESEL_BETWEEN),
    "knock.cumulative.points[].load_imep_bar": knock(plus(3.0), "Mfb75Angle", DIESEL_BETWEEN),
    "knock.cumulative.points[].main_timing_deg_btdc": knock(plus(1.0), "Mfb75Angle", DIESEL_BETWEEN),
    "knock.cumulative.points[].pilot_pulse_ms": knock(plus(0.05), "Mfb75Angle", DIESEL_BETWEEN),
    "knock.cumulative.points[].intercept_deg": knock(plus(2.0), "Mfb75Angle", DIESEL_BETWEEN),
    "knock.cumulative.points[].crossing_gains": knock(times(1.2), "Mfb75Angle", DIESEL_BETWEEN),
    "knock.cumulative.points[].log_integral_gain_deg": knock(times(2.0), "Mfb75Angle", DIESEL_BETWEEN),
}

COVERED_ELSEWHERE = {
    "adaptation.rate_bound": "no output: the rate bound at which the robust-stability gate checks "
    "every later write (tests/xcp/test_stability_gate.py)",
    "references.regen_lambda": "the λ reference in REGEN while TargetLambda is SNA: "
    "tests/runtime/test_modes.py; the virtual engine always sends a TargetLambda",
}
"""Writable paths no output of these runs shows, with the tests that show them acting: regen_lambda
needs an SNA TargetLambda, which the virtual engine never sends (its write reaching the mode
decision is tested here); rate_bound acts on the writes after it, not on the loop."""

BASES = (E85, DIESEL, DIESEL_RULE_TABLES)
"""Calibrations whose layouts together hold every path (numbers and speed × load tables)."""


def base_calibration(base: Base) -> Calibration:
    return with_updates(load_calibration(CALIBRATIONS / base.calibration), base.updates)


def audit_key(path: str) -> str:
    return re.sub(r"\[\d+\]", "[]", path)


def writable_paths() -> set[str]:
    layouts = [CalibrationLayout.from_calibration(base_calibration(base)) for base in BASES]
    return {audit_key(p.path) for layout in layouts for p in layout.parameters if not p.read_only_reason}


@dataclass
class Ecu:
    """One ECU on its virtual engine, with XCP on a bus of its own."""

    world: LockstepWorld
    xcp: XcpAttachment

    def release(self) -> list[tuple[str, dict[str, Any]]]:
        """Run one release; its outputs: the ECU's frames decoded, then the measurement memory."""
        self.world.runtime.executive.run(duration_s=self.world.runtime.executive.period_s)
        outputs = [
            (BY_ID[msg.arbitration_id].name, decode(BY_ID[msg.arbitration_id], bytes(msg.data)))
            for msg in iter(lambda: self.world.listeners[0].recv(timeout=0.0), None)
            if msg.arbitration_id in BY_ID
        ]
        snapshot = self.xcp.registry.snapshot()
        base = self.xcp.registry.base
        memory = {
            m.name: m.dtype.unpack(snapshot[m.address - base : m.address - base + m.dtype.size])
            for m in self.xcp.registry.measurements
        }
        return [*outputs, (DAQ, memory)]


@contextmanager
def live_ecu(base: Base) -> Iterator[Ecu]:
    cal = base_calibration(base)
    scenario = hil_sim.load_scenario(base.scenario)
    faults = tuple(Fault(kind=kind, start_s=start, end_s=end) for kind, start, end in base.faults)
    scenario = scenario.model_copy(update={"faults": faults})
    with (
        lockstep_world(cal, scenario, listeners=1) as world,
        can.Bus(interface="virtual", channel=unique_channel("live")) as bus,
    ):
        xcp = attach_xcp(world.runtime, cal, cal, bus, SECRET, None, None)
        try:
            yield Ecu(world, xcp)
        finally:
            xcp.close()


class Twin:
    """The outputs of an ECU nothing is written to, release by release, run as far as asked: the
    virtual engine and the runtime are deterministic, so they are those of the written ECU until
    the write."""

    def __init__(self, ecu: Ecu) -> None:
        self.ecu = ecu
        self.outputs: list[list[tuple[str, dict[str, Any]]]] = []

    def __getitem__(self, release: int) -> list[tuple[str, dict[str, Any]]]:
        while len(self.outputs) <= release:
            self.outputs.append(self.ecu.release())
        return self.outputs[release]


@pytest.fixture(scope="module")
def twin_of() -> Iterator[Callable[[Base], Twin]]:
    """One twin per base for the whole module (each case runs only the ECU it writes to)."""
    with ExitStack() as stack:
        twins: dict[str, Twin] = {}

        def twin(base: Base) -> Twin:
            if repr(base) not in twins:
                twins[repr(base)] = Twin(stack.enter_context(live_ecu(base)))
            return twins[repr(base)]

        yield twin


def same(a: Any, b: Any) -> bool:
    """Equal, counting NaN (a signal not available) equal to NaN."""
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


def same_outputs(a: list[tuple[str, dict[str, Any]]], b: list[tuple[str, dict[str, Any]]]) -> bool:
    return [name for name, _ in a] == [name for name, _ in b] and all(
        same(x[key], y[key]) for (_, x), (_, y) in zip(a, b, strict=True) for key in x
    )


def written_values(layout: CalibrationLayout, cal: Calibration, key: str, live: Live) -> dict[str, Any]:
    """The new value of every concrete path of ``key`` (each point of a list of points)."""
    paths = [p for p in layout.parameters if audit_key(p.path) == key]
    assert paths, f"{key} is not in the layout of {live.base}"
    return {p.path: live.change(p.value_in(cal)) for p in paths}


def write_over_xcp(ecu: Ecu, values: dict[str, Any]) -> None:
    """Write ``values`` with the calibration client (pyxcp) on a bus of the slave's own."""
    channel = unique_channel("live-xcp")
    with served(ecu.xcp.slave, channel):
        identity = ecu.xcp.slave.identity
        with CalibrationClient(
            ecu.xcp.layout, identity, "virtual", channel, secret=SECRET, timeout_s=WRITE_TIMEOUT_S
        ) as client:
            client.write(values)
    layout, working = ecu.xcp.layout, ecu.xcp.service.working
    accepted = {path: plain_value(layout.by_path[path].value_in(working)) for path in values}
    assert accepted == {
        path: layout.by_path[path].decode(layout.by_path[path].encode(v)) for path, v in values.items()
    }


def faults(ecu: Ecu) -> int:
    runtime = ecu.world.runtime
    return runtime.executive.faults.count + runtime.router.event_faults


@pytest.mark.parametrize("key", sorted(LIVE))
def test_a_write_acts_at_the_next_release(key, twin_of):
    live = LIVE[key]
    message, signal = live.shows.split(".", 1)
    twin = twin_of(live.base)
    with live_ecu(live.base) as written:
        period = written.world.runtime.executive.period_s
        write_release = round(live.at_s / period)
        for k in range(write_release):
            assert same_outputs(written.release(), twin[k])
        write_over_xcp(written, written_values(written.xcp.layout, written.xcp.service.working, key, live))
        assert written.xcp.input_stage.applied == 0
        for k in range(write_release, write_release + round(4.0 / period)):
            mine, theirs = written.release(), twin[k]
            assert written.xcp.input_stage.applied == 1, "the change was not handed over at the next release"
            shown = [(a, b) for (name, a), (_, b) in zip(mine, theirs, strict=False) if name == message]
            if shown and live.when(written.world.runtime.afr.status):
                a, b = shown[0]
                assert not same(a[signal], b[signal]), f"{key}: {live.shows} stayed {a[signal]!r}"
                break
            assert same_outputs(mine, theirs)
        else:
            pytest.fail(f"no {live.shows} within 4 s of the write")
        assert faults(written) == faults(twin.ecu) == 0


def test_every_writable_parameter_is_audited():
    assert writable_paths() == set(LIVE) | set(COVERED_ELSEWHERE)
    assert not set(LIVE) & set(COVERED_ELSEWHERE)


def test_a_regen_lambda_write_reaches_the_mode_decision():
    with live_ecu(E85) as written:
        for _ in range(round(LEAN_S / written.world.runtime.executive.period_s)):
            written.release()
        write_over_xcp(written, {"references.regen_lambda": 0.95})
        written.release()
        assert written.world.runtime.afr.modes.settings.regen_lambda == 0.95


def read_only_calibration(path: str) -> Calibration:
    base = next(b for b in BASES if path in CalibrationLayout.from_calibration(base_calibration(b)).by_path)
    return base_calibration(base)


@pytest.mark.parametrize("path", sorted(READ_ONLY))
def test_a_read_only_parameter_is_read_only_in_the_a2l(path, tmp_path):
    cal = read_only_calibration(path)
    layout = CalibrationLayout.from_calibration(cal)
    registry = measurement_registry(layout, DB)
    a2l = tmp_path / "ecu.a2l"
    a2l.write_text(generate_a2l(layout, registry, slave_identity(layout, registry)), encoding="ascii")
    assert parse_a2l(a2l).query(model.Characteristic).filter_by(name=path).one().read_only


@pytest.mark.parametrize("path", sorted(READ_ONLY))
def test_a_write_of_a_read_only_parameter_is_refused_and_changes_nothing(path, tmp_path):
    cal = read_only_calibration(path)
    stack = make_stack(cal, tmp_path)
    try:
        connect(stack)
        unlock(stack, Resource.CAL_PAG)
        p = stack.layout.by_path[path]
        before = stack.slave.memory.calibration_image(WORKING_PAGE)
        assert download(stack, p.address, p.encode(times(0.5)(p.value_in(cal)))) == err(Err.WRITE_PROTECTED)
        assert stack.service.working == cal
        assert stack.mailbox.take_pending() is None
        assert stack.slave.memory.calibration_image(WORKING_PAGE) == before
        assert not stack.store.path.exists()
    finally:
        stack.service.close()
