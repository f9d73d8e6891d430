"""SIGTERM/SIGINT become a stop request; the previous handlers come back afterwards."""

from __future__ import annotations

import os
import signal
import threading

from ecu_runtime.service.signals import StopRequest, stop_on_signals


def test_sigterm_sets_the_stop_request_with_its_name():
    stop = StopRequest()
    before = signal.getsignal(signal.SIGTERM)
    with stop_on_signals(stop):
        assert not stop()
        os.kill(os.getpid(), signal.SIGTERM)
        assert stop.wait(1.0)
        assert signal.getsignal(signal.SIGTERM) == signal.SIG_DFL  # a second one ends the process
    assert stop.reason == "SIGTERM"
    assert signal.getsignal(signal.SIGTERM) == before


def test_first_reason_is_kept():
    stop = StopRequest()
    stop.request("SIGINT")
    stop.request("duration")
    assert stop() and stop.reason == "SIGINT"


def test_outside_the_main_thread_nothing_is_installed():
    stop = StopRequest()
    before = signal.getsignal(signal.SIGINT)
    seen = []

    def body() -> None:
        with stop_on_signals(stop):
            seen.append(signal.getsignal(signal.SIGINT))

    thread = threading.Thread(target=body)
    thread.start()
    thread.join()
    assert seen == [before]
