"""Hand-over of an accepted calibration to the 25 ms task, at a step boundary only.

The calibration service validates and designs off the hot path and posts the result here; the
executive's input stage calls :meth:`CalibrationMailbox.take_pending` before the tasks of a release
run, and :func:`apply_change` hands the calibration to each task's `configure` between two steps,
so a step never sees half a calibration. A newer change replaces one not yet taken (each is
complete, built on the one before).

Configuring must not restart the loop: the AFR task's new controller takes over the running state
of the old one and its mode manager keeps what it learned (`AfrTask.configure`); the knock task
rebuilds its detector from the new [knock] section (`KnockTask.configure`).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

from ecu_runtime.calibration import Calibration
from ecu_runtime.control.afr_controller import AfrController
from ecu_runtime.runtime.afr_task import AfrTask
from ecu_runtime.runtime.knock_task import KnockTask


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


def apply_change(afr: AfrTask, knock: KnockTask | None, change: CalibrationChange) -> None:
    """Make ``change`` the calibration of the tasks (the knock task's, if the runtime has one);
    call between two steps only. The AFR task takes the gain table the service designed."""
    afr.configure(change.calibration, change.controller.table)
    if knock is not None:
        knock.configure(change.calibration)
