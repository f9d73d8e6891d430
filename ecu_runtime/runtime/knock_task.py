"""The crank-angle-synchronous knock task: CRANK_SYNC + KNOCK_SAMPLES → one cycle's result → ECU_KNOCK.

An event task (driven by frames, not by the 25 ms clock): every frame passes the contract's E2E
check (length, CRC, alive counter per id), CRANK_SYNC opens a window, KNOCK_SAMPLES fill it, and
a window is processed the moment its last frame arrives or it is declared lost. Every cycle gets
an ECU_KNOCK: the result, or KnockValid = 0 for a lost or invalid window and for cycles whose
CRANK_SYNC never arrived (known from the counter jump; at most ``MAX_SKIPPED_REPORTED`` per jump,
so a long outage costs bounded work). Samples are read as one int16 view whose layout is checked
against the DBC at start (`int16_block`); the headers are decoded with cantools' compiled layout.
"""

from __future__ import annotations

import math
import re
import time
from collections.abc import Callable
from dataclasses import dataclass

import can
import cantools
import numpy as np

from ecu_runtime.calibration.knock_section import KnockSection
from ecu_runtime.can.bus import Transmit
from ecu_runtime.can.codec import TxMessage, int16_block, physical_decoder, require_e2e_layout
from ecu_runtime.can.e2e import CounterCheck, CounterResult, checksum_ok
from ecu_runtime.knock import KnockDetector, KnockResult, KnockWindow, OperatingPoint, WindowAssembler
from ecu_runtime.runtime.timing import LatencyHistogram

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
    """The contract's checks for one event message: exact length, CRC, counter (repeat = stale)."""

    def __init__(self, message: cantools.database.can.Message, counters: KnockCounters) -> None:
        require_e2e_layout(message)
        self.frame_id = message.frame_id
        self.length = message.length
        self.counter = CounterCheck()
        self.counters = counters

    def passes(self, data: bytes) -> bool:
        c = self.counters
        if len(data) != self.length:
            c.malformed += 1
            return False
        if not checksum_ok(self.frame_id, data):
            c.checksum_errors += 1
            return False
        if self.counter.update(data[1] & 0x0F) is CounterResult.REPEATED:
            c.stale += 1
            return False
        c.lost_frames += self.counter.lost
        return True


class KnockTask:
    """Knock windows from the bus to ECU_KNOCK; `on_result(result, now_s)` sees every answer."""

    def __init__(
        self,
        section: KnockSection,
        db: cantools.database.Database,
        send: Transmit,
        on_result: Callable[[KnockResult, float], None] | None = None,
        stopwatch: Callable[[], float] = time.perf_counter,
    ) -> None:
        sync = db.get_message_by_name("CRANK_SYNC")
        samples = db.get_message_by_name("KNOCK_SAMPLES")
        self.counters = KnockCounters()
        self._sync_gate = _E2eGate(sync, self.counters)
        self._samples_gate = _E2eGate(samples, self.counters)
        self.frame_ids: tuple[int, ...] = (sync.frame_id, samples.frame_id)
        self._decode_sync = physical_decoder(sync, SYNC_FIELDS)
        self._decode_header = physical_decoder(samples, HEADER_FIELDS)
        names = [
            s.name for s in sorted(samples.signals, key=lambda s: s.start) if SAMPLE_SIGNAL.fullmatch(s.name)
        ]
        self._sample_offset, self._samples_per_frame = int16_block(samples, names)
        self._cycle_modulo = 1 << sync.get_signal_by_name("CycleCounter").length
        max_samples = int(sync.get_signal_by_name("SampleCount").maximum)
        self.assembler = WindowAssembler(self._samples_per_frame, max_samples, self._cycle_modulo)
        self.detector = KnockDetector(section)
        self.point = OperatingPoint(
            section.load_imep_bar, section.main_timing_deg_btdc, section.pilot_pulse_ms
        )
        self._tx = TxMessage(db.get_message_by_name("ECU_KNOCK"))
        self._send = send
        self.on_result = on_result
        self._stopwatch = stopwatch
        self._last_cycle: int | None = None
        self.processing = LatencyHistogram()
        """Wall time from a window's last frame to its ECU_KNOCK being sent."""
        self.last_result: KnockResult | None = None

    def on_frame(self, msg: can.Message, now_s: float) -> None:
        data = bytes(msg.data)
        if msg.arbitration_id == self.frame_ids[0]:
            self._on_sync(data, now_s)
        else:
            self._on_samples(data, now_s)

    def _on_sync(self, data: bytes, now_s: float) -> None:
        self.counters.sync_frames += 1
        if not self._sync_gate.passes(data):
            return
        started = self._stopwatch()
        h = self._decode_sync(data)
        cycle = int(h["CycleCounter"])
        self._report_skipped(cycle, now_s)
        ended = self.assembler.on_sync(
            cycle, h["WindowStart"], h["EngineSpeed"], h["SampleRate"], int(h["SampleCount"])
        )
        for window in ended:
            self._answer(window, now_s, started)

    def _on_samples(self, data: bytes, now_s: float) -> None:
        self.counters.sample_frames += 1
        if not self._samples_gate.passes(data):
            return
        started = self._stopwatch()
        h = self._decode_header(data)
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
        self._tx.send(
            self._send,
            {
                "CycleCounter": result.cycle,
                "Mfb75Angle": _or_nan(result.mfb75_deg),
                "KnockIntegral": _or_nan(result.knock_int),
                "BlendEstimate": math.nan if blend is None else 100.0 * blend,
                "BlendClass": result.blend_class or "SNA",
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
