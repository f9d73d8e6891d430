"""Assembly of one crank-angle window of knock samples from decoded CRANK_SYNC / KNOCK_SAMPLES frames.

A CRANK_SYNC header (cycle counter, window start angle, speed, sample rate, sample count) opens a
window; KNOCK_SAMPLES frames (cycle counter, frame index, int16 samples, scale) fill it, and it
completes when its last frame arrives. Every cycle whose header was seen ends in exactly one
:class:`KnockWindow`, valid or not, so the caller can answer every cycle (ECU_KNOCK):

* ``missing_frame``: the last frame arrived but an earlier one had not (a frame that arrives after
  the last one is counted missing too: the window was due);
* ``out_of_order``: a frame arrived after a later-indexed one (CAN keeps one sender's frames in
  order, so this is a fault, even though the data could be placed by index);
* ``duplicate_frame``: a frame index arrived twice;
* ``bad_frame``: an index beyond the sample count, fewer samples than the frame must carry, or a
  scale that is not a positive finite number;
* ``lost``: a new header arrived before the last frame (or :meth:`WindowAssembler.abandon`);
* ``bad_header``: a sample count beyond the buffer, or a non-positive or non-finite speed, rate or
  angle;
* ``duplicate_sync``: a second header with the counter of the window still being filled.

A jump of the header's cycle counter skips cycles whose headers never arrived: they are counted
under ``cycle_jump`` (one per skipped cycle) but produce no window, as nothing is known of them;
the cycle that arrives is assembled normally, since its own header and frames are consistent.
Frames whose counter is not that of the open window are counted as stray and ignored (if one was
the open window's frame with a corrupted counter, that window ends ``missing_frame``).

Nothing here raises on bad input and memory is fixed at construction: two sample buffers used in
turn and one received-flag array.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from ecu_runtime.knock.integrals import samples_per_degree

__all__ = ["INVALID_REASONS", "KnockWindow", "WindowAssembler"]

INVALID_REASONS = (
    "missing_frame",
    "out_of_order",
    "duplicate_frame",
    "bad_frame",
    "lost",
    "bad_header",
    "duplicate_sync",
)
"""Reasons a cycle's window is invalid; ``WindowAssembler.invalid_cycles`` counts each."""

_EMPTY = np.empty(0)
_EMPTY.setflags(write=False)


@dataclass(frozen=True, slots=True)
class KnockWindow:
    """One cycle's knock samples (signal units), or the reason the cycle has none.

    ``samples`` is a read-only view into the assembler's buffers, valid until the window after the
    next one completes; copy it to keep it longer.
    """

    cycle: int
    start_deg: float
    speed_rpm: float
    fs_hz: float
    samples: np.ndarray
    reason: str | None = None

    @property
    def valid(self) -> bool:
        return self.reason is None

    @property
    def samples_per_deg(self) -> float:
        return samples_per_degree(self.fs_hz, self.speed_rpm)


@dataclass(slots=True)
class _Open:
    """The window being filled."""

    cycle: int
    start_deg: float
    speed_rpm: float
    fs_hz: float
    n_samples: int
    n_frames: int
    received: int = 0
    highest: int = -1
    decided: bool = False


@dataclass(slots=True)
class AssemblyCounters:
    """What the assembler saw, for diagnostics."""

    completed: int = 0
    invalid_cycles: dict[str, int] = field(default_factory=lambda: dict.fromkeys(INVALID_REASONS, 0))
    cycle_jump: int = 0
    stray_frames: int = 0
    ignored_frames: int = 0
    ignored_syncs: int = 0


def _is_int(value: object) -> bool:
    return isinstance(value, int | np.integer) and not isinstance(value, bool)


def _store(target: np.ndarray, samples: np.ndarray | Sequence[float], scale: float) -> bool:
    """Write ``samples[:len(target)] * scale`` into ``target``; False if the frame is unusable."""
    try:
        if not (math.isfinite(scale) and scale > 0) or len(samples) < target.size:
            return False
        np.multiply(np.asarray(samples[: target.size], dtype=float), scale, out=target)
    except (TypeError, ValueError, OverflowError):
        return False
    return bool(np.isfinite(target).all())


class WindowAssembler:
    """Builds :class:`KnockWindow` objects from decoded frames; pure Python, fixed memory.

    ``samples_per_frame`` is how many int16 samples one KNOCK_SAMPLES frame carries (the last frame
    of a window may carry fewer), ``max_samples`` the longest window accepted, ``cycle_modulo`` the
    wrap of the cycle counter (256 for an 8-bit counter).
    """

    def __init__(self, samples_per_frame: int, max_samples: int, cycle_modulo: int = 256) -> None:
        if samples_per_frame < 1 or max_samples < 1 or cycle_modulo < 2:
            raise ValueError(
                f"need samples_per_frame >= 1, max_samples >= 1, cycle_modulo >= 2; got "
                f"{samples_per_frame!r}, {max_samples!r}, {cycle_modulo!r}"
            )
        self.samples_per_frame = samples_per_frame
        self.max_samples = max_samples
        self.cycle_modulo = cycle_modulo
        self._buffers = (np.zeros(max_samples), np.zeros(max_samples))
        self._active = 0
        self._received = np.zeros(-(-max_samples // samples_per_frame), dtype=bool)
        self._open: _Open | None = None
        self._last_cycle: int | None = None
        self.counters = AssemblyCounters()

    @property
    def invalid_cycles(self) -> dict[str, int]:
        """Invalid cycles so far, by reason."""
        return self.counters.invalid_cycles

    @property
    def open_cycle(self) -> int | None:
        """Cycle counter of the window being filled, if any (for a caller's timeout)."""
        return None if self._open is None or self._open.decided else self._open.cycle

    def on_sync(
        self, cycle: int, start_deg: float, speed_rpm: float, fs_hz: float, n_samples: int
    ) -> tuple[KnockWindow, ...]:
        """Open the window of a CRANK_SYNC header; returns the windows this header ends.

        Those are the previous window if it was still open (``lost``, or ``duplicate_sync`` when this
        header repeats its counter) and this one if its header is unusable (``bad_header``).
        """
        ended: list[KnockWindow] = []
        is_open = self._open is not None and not self._open.decided
        counter_usable = _is_int(cycle) and 0 <= cycle < self.cycle_modulo
        if counter_usable and cycle == self._last_cycle:
            if is_open:
                ended.append(self._decide("duplicate_sync"))
            else:
                self.counters.ignored_syncs += 1
            return tuple(ended)
        if is_open:
            ended.append(self._decide("lost"))
        if counter_usable:
            if self._last_cycle is not None:
                self.counters.cycle_jump += (cycle - self._last_cycle - 1) % self.cycle_modulo
            self._last_cycle = cycle
        usable = counter_usable and self._header_usable(start_deg, speed_rpm, fs_hz, n_samples)
        frames = -(-n_samples // self.samples_per_frame) if usable else 0
        self._open = _Open(cycle, start_deg, speed_rpm, fs_hz, n_samples if usable else 0, frames)
        if not usable:
            ended.append(self._decide("bad_header"))
            return tuple(ended)
        self._received[:frames] = False
        return tuple(ended)

    def on_samples(
        self, cycle: int, index: int, samples: np.ndarray | Sequence[float], scale: float
    ) -> KnockWindow | None:
        """Add one KNOCK_SAMPLES frame; returns the window when this frame ends it, else None."""
        window = self._open
        if window is None or cycle != window.cycle:
            self.counters.stray_frames += 1
            return None
        if window.decided:
            self.counters.ignored_frames += 1
            return None
        reason = self._add_frame(window, index, samples, scale)
        if reason is None:
            if window.highest < window.n_frames - 1:
                return None
            if window.received == window.n_frames:
                return self._complete()
            reason = "missing_frame"
        return self._decide(reason)

    def _add_frame(
        self, window: _Open, index: int, samples: np.ndarray | Sequence[float], scale: float
    ) -> str | None:
        """Store one frame of the open window; the reason it makes the window invalid, if it does."""
        if not (_is_int(index) and 0 <= index < window.n_frames):
            return "bad_frame"
        if self._received[index]:
            return "duplicate_frame"
        if index < window.highest:
            return "out_of_order"
        begin = index * self.samples_per_frame
        count = min(self.samples_per_frame, window.n_samples - begin)
        if not _store(self._buffers[self._active][begin : begin + count], samples, scale):
            return "bad_frame"
        self._received[index] = True
        window.received += 1
        window.highest = index
        return None

    def abandon(self) -> KnockWindow | None:
        """Declare the open window lost (a caller's timeout); None if no window is open."""
        if self._open is None or self._open.decided:
            return None
        return self._decide("lost")

    def _header_usable(self, start_deg: float, speed_rpm: float, fs_hz: float, n_samples: int) -> bool:
        try:
            finite = all(math.isfinite(v) for v in (start_deg, speed_rpm, fs_hz))
        except TypeError:
            return False
        return (
            finite
            and speed_rpm > 0
            and fs_hz > 0
            and _is_int(n_samples)
            and 2 <= n_samples <= self.max_samples
        )

    def _decide(self, reason: str) -> KnockWindow:
        window = self._open
        assert window is not None
        window.decided = True
        self.counters.invalid_cycles[reason] += 1
        return KnockWindow(window.cycle, window.start_deg, window.speed_rpm, window.fs_hz, _EMPTY, reason)

    def _complete(self) -> KnockWindow:
        window = self._open
        assert window is not None
        window.decided = True
        self.counters.completed += 1
        samples = self._buffers[self._active][: window.n_samples]
        self._active ^= 1
        view = samples.view()
        view.setflags(write=False)
        return KnockWindow(window.cycle, window.start_deg, window.speed_rpm, window.fs_hz, view)
