"""One 25 ms AFR step: estimator, tracker or feed-forward, α adaptation and fuel, in that order.

Everything is in Φ = 1/λ, the state of the plant model: y is the sensor's Φ, r the reference Φ.
Open loop (lean operation) commands u = r, which (3.3) turns into the fuel that gives Φ = r when
α̂ = α; closed loop (LNT regeneration) runs the LQ-integral tracker. Transitions are bumpless and
start the adaptation's inhibit window. Without a valid λ the loop cannot close, so a closed-loop
request then runs open loop (the executive reports it as LIMP), and the estimator coasts.
"""

from __future__ import annotations

from dataclasses import dataclass

from ecu_runtime.control.adaptation import AdaptationGains, AdapterState, FuelGainAdapter
from ecu_runtime.control.estimator import StateEstimator
from ecu_runtime.control.fueling import FuelCommand, InjectorModel, ethanol_content_percent, fuel_command
from ecu_runtime.control.gain_table import GainTable, ScheduledGains
from ecu_runtime.control.plant import Vector3
from ecu_runtime.control.tracker import LqIntegralTracker

ControllerState = tuple[Vector3, tuple[float, bool, bool], AdapterState, float, float, bool]


@dataclass(init=False)
class AfrStepResult:
    """What a step decided; all values are those applied to the engine."""

    u: float
    fuel: FuelCommand
    alpha_hat: float
    ethanol_percent: float
    lambda_estimate: float
    closed_loop: bool
    adaptation_gain: float
    adaptation_inhibited: bool

    def __init__(
        self,
        u: float,
        fuel: FuelCommand,
        alpha_hat: float,
        ethanol_percent: float,
        lambda_estimate: float,
        closed_loop: bool,
        adaptation_gain: float,
        adaptation_inhibited: bool,
    ) -> None:
        self.u = u
        self.fuel = fuel
        self.alpha_hat = alpha_hat
        self.ethanol_percent = ethanol_percent
        self.lambda_estimate = lambda_estimate
        self.closed_loop = closed_loop
        self.adaptation_gain = adaptation_gain
        self.adaptation_inhibited = adaptation_inhibited


class AfrController:
    """The per-step objects wired together; owns no I/O and no clock."""

    def __init__(
        self,
        table: GainTable,
        estimator: StateEstimator,
        tracker: LqIntegralTracker,
        adapter: FuelGainAdapter,
        gains: AdaptationGains,
        injector: InjectorModel,
        Kr: float,
        alpha_blend: float,
        blend_ethanol_percent: float,
    ) -> None:
        self.table = table
        self.estimator = estimator
        self.tracker = tracker
        self.adapter = adapter
        self.adaptation_gains = gains
        self.injector = injector
        self.Kr = Kr
        self.alpha_blend = alpha_blend
        self.blend_ethanol_percent = blend_ethanol_percent
        self._u_prev = 0.0
        self._fuel_air_prev = 0.0
        self._started = False

    def step(
        self,
        speed_rpm: float,
        air_g_per_s: float,
        lambda_measured: float | None,
        lambda_reference: float,
        closed_loop_request: bool,
        adapt: bool = True,
    ) -> AfrStepResult:
        """Run one sample. `lambda_measured` is None when the sensor is not valid; with
        `adapt` False α̂ is frozen (the regressor keeps running)."""
        g = self.table.lookup(speed_rpm)
        if lambda_measured is not None and not lambda_measured > 0.0:
            lambda_measured = None
        y = None if lambda_measured is None else 1.0 / lambda_measured
        r = 1.0 / lambda_reference
        if not self._started:
            self._start(y if y is not None else r)
        x_hat = self.estimator.step(y, self._u_prev, g.A, g.B, g.Kf)
        closed_loop = closed_loop_request and y is not None
        if closed_loop != self.tracker.engaged:
            self._transition(closed_loop, x_hat, r, g)
        lambda_error = 0.0 if lambda_measured is None else lambda_measured - lambda_reference
        gain = self.adaptation_gains.gain_for(closed_loop, lambda_error) if adapt else 0.0
        alpha_hat = self.adapter.step(y, self._fuel_air_prev, gain, g.A, g.B)
        u = self.tracker.step(x_hat, y, r, g.Kx, g.Ke, self.Kr) if closed_loop and y is not None else r
        fuel = fuel_command(u, alpha_hat, self.adapter.sigma_base, air_g_per_s, speed_rpm, self.injector)
        self._u_prev = fuel.phi_applied
        self._fuel_air_prev = fuel.fuel_air_ratio
        return AfrStepResult(
            u=fuel.phi_applied,
            fuel=fuel,
            alpha_hat=alpha_hat,
            ethanol_percent=self.ethanol_percent(alpha_hat),
            lambda_estimate=1.0 / self.estimator.phi_sensor,
            closed_loop=closed_loop,
            adaptation_gain=gain,
            adaptation_inhibited=self.adapter.inhibited,
        )

    def adopt_state(self, old: AfrController) -> None:
        """Take over the running state of ``old`` (a calibration swap between two steps): the
        estimate x̂, α̂ and the regressor, the last command and, when the tracker gains are the
        same, the LQ integrator. With new gains the tracker stays disengaged, and the next
        closed-loop step engages it bumplessly on them (which starts the inhibit window too)."""
        self.estimator = old.estimator
        if old.tracker.engaged and self.table is old.table and self.Kr == old.Kr:
            self.tracker.adopt(old.tracker)
        self.adapter.adopt(old.adapter)
        self._u_prev = old._u_prev
        self._fuel_air_prev = old._fuel_air_prev
        self._started = old._started

    def state(self) -> ControllerState:
        """The running state (what `adopt_state` takes over), for `restore`: a replay's
        checkpoint (`replay.following`). The gains and the table are settings, not state."""
        return (
            self.estimator.x_hat,
            self.tracker.state(),
            self.adapter.state(),
            self._u_prev,
            self._fuel_air_prev,
            self._started,
        )

    def restore(self, state: ControllerState) -> None:
        x_hat, tracker, adapter, self._u_prev, self._fuel_air_prev, self._started = state
        self.estimator.x_hat = x_hat
        self.tracker.restore(tracker)
        self.adapter.restore(adapter)

    def ethanol_percent(self, alpha_hat: float) -> float:
        return ethanol_content_percent(alpha_hat, self.alpha_blend, self.blend_ethanol_percent)

    def _start(self, phi: float) -> None:
        """First sample: estimator and regressor settled at the measured Φ (or the reference)."""
        self.estimator.reset(phi)
        fuel_air = phi / (self.adapter.alpha_hat * self.adapter.sigma_base)
        self.adapter.reset_regressor(fuel_air)
        self._u_prev = phi
        self._fuel_air_prev = fuel_air
        self._started = True

    def _transition(self, closed_loop: bool, x_hat: Vector3, r: float, g: ScheduledGains) -> None:
        if closed_loop:
            self.tracker.engage(x_hat, r, self._u_prev, g.Kx, g.Ke, self.Kr)
        else:
            self.tracker.disengage()
        self.adapter.notify_transition()
