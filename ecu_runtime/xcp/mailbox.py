"""Hand-over of an accepted calibration to the 25 ms task, at a step boundary only.

The calibration service validates and designs off the hot path and posts the result here; the
executive's input stage calls :meth:`CalibrationMailbox.take_pending` before the tasks of a release
run, and :func:`apply_change` swaps the controller and the mode settings between two steps, so a
step never sees half a calibration. A newer change replaces one not yet taken (each is complete,
built on the one before).

Swapping must not restart the loop: the new controller takes over the running state of the old
one (`AfrController.adopt_state`) and the mode manager keeps what it learned (`ModeManager.retune`).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

from ecu_runtime.calibration import Calibration
from ecu_runtime.control.afr_controller import AfrController
from ecu_runtime.runtime.afr_task import AfrTask
from ecu_runtime.runtime.app import mode_settings


@dataclass(frozen=True)
class CalibrationChange:
    """A validated calibration and the controller designed for it."""

    calibration: Calibration
    controller: AfrController
    sequence: int


class CalibrationMailbox:
    """One slot, written by the calibration worker, emptied by the 25 ms task."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._pending: CalibrationChange | None = None

    def post(self, change: CalibrationChange) -> None:
        with self._lock:
            self._pending = change

    def take_pending(self) -> CalibrationChange | None:
        with self._lock:
            change, self._pending = self._pending, None
        return change


def apply_change(afr: AfrTask, change: CalibrationChange) -> None:
    """Make ``change`` the calibration of ``afr``; call between two steps only."""
    change.controller.adopt_state(afr.controller)
    afr.controller = change.controller
    afr.modes.retune(mode_settings(change.calibration))
