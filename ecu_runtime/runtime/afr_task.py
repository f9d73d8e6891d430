"""The 25 ms AFR task: validated CAN inputs → mode → controller step → INJECTOR_CMD.

It owns no timing (the executive calls `on_step`) and no bus (it is handed a `Transmit`), so
the same task runs in real time on SocketCAN and in lockstep on the virtual bus.
"""

from __future__ import annotations

from dataclasses import dataclass

from ecu_runtime.calibration import Calibration
from ecu_runtime.can.bus import Transmit
from ecu_runtime.can.codec import TxMessage
from ecu_runtime.control.afr_controller import ControllerState
from ecu_runtime.control.from_calibration import build_controller, restarted_alpha
from ecu_runtime.control.gain_table import GainTable
from ecu_runtime.runtime.from_calibration import mode_settings
from ecu_runtime.runtime.modes import Mode, ModeDecision, ModeManager, ModeState
from ecu_runtime.runtime.sensor_inputs import SensorInputs, SensorReader


@dataclass(init=False)
class AfrStatus:
    """What the last step decided, for ECU_STATUS, the run recorder and XCP measurements.

    Like the step's other records (SensorInputs, ModeDecision, FuelCommand, AfrStepResult): a
    dataclass for equality and repr, with an __init__ of its own, which mypyc compiles (the
    generated one, or a NamedTuple's __new__, would run as Python in every step)."""

    t_s: float
    mode: Mode
    lambda_reference: float
    lambda_measured: float | None
    lambda_estimate: float
    alpha_hat: float
    ethanol_percent: float
    phi_command: float
    pulse_ms: float
    fuel_mg: float
    speed_rpm: float
    """The speed the step used: the measured one, else the last valid one held (0 if none)."""
    air_g_per_s: float
    """The air the step used: the MAF, else its speed-density estimate."""
    speed_valid: bool
    maf_valid: bool
    lambda_valid: bool
    adaptation_active: bool

    def __init__(
        self,
        t_s: float,
        mode: Mode,
        lambda_reference: float,
        lambda_measured: float | None,
        lambda_estimate: float,
        alpha_hat: float,
        ethanol_percent: float,
        phi_command: float,
        pulse_ms: float,
        fuel_mg: float,
        speed_rpm: float,
        air_g_per_s: float,
        speed_valid: bool,
        maf_valid: bool,
        lambda_valid: bool,
        adaptation_active: bool,
    ) -> None:
        self.t_s = t_s
        self.mode = mode
        self.lambda_reference = lambda_reference
        self.lambda_measured = lambda_measured
        self.lambda_estimate = lambda_estimate
        self.alpha_hat = alpha_hat
        self.ethanol_percent = ethanol_percent
        self.phi_command = phi_command
        self.pulse_ms = pulse_ms
        self.fuel_mg = fuel_mg
        self.speed_rpm = speed_rpm
        self.air_g_per_s = air_g_per_s
        self.speed_valid = speed_valid
        self.maf_valid = maf_valid
        self.lambda_valid = lambda_valid
        self.adaptation_active = adaptation_active


AfrTaskState = tuple[AfrStatus | None, ControllerState, ModeState, int]


class AfrTask:
    period_steps = 1

    def __init__(
        self,
        cal: Calibration,
        table: GainTable,
        sensors: SensorReader,
        injector_cmd: TxMessage,
        send: Transmit,
    ) -> None:
        """`table`: the gain table designed for `cal` (see `configure`)."""
        self.calibration = cal
        self.controller = build_controller(cal, table)
        self.modes = ModeManager(mode_settings(cal))
        self.sensors = sensors
        self.injector_cmd = injector_cmd
        self.send = send
        self.status: AfrStatus | None = None

    def configure(self, cal: Calibration, table: GainTable) -> None:
        """Take `cal` from the next step on, keeping the loop's running state: a controller built
        for it on `table` (its gain table: designing one takes far longer than a step, so the
        caller does it off the step, as a calibration write's worker does) takes over the old
        one's (`AfrController.adopt_state`), and the mode manager keeps what it learned
        (`ModeManager.retune`). A new alpha_initial restarts α̂ from it (`restarted_alpha`): the
        initial estimate is what a write of it asks for. Call between two steps only."""
        controller = build_controller(cal, table)
        controller.adopt_state(self.controller)
        restart = restarted_alpha(self.calibration, cal)
        if restart is not None:
            controller.adapter.alpha_hat = restart
        self.controller = controller
        self.calibration = cal
        self.modes.retune(mode_settings(cal))

    def state(self) -> AfrTaskState:
        """The last status, the controller's and the mode manager's running state and the
        command's E2E counter, for `restore`: a replay's checkpoint (`replay.following`). The RX
        monitors it reads are the runtime's."""
        return self.status, self.controller.state(), self.modes.state(), self.injector_cmd.counter

    def restore(self, state: AfrTaskState) -> None:
        status, controller, modes, self.injector_cmd.counter = state
        self.status = status  # never changed once made
        self.controller.restore(controller)
        self.modes.restore(modes)

    def on_step(self, now_s: float) -> None:
        inputs = self.sensors.read()
        decision = self.modes.decide(inputs, now_s)
        if decision.fuel_enabled:
            self.status = self._run_controller(inputs, decision, now_s)
        else:
            self.status = self._no_fuel(inputs, decision, now_s)
        s = self.status
        self.injector_cmd.send(
            self.send,
            {
                "Mode": int(s.mode),
                "InjectorPulse": s.pulse_ms,
                "FuelMass": s.fuel_mg,
                "PhiCommand": s.phi_command,
            },
        )

    def _run_controller(self, inputs: SensorInputs, decision: ModeDecision, now_s: float) -> AfrStatus:
        result = self.controller.step(
            decision.speed_rpm,
            decision.air_g_per_s,
            inputs.lambda_measured,
            decision.lambda_reference,
            decision.closed_loop,
            adapt=decision.adapt,
        )
        return AfrStatus(
            t_s=now_s,
            mode=decision.mode,
            lambda_reference=decision.lambda_reference,
            lambda_measured=inputs.lambda_measured,
            lambda_estimate=result.lambda_estimate,
            alpha_hat=result.alpha_hat,
            ethanol_percent=result.ethanol_percent,
            phi_command=result.u,
            pulse_ms=result.fuel.pulse_ms,
            fuel_mg=result.fuel.fuel_mg,
            speed_rpm=decision.speed_rpm,
            air_g_per_s=decision.air_g_per_s,
            speed_valid=inputs.speed_rpm is not None,
            maf_valid=inputs.air_g_per_s is not None,
            lambda_valid=inputs.lambda_measured is not None,
            adaptation_active=result.adaptation_gain > 0.0 and not result.adaptation_inhibited,
        )

    def _no_fuel(self, inputs: SensorInputs, decision: ModeDecision, now_s: float) -> AfrStatus:
        """No speed has ever been seen: the engine is not known to turn, so nothing is injected."""
        adapter = self.controller.adapter
        return AfrStatus(
            t_s=now_s,
            mode=decision.mode,
            lambda_reference=decision.lambda_reference,
            lambda_measured=inputs.lambda_measured,
            lambda_estimate=inputs.lambda_measured or decision.lambda_reference,
            alpha_hat=adapter.alpha_hat,
            ethanol_percent=self.controller.ethanol_percent(adapter.alpha_hat),
            phi_command=0.0,
            pulse_ms=0.0,
            fuel_mg=0.0,
            speed_rpm=decision.speed_rpm,
            air_g_per_s=decision.air_g_per_s,
            speed_valid=False,
            maf_valid=inputs.air_g_per_s is not None,
            lambda_valid=inputs.lambda_measured is not None,
            adaptation_active=False,
        )
