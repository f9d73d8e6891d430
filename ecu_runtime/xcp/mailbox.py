"""Hand-over of an accepted calibration to the 25 ms task, at a step boundary only.

The calibration service validates and designs off the hot path and posts the result here; the
executive's input stage calls :meth:`CalibrationMailbox.take_pending` before the tasks of a release
run, and :func:`apply_change` swaps the controller and the mode settings between two steps, so a
step never sees half a calibration. A newer change replaces one not yet taken (each is complete,
built on the one before).

Swapping must not restart the loop: the new controller takes over the running state of the old
one — the estimate x̂, α̂ (clamped into new α bounds), the regressor filter, the last command and,
when the tracker gains did not change, the LQ integrator. When they did change, the new tracker
starts disengaged and the next closed-loop step re-engages it bumplessly on the new gains
(tracker.py), which also starts the adaptation's inhibit window as any loop transition does.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

from ecu_runtime.calibration import Calibration
from ecu_runtime.control.afr_controller import AfrController
from ecu_runtime.runtime.afr_task import AfrTask
from ecu_runtime.runtime.app import mode_settings
from ecu_runtime.runtime.modes import ModeManager, ModeSettings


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
    carry_controller_state(afr.controller, change.controller)
    afr.controller = change.controller
    retune_modes(afr.modes, mode_settings(change.calibration))


def carry_controller_state(old: AfrController, new: AfrController) -> None:
    """Move the running state of ``old`` into the freshly built ``new`` (see the module docstring)."""
    new.estimator = old.estimator
    if old.tracker.engaged and new.table is old.table and new.Kr == old.Kr:
        new.tracker.e = old.tracker.e
        new.tracker.engaged = True
        new.tracker.saturated = old.tracker.saturated
    a_old, a_new = old.adapter, new.adapter
    a_new.alpha_hat = min(max(a_old.alpha_hat, a_new.alpha_min), a_new.alpha_max)
    # The regressor is σ_DS times the filtered fuel/air ratio (adaptation.py): rescale for a new σ_DS.
    scale = a_new.sigma_base / a_old.sigma_base
    a_new._regressor = a_old._regressor * scale
    a_new.z = a_old.z * scale
    a_new._inhibit_left = min(a_old._inhibit_left, a_new.inhibit_steps)
    new._u_prev = old._u_prev
    new._fuel_air_prev = old._fuel_air_prev
    new._started = old._started


def retune_modes(modes: ModeManager, settings: ModeSettings) -> None:
    """New settings for a running mode manager; its learned air ratio and start time are kept."""
    modes.settings = settings
    modes._air_ratio_gain = min(1.0, settings.sample_time_s / settings.air_ratio_time_constant_s)
