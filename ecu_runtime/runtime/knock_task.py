"""The crank-angle-synchronous knock task: CRANK_SYNC + KNOCK_SAMPLES → one cycle's result → ECU_KNOCK.

An event task (driven by frames, not by the 25 ms clock): every frame passes the contract's E2E
check (length, CRC, alive counter per id), CRANK_SYNC opens a window, KNOCK_SAMPLES fill it, and
a window is processed the moment its last frame arrives or it is declared lost. Every cycle gets
an ECU_KNOCK: the result, or KnockValid = 0 for a lost or invalid window and for cycles whose
CRANK_SYNC never arrived (known from the counter jump; at most ``MAX_SKIPPED_REPORTED`` per jump,
so a long outage costs bounded work). Samples are read as one int16 view whose layout is checked
against the DBC at start (`int16_block`); the headers are decoded, and every frame checked, by the
message's layout (`ecu_runtime.can.layout`).
"""

from __future__ import annotations

import copy
import math
import re
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import can
import cantools
import numpy as np

from ecu_runtime.calibration import Calibration
from ecu_runtime.can.bus import Transmit
from ecu_runtime.can.codec import TxMessage, int16_block
from ecu_runtime.can.e2e import CounterCheck, CounterState
from ecu_runtime.can.layout import MessageLayout, count_drop, physical_values
from ecu_runtime.knock import KnockDetector, KnockResult, KnockWindow, OperatingPoint, WindowAssembler
from ecu_runtime.knock.blend import BlendSmoother
from ecu_runtime.knock.from_calibration import knock_settings
from ecu_runtime.knock.settings import KnockSettings
from ecu_runtime.runtime.timing import HistogramState, LatencyHistogram

SYNC_FIELDS = ("CycleCounter", "WindowStart", "EngineSpeed", "SampleRate", "SampleCount")
HEADER_FIELDS = ("CycleCounter", "FrameIndex", "SamplesInFrame", "SampleScale")
SAMPLE_SIGNAL = re.compile(r"Sample\d+")
MICRO = 1e-6  # SampleScale is in µV per LSB
MAX_SKIPPED_REPORTED = 8


@dataclass(slots=True)
class KnockCounters:
    sync_frames: int = 0
    sample_frames: int = 0
    malformed: int = 0
    checksum_errors: int = 0
    stale: int = 0
    lost_frames: int = 0
    results: int = 0
    invalid_results: int = 0
    skipped_cycles: int = 0


class _E2eGate:
    """One event message's layout and its E2E check (length, CRC, counter: repeat = stale) on this
    message's own alive counter."""

    def __init__(self, message: cantools.database.can.Message) -> None:
        self.layout = MessageLayout(message)
        self.counter = CounterCheck()

    def passes(self, data: bytes, counters: KnockCounters) -> bool:
        """True if the frame is intact and fresh; a dropped frame is counted in `counters`."""
        dropped = self.layout.e2e_check(data, self.counter)
        if dropped is None:
            counters.lost_frames += self.counter.lost
            return True
        count_drop(counters, dropped)
        return False


KnockRunning = tuple[KnockCounters, WindowAssembler, BlendSmoother, dict[str, int]]


class KnockTaskState(NamedTuple):
    running: KnockRunning
    """Copies of the counters, the window assembler, the blend smoothing and the detector's
    counts of invalid cycles."""
    alive_counters: tuple[CounterState, CounterState]
    """The E2E alive counters of CRANK_SYNC and KNOCK_SAMPLES."""
    last_cycle: int | None
    last_result: KnockResult | None
    processing: HistogramState
    tx_counter: int


class KnockTask:
    """Knock windows from the bus to ECU_KNOCK; `on_result(result, now_s)` sees every answer."""

    def __init__(
        self,
        settings: KnockSettings,
        db: cantools.database.Database,
        send: Transmit,
        on_result: Callable[[KnockResult, float], None] | None = None,
        stopwatch: Callable[[], float] = time.perf_counter,
    ) -> None:
        sync = db.get_message_by_name("CRANK_SYNC")
        samples = db.get_message_by_name("KNOCK_SAMPLES")
        self.counters = KnockCounters()
        self._sync_gate = _E2eGate(sync)
        self._samples_gate = _E2eGate(samples)
        self.frame_ids: tuple[int, ...] = (sync.frame_id, samples.frame_id)
        self._sync_fields = self._sync_gate.layout.select(SYNC_FIELDS)
        self._header_fields = self._samples_gate.layout.select(HEADER_FIELDS)
        names = [
            s.name for s in sorted(samples.signals, key=lambda s: s.start) if SAMPLE_SIGNAL.fullmatch(s.name)
        ]
        self._sample_offset, self._samples_per_frame = int16_block(samples, names)
        self._cycle_modulo = 1 << sync.get_signal_by_name("CycleCounter").length
        max_samples = int(sync.get_signal_by_name("SampleCount").maximum)
        self.assembler = WindowAssembler(self._samples_per_frame, max_samples, self._cycle_modulo)
        self._use(settings)
        knock_message = db.get_message_by_name("ECU_KNOCK")
        self._tx = TxMessage(knock_message)
        choices = knock_message.get_signal_by_name("BlendClass").choices
        self._sendable_classes = frozenset(str(name) for name in (choices or {}).values())
        """The class names ECU_KNOCK's BlendClass carries; another class of the blend map goes as SNA."""
        self._send = send
        self.on_result = on_result
        self._stopwatch = stopwatch
        self._last_cycle: int | None = None
        self.processing = LatencyHistogram()
        """Wall time from a window's last frame to its ECU_KNOCK being sent."""
        self.last_result: KnockResult | None = None

    def configure(self, cal: Calibration) -> None:
        """Take `cal`'s [knock] section from the next window on: the detector is rebuilt from it
        (filter, MFB75 maps, blend map, and its blend smoothing, which starts again), as is the
        operating point; its counts of invalid cycles go on, as do the window being assembled
        and the E2E checks. ValueError for a calibration without one. Call between two frames
        only."""
        if cal.knock is None:
            raise ValueError("the knock task needs a calibration with a [knock] section")
        invalid_cycles = self.detector.invalid_cycles
        self._use(knock_settings(cal.knock))
        self.detector.invalid_cycles = invalid_cycles

    def _use(self, settings: KnockSettings) -> None:
        self.detector = KnockDetector(settings)
        self.point = OperatingPoint(
            settings.load_imep_bar, settings.main_timing_deg_btdc, settings.pilot_pulse_ms
        )

    def state(self) -> KnockTaskState:
        """Its running state, copied, for `restore`: a replay's checkpoint (`replay.following`).
        The detector's filter and maps are settings; of it only the blend smoothing and the counts
        of invalid cycles run on."""
        return KnockTaskState(
            copy.deepcopy(self._running()),
            (self._sync_gate.counter.state(), self._samples_gate.counter.state()),
            self._last_cycle,
            self.last_result,
            self.processing.state(),
            self._tx.counter,
        )

    def restore(self, state: KnockTaskState) -> None:
        running = copy.deepcopy(state.running)
        self.counters, self.assembler, self.detector.smoother, self.detector.invalid_cycles = running
        self._sync_gate.counter.restore(state.alive_counters[0])
        self._samples_gate.counter.restore(state.alive_counters[1])
        self._last_cycle, self.last_result = state.last_cycle, state.last_result
        self.processing.restore(state.processing)
        self._tx.counter = state.tx_counter

    def _running(self) -> KnockRunning:
        detector = self.detector
        return self.counters, self.assembler, detector.smoother, detector.invalid_cycles

    def on_frame(self, msg: can.Message, now_s: float) -> None:
        data = bytes(msg.data)
        if msg.arbitration_id == self.frame_ids[0]:
            self._on_sync(data, now_s)
        else:
            self._on_samples(data, now_s)

    def _on_sync(self, data: bytes, now_s: float) -> None:
        self.counters.sync_frames += 1
        if not self._sync_gate.passes(data, self.counters):
            return
        started = self._stopwatch()
        h = physical_values(self._sync_fields, data)
        cycle = int(h["CycleCounter"])
        self._report_skipped(cycle, now_s)
        ended = self.assembler.on_sync(
            cycle, h["WindowStart"], h["EngineSpeed"], h["SampleRate"], int(h["SampleCount"])
        )
        for window in ended:
            self._answer(window, now_s, started)

    def _on_samples(self, data: bytes, now_s: float) -> None:
        self.counters.sample_frames += 1
        if not self._samples_gate.passes(data, self.counters):
            return
        started = self._stopwatch()
        h = physical_values(self._header_fields, data)
        count = int(h["SamplesInFrame"])
        # More samples than a frame holds (a value beyond the DBC's range): none, a bad frame.
        raw = (
            np.frombuffer(data, dtype="<i2", count=count, offset=self._sample_offset)
            if count <= self._samples_per_frame
            else _NO_SAMPLES
        )
        window = self.assembler.on_samples(
            int(h["CycleCounter"]), int(h["FrameIndex"]), raw, h["SampleScale"] * MICRO
        )
        if window is not None:
            self._answer(window, now_s, started)

    def _report_skipped(self, cycle: int, now_s: float) -> None:
        """Answer the cycles between the last header and this one: nothing of them arrived."""
        last, self._last_cycle = self._last_cycle, cycle
        if last is None:
            return
        skipped = (cycle - last - 1) % self._cycle_modulo
        self.counters.skipped_cycles += skipped
        for k in range(1, min(skipped, MAX_SKIPPED_REPORTED) + 1):
            self._send_result(_lost((last + k) % self._cycle_modulo), now_s)

    def _answer(self, window: KnockWindow, now_s: float, started: float) -> None:
        self._send_result(self.detector.process(window, self.point), now_s)
        self.processing.add(self._stopwatch() - started)

    def _send_result(self, result: KnockResult, now_s: float) -> None:
        self.counters.results += 1
        if not result.valid:
            self.counters.invalid_results += 1
        self.last_result = result
        blend = result.blend_fraction
        blend_class = result.blend_class
        self._tx.send(
            self._send,
            {
                "CycleCounter": result.cycle,
                "Mfb75Angle": _or_nan(result.mfb75_deg),
                "KnockIntegral": _or_nan(result.knock_int),
                "BlendEstimate": math.nan if blend is None else 100.0 * blend,
                "BlendClass": blend_class if blend_class in self._sendable_classes and blend_class else "SNA",
                "KnockValid": int(result.valid),
                "Mfb75Detected": int(result.mfb75_deg is not None),
            },
        )
        if self.on_result is not None:
            self.on_result(result, now_s)


def _or_nan(value: float | None) -> float:
    return math.nan if value is None else value


_NO_SAMPLES = np.empty(0)
_NO_SAMPLES.setflags(write=False)


def _lost(cycle: int) -> KnockResult:
    """The answer for a cycle of which no frame arrived."""
    return KnockResult(cycle, "lost", None, None, _NO_SAMPLES, 0, None, None, None)
