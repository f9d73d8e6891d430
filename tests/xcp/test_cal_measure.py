"""`ecu-runtime cal measure` against a running ECU on a virtual bus: the MDF4 file it writes holds
the A2L's measurements with their names, units, descriptions and verbal tables, on the ECU's DAQ
timestamps (unwrapped across the 32-bit wrap), with the values the ECU computed at those steps;
bad input and a missing or silent ECU are one line, exit 2, and leave no file under the name asked.
"""

from __future__ import annotations

import itertools
import os
import signal
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import pytest
from asammdf import MDF

from ecu_runtime.calibration import load_calibration
from ecu_runtime.cli.main import main
from ecu_runtime.runtime.modes import Mode
from ecu_runtime.xcp.daq import TIMESTAMP_TICK_S
from ecu_runtime.xcp.layout import CalibrationLayout
from ecu_runtime.xcp.measure import TIMESTAMP_SPAN, unwrapped_ticks
from ecu_runtime.xcp.measurements import KNOCK_EVENT, STEP_EVENT, measurement_registry
from ecu_runtime.xcp.protocol import DEFAULT_EVENTS, EVENT_KNOCK, EVENT_STEP

from .helpers import DB, SECRET, Stack, afr_status, make_stack, served, unique_channel
from .test_runtime_hook import open_loop, rig

ROOT = Path(__file__).resolve().parents[2]
GASOLINE = ROOT / "calibrations" / "lean_burn_e85.toml"
DIESEL = ROOT / "calibrations" / "diesel_biodiesel.toml"
WRAP_S = TIMESTAMP_SPAN * TIMESTAMP_TICK_S
PERIOD_S = 0.025


@pytest.fixture
def key(tmp_path: Path) -> Path:
    path = tmp_path / "xcp.key"
    path.write_text(SECRET.hex())
    return path


def measure(channel: str, calibration: Path, key: Path, output: Path, *options: str) -> int:
    return main(
        ["cal", "measure", "--interface", "virtual", "--channel", channel, "--calibration", str(calibration),
         "--key-file", str(key), "-o", str(output), *options]
    )  # fmt: skip


def samples(path: Path, name: str, raw: bool = True) -> tuple[list[float], list]:
    with MDF(path) as mdf:
        signal = mdf.get(name, raw=raw)
        return signal.timestamps.tolist(), signal.samples.tolist()


@dataclass
class StepLog:
    """A task after the ECU's DAQ event: the AFR status each release published, by its time."""

    afr: object
    period_steps: int = 1
    by_us: dict[int, object] = field(default_factory=dict)

    def on_step(self, now_s: float) -> None:
        self.by_us[round(now_s * 1e6)] = self.afr.status  # type: ignore[attr-defined]


def test_a_measurement_holds_the_ecus_values_at_its_25_ms_steps(calibration, tmp_path, key, capsys):
    output = tmp_path / "meas.mf4"
    names = "afr.alpha_hat,afr.lambda_estimate,afr.phi_command,afr.pulse_ms,afr.mode,afr.lambda_valid"
    with rig(calibration, tmp_path) as r:
        log = StepLog(r.runtime.afr)
        r.runtime.executive.tasks.append(log)
        r.run_until(lambda: open_loop(r))
        assert measure(r.channel, GASOLINE, key, output, "--signals", names, "--duration", "1.0") == 0
    assert capsys.readouterr().out.startswith(f"measured to {output}: task_25ms: ")
    with MDF(output) as mdf:
        assert [g.channel_group.acq_name for g in mdf.groups] == [STEP_EVENT]
        channels = {c.name: c for c in mdf.groups[0].channels}
        assert set(channels) - {"time"} == set(names.split(","))
        alpha, mode = mdf.get("afr.alpha_hat"), mdf.get("afr.mode", raw=False)
        assert (alpha.unit, mdf.get("afr.pulse_ms").unit, mode.unit) == ("-", "ms", "")
        assert alpha.comment == "α̂, the estimated fuel gain (1 = gasoline)"
        assert set(mode.samples.tolist()) == {b"OPEN_LOOP"}
        assert set(mdf.get("afr.lambda_valid", raw=False).samples.tolist()) == {b"true"}
    t, phi = samples(output, "afr.phi_command")
    # the ECU's simulated clock: every release of the measurement, 25 ms apart
    assert len(t) >= 40
    assert [round(1e6 * (b - a)) for a, b in itertools.pairwise(t)] == [25_000] * (len(t) - 1)
    published = [log.by_us[round(1e6 * s)] for s in t]
    assert phi == pytest.approx([p.phi_command for p in published], rel=1e-6)
    assert samples(output, "afr.alpha_hat")[1] == pytest.approx([p.alpha_hat for p in published], rel=1e-6)
    assert samples(output, "afr.mode")[1] == [int(p.mode) for p in published]


class EventFiring:
    """The ECU's events on the slave from a thread: a 25 ms step from ``start_s``, a knock cycle
    after every third, α̂ of step k = 1 - 0.001 k; until ``stop`` (or ``stop_after`` steps)."""

    def __init__(
        self, stack: Stack, transport, start_s: float, stop_after: int | None, skipped: frozenset[int]
    ) -> None:
        self.stack, self.transport, self.start_s, self.stop_after = stack, transport, start_s, stop_after
        self.skipped = skipped
        """Releases the ECU skips (overruns): no step, no sample."""
        self.fired: list[float] = []
        """α̂ of each step."""
        self.knocks: list[float] = []
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)

    def alpha_at(self, t_s: float) -> float:
        return self.fired[round((t_s - self.start_s) / PERIOD_S)]

    def _run(self) -> None:
        while not self.stack.slave.daq.running and not self.stop.is_set():
            time.sleep(0.001)
        for k in itertools.count():
            if self.stop.is_set() or k == self.stop_after:
                return
            now_s = self.start_s + PERIOD_S * k
            alpha = 1.0 - 0.001 * k
            self.stack.afr.status = afr_status(alpha_hat=alpha, mode=Mode.REGEN)
            self.fired.append(alpha)
            if k in self.skipped:
                continue
            self.transport.on_event(EVENT_STEP, now_s)
            if k % 3 == 2:
                self.knocks.append(now_s)
                self.transport.on_event(EVENT_KNOCK, now_s)
            time.sleep(0.004)


@contextmanager
def firing(
    stack: Stack, start_s: float, stop_after: int | None = None, skipped: frozenset[int] = frozenset()
) -> Iterator[tuple[str, EventFiring]]:
    channel = unique_channel("measure")
    with served(stack.slave, channel) as transport:
        events = EventFiring(stack, transport, start_s, stop_after, skipped)
        events.thread.start()
        try:
            yield channel, events
        finally:
            events.stop.set()
            events.thread.join(timeout=5)


@pytest.fixture
def diesel_stack(tmp_path: Path) -> Iterator[Stack]:
    stack = make_stack(load_calibration(DIESEL), tmp_path)
    yield stack
    stack.service.close()


def test_all_step_and_knock_signals_are_two_groups_on_one_axis_across_the_timestamp_wrap(
    diesel_stack, tmp_path, key
):
    output = tmp_path / "meas.mf4"
    start_s = WRAP_S - 0.3  # the ECU's 32-bit µs timestamp wraps after 12 steps
    every = [m.name for m in diesel_stack.registry.measurements]
    with firing(diesel_stack, start_s) as (channel, events):
        assert measure(channel, DIESEL, key, output, "--signals", ",".join(every), "--duration", "0.6") == 0
    with MDF(output) as mdf:
        assert [g.channel_group.acq_name for g in mdf.groups] == [STEP_EVENT, KNOCK_EVENT]
        knock = [name for name in every if name.startswith("knock_result.")]
        assert [c.name for c in mdf.groups[1].channels] == ["time", *knock]
        assert len(mdf.groups[0].channels) == 1 + len(every) - len(knock)
        assert mdf.get("knock_result.valid", raw=False).samples.tolist()[:1] == [b"false"]  # no result yet
        assert mdf.get("afr.mode", raw=False).samples.tolist()[:1] == [b"REGEN"]
    t, alpha = samples(output, "afr.alpha_hat")
    assert len(t) >= 40 and t[0] < WRAP_S < t[-1]
    # 25 ms apart on the ECU's clock (the slave rounds its step times to whole µs)
    assert [round(1e6 * (b - a)) for a, b in itertools.pairwise(t)] == [25_000] * (len(t) - 1)
    assert alpha == pytest.approx([events.alpha_at(s) for s in t], abs=1e-7)
    knock_t, _ = samples(output, "knock_result.cycle")
    first = events.knocks.index(min(events.knocks, key=lambda s: abs(s - knock_t[0])))
    assert knock_t == pytest.approx(events.knocks[first : first + len(knock_t)], abs=1e-6)
    assert t[0] <= knock_t[0] and knock_t[-1] <= t[-1]


def ctrl_c_after(ready) -> None:
    deadline = time.monotonic() + 10
    while not ready():
        if time.monotonic() > deadline:
            return
        time.sleep(0.005)
    os.kill(os.getpid(), signal.SIGINT)


def test_ctrl_c_ends_the_measurement_with_a_complete_file(stack, tmp_path, key, capsys):
    output = tmp_path / "meas.mf4"
    with firing(stack, 12.0) as (channel, events):
        # once DAQ streams, the command's own SIGINT handler is in place (pytest's would end the run)
        interrupt = threading.Thread(
            target=ctrl_c_after, args=(lambda: len(events.fired) >= 10,), daemon=True
        )
        interrupt.start()
        assert measure(channel, GASOLINE, key, output, "--signals", "afr.alpha_hat", "--json") == 0
        interrupt.join(timeout=5)
    assert '"interrupted": true' in capsys.readouterr().out
    t, alpha = samples(output, "afr.alpha_hat")
    assert t and alpha == pytest.approx([events.alpha_at(s) for s in t], abs=1e-7)


def test_an_ecu_that_stops_sending_ends_it_with_its_samples_in_the_partial_file(stack, tmp_path, key, capsys):
    output = tmp_path / "meas.mf4"
    with firing(stack, 12.0, stop_after=20) as (channel, _):
        code = measure(channel, GASOLINE, key, output, "--signals", "afr.alpha_hat", "--timeout", "0.5")
    assert code == 2
    partial = tmp_path / "meas.partial.mf4"
    assert capsys.readouterr().err == (
        "ecu-runtime cal: error: the ECU stopped sending: no DAQ sample for 0.5 s;"
        f" the 20 samples received are in {partial}\n"
    )
    assert not output.exists()
    assert len(samples(partial, "afr.alpha_hat")[0]) == 20


def test_an_unknown_signal_names_the_close_ones_before_connecting(tmp_path, key, capsys):
    code = measure("nobody", GASOLINE, key, tmp_path / "m.mf4", "--signals", "afr.alpha_hat,afr.alpha")
    assert code == 2
    assert capsys.readouterr().err == (
        "ecu-runtime cal: error: afr.alpha: no such measurement in this ECU's A2L;"
        " did you mean afr.alpha_hat, afr.phi_command, afr.maf_valid?\n"
    )
    assert list(tmp_path.iterdir()) == [key]


def test_an_existing_output_is_not_overwritten(tmp_path, key, capsys):
    output = tmp_path / "m.mf4"
    output.write_bytes(b"earlier")
    assert measure("nobody", GASOLINE, key, output, "--signals", "afr.alpha_hat") == 2
    assert capsys.readouterr().err == (
        f"ecu-runtime cal: error: {output}: exists; choose another name or pass --force to replace it\n"
    )
    assert output.read_bytes() == b"earlier"


def test_without_an_ecu_it_is_one_line_and_no_file(tmp_path, key, capsys):
    output = tmp_path / "m.mf4"
    code = measure(
        unique_channel("none"), GASOLINE, key, output, "--signals", "afr.alpha_hat", "--timeout", "0.2"
    )
    assert code == 2
    assert capsys.readouterr().err == (
        "ecu-runtime cal: error: CONNECT: no answer from the ECU (is ecu-runtime run serving XCP?)\n"
    )
    assert sorted(tmp_path.iterdir()) == [key]


def test_every_measurement_belongs_to_an_event_channel_of_the_slave():
    layout = CalibrationLayout.from_calibration(load_calibration(DIESEL))
    registry = measurement_registry(layout, DB)
    assert {m.event for m in registry.measurements} == {event.name for event in DEFAULT_EVENTS}
    by_event = {m.name: m.event for m in registry.measurements}
    assert by_event["afr.alpha_hat"] == STEP_EVENT and by_event["knock_result.cycle"] == KNOCK_EVENT


def test_a_group_that_starts_after_the_wrap_lies_after_the_first_sample_of_all():
    origin = TIMESTAMP_SPAN - 7  # the step list's first sample, 7 µs before the wrap
    assert unwrapped_ticks([3, 25_003], origin).tolist() == [TIMESTAMP_SPAN + 3, TIMESTAMP_SPAN + 25_003]
    assert unwrapped_ticks([origin, 18], origin).tolist() == [origin, TIMESTAMP_SPAN + 18]


def test_releases_the_ecu_skipped_are_counted_as_gaps(stack, tmp_path, key, capsys):
    output = tmp_path / "meas.mf4"
    with firing(stack, 12.0, skipped=frozenset({10, 20, 21})) as (channel, _):
        assert measure(channel, GASOLINE, key, output, "--signals", "afr.alpha_hat", "--duration", "0.5") == 0
    t, _ = samples(output, "afr.alpha_hat")
    text = capsys.readouterr().out
    gaps = "2 gaps (3 periods without a sample)"
    assert text == f"measured to {output}: task_25ms: {len(t)} samples of 1 signal, {gaps}\n"
    steps = [round((b - a) / PERIOD_S) for a, b in itertools.pairwise(t)]
    assert sorted(steps)[-2:] == [2, 3] and set(steps) == {1, 2, 3}
