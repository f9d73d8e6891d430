"""The last INJECTOR_CMD the service sends before it stops.

The injector driver (hil_sim's engine, a real injector stage) holds the last good command until
its own timeout, and the runtime stopping does not stop the engine: a restart by systemd takes a
second or two, and on a vehicle a fuel cut at speed is an abrupt loss of power, not a safe state.
So the last command is the one that is safe to *hold* without the controller: what LIMP commands
when λ is lost, i.e. open loop at `references.open_loop_lambda` with α̂ frozen (eq. 3.3 with the
last identified fuel gain), at the last valid speed and the measured air (or the learned
speed-density air when MAF is not valid). Mode says LIMP, so the receiver knows it is degraded.
Regeneration is never held (a held rich command would run the engine off its lean reference).
Only when no speed was ever seen (the engine is not known to turn) the command is zero fuel, as the
runtime itself would send.
"""

from __future__ import annotations

from dataclasses import dataclass

from ecu_runtime.control.fueling import fuel_command
from ecu_runtime.runtime.afr_task import AfrTask
from ecu_runtime.runtime.modes import Mode


@dataclass(frozen=True)
class SafeCommand:
    mode: Mode
    pulse_ms: float
    fuel_mg: float
    phi_command: float
    alpha_hat: float
    speed_rpm: float
    air_g_per_s: float
    fuel_enabled: bool

    def signals(self) -> dict[str, float]:
        return {
            "Mode": int(self.mode),
            "InjectorPulse": self.pulse_ms,
            "FuelMass": self.fuel_mg,
            "PhiCommand": self.phi_command,
        }


def safe_command(afr: AfrTask, now_s: float) -> SafeCommand:
    """The LIMP open-loop command at the current operating point (see the module docstring)."""
    decision = afr.modes.decide(afr.sensors.read().without_lambda(), now_s)
    controller = afr.controller
    alpha_hat = controller.adapter.alpha_hat
    if not decision.fuel_enabled:
        return SafeCommand(
            Mode.LIMP, 0.0, 0.0, 0.0, alpha_hat, decision.speed_rpm, decision.air_g_per_s, False
        )
    fuel = fuel_command(
        1.0 / afr.modes.settings.open_loop_lambda,
        alpha_hat,
        controller.adapter.sigma_base,
        decision.air_g_per_s,
        decision.speed_rpm,
        controller.injector,
    )
    return SafeCommand(
        Mode.LIMP,
        fuel.pulse_ms,
        fuel.fuel_mg,
        fuel.phi_applied,
        alpha_hat,
        decision.speed_rpm,
        decision.air_g_per_s,
        True,
    )


def send_safe_command(afr: AfrTask, now_s: float) -> tuple[SafeCommand, bool]:
    """Build and send it through the task's own sender (E2E counter continues); True if sent."""
    command = safe_command(afr, now_s)
    return command, afr.injector_cmd.send(afr.send, command.signals())
