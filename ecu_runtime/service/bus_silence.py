"""A warning when no consumed frame has come for a second, and another when frames come back.

Without it, `run` on a bus where nothing sends what it consumes (the engine not started, the
wrong channel or interface, a cable off) sits in LIMP for ever and its log never says that
nothing arrives: the RX timeouts only fire after a first frame, and an interface that works
counts no errors.
"""

from __future__ import annotations

import logging
from collections.abc import Callable

from ecu_runtime.service.logs import log_event

SILENCE_S = 1.0


class SilenceWatch:
    """`bus_silent` after `silence_s` without a new consumed frame, `bus_frames_back` once one
    comes (both warnings, so that a log filtered to warnings shows the end too). `frames()` is
    the count of consumed frames received so far."""

    period_steps = 4
    """Checked every 100 ms: the resolution of the second."""

    def __init__(self, frames: Callable[[], int], silence_s: float = SILENCE_S) -> None:
        self.frames = frames
        self.silence_s = silence_s
        self.silent = False
        self.silences = 0
        self._count: int | None = None
        self._last_frame_s = 0.0

    def on_step(self, now_s: float) -> None:
        count = self.frames()
        if self._count is None:  # the first step: the silence is timed from here
            self._count, self._last_frame_s = count, now_s
        elif count != self._count:
            if self.silent:
                self.silent = False
                log_event(
                    "bus_frames_back",
                    "consumed frames arrive again",
                    logging.WARNING,
                    silent_s=round(now_s - self._last_frame_s, 3),
                )
            self._count, self._last_frame_s = count, now_s
        elif not self.silent and now_s - self._last_frame_s >= self.silence_s - 1e-9:
            self.silent = True
            self.silences += 1
            log_event(
                "bus_silent",
                f"no consumed frame for {self.silence_s:g} s"
                + ("" if count else " (none yet)")
                + ": is the engine sending, on this interface and channel?",
                logging.WARNING,
                frames_so_far=count,
            )
