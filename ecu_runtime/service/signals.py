"""SIGINT/SIGTERM as a stop request the 25 ms loop polls at every release.

The handler only sets a flag: the executive checks it before each release, so the loop ends within
one period, after a complete step, and the service still sends its safe last command. A second
signal of the same kind falls back to the default action (the process ends at once), the usual
escape for a shutdown that hangs.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from types import FrameType

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class StopRequest:
    """Callable stop predicate for `Executive.run(stop=...)`, set by a signal or by `request`."""

    def __init__(self) -> None:
        self.reason: str | None = None
        self._event = threading.Event()

    def __call__(self) -> bool:
        return self._event.is_set()

    def request(self, reason: str) -> None:
        if self.reason is None:
            self.reason = reason
        self._event.set()

    def wait(self, timeout_s: float) -> bool:
        """Sleep up to `timeout_s` unless a stop is requested; True if it was."""
        return self._event.wait(timeout_s)

    def _on_signal(self, signum: int, frame: FrameType | None) -> None:
        self.request(signal.Signals(signum).name)
        signal.signal(signum, signal.SIG_DFL)


@contextmanager
def stop_on_signals(
    stop: StopRequest, signals: Sequence[signal.Signals] = STOP_SIGNALS
) -> Iterator[StopRequest]:
    """Install the handlers for the duration of the block and restore the previous ones after.

    Python lets only the main thread install handlers; elsewhere (a test running the service in a
    thread) this does nothing and the caller stops it through `stop.request`.
    """
    if threading.current_thread() is not threading.main_thread():
        yield stop
        return
    previous = {sig: signal.signal(sig, stop._on_signal) for sig in signals}
    try:
        yield stop
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
