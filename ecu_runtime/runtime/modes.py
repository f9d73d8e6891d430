"""Operating modes of the AFR task and what each sensor failure does.

- INIT: λ not yet valid since start (warm-up), before `lambda_warmup_timeout_s`. Open loop at
  open_loop_lambda, α frozen; air from MAF (else speed-density), speed as measured.
- OPEN_LOOP: speed, MAF and λ valid, no regeneration request. Open loop at open_loop_lambda,
  α adapting as the scheme says.
- REGEN: the same with a valid LNT_REGEN_REQUEST = REQUEST. LQ-integral closed loop on
  TargetLambda (regen_lambda if SNA), α adapting as the scheme says.
- LIMP, λ invalid (timeout, E2E, range, SNA, FAULT) or the warm-up timed out: open loop at
  open_loop_lambda with α frozen and the estimator coasting.
- LIMP, MAF invalid: the same, with air from the learned speed-density ratio (MAF/N learned
  while both were valid, else `nominal_air_g_per_s_per_krpm`) times N.
- LIMP, speed invalid: the same, with the last valid speed held.
- Speed never valid (INIT or LIMP): no fuel; the engine is not known to turn.

Regeneration is refused in LIMP (it needs the loop closed on a valid λ) and when the request
message itself is invalid. Recovery is automatic: a signal counts as valid again after the
validity layer's good-frame streak, and the mode follows on the next step.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

from ecu_runtime.runtime.sensor_inputs import SensorInputs

ModeState = tuple[float | None, bool, float | None, float, bool]


class Mode(IntEnum):
    """Values of the DBC's Mode value table."""

    INIT = 0
    OPEN_LOOP = 1
    REGEN = 2
    LIMP = 3


@dataclass(init=False)
class ModeDecision:
    mode: Mode
    closed_loop: bool
    adapt: bool
    fuel_enabled: bool
    lambda_reference: float
    speed_rpm: float
    air_g_per_s: float
    air_estimated: bool

    def __init__(
        self,
        mode: Mode,
        closed_loop: bool,
        adapt: bool,
        fuel_enabled: bool,
        lambda_reference: float,
        speed_rpm: float,
        air_g_per_s: float,
        air_estimated: bool,
    ) -> None:
        self.mode = mode
        self.closed_loop = closed_loop
        self.adapt = adapt
        self.fuel_enabled = fuel_enabled
        self.lambda_reference = lambda_reference
        self.speed_rpm = speed_rpm
        self.air_g_per_s = air_g_per_s
        self.air_estimated = air_estimated


@dataclass(frozen=True)
class ModeSettings:
    open_loop_lambda: float
    regen_lambda: float
    lambda_warmup_timeout_s: float
    nominal_air_g_per_s_per_krpm: float
    air_ratio_time_constant_s: float
    sample_time_s: float


class ModeManager:
    """Decides the mode each step and supplies fallback air and speed values."""

    def __init__(self, settings: ModeSettings) -> None:
        self.settings = settings
        self._started_s: float | None = None
        self._lambda_seen = False
        self._last_speed: float | None = None
        self._air_per_rpm = settings.nominal_air_g_per_s_per_krpm / 1000.0
        self._air_learned = False
        self._air_ratio_gain = min(1.0, settings.sample_time_s / settings.air_ratio_time_constant_s)

    def retune(self, settings: ModeSettings) -> None:
        """New settings while running (a calibration write); the learned air ratio and the start
        time are kept, so the warm-up timeout and the MAF fallback carry on. Until a ratio has been
        learned the fallback is the nominal one, so a new nominal ratio takes over at once."""
        self.settings = settings
        if not self._air_learned:
            self._air_per_rpm = settings.nominal_air_g_per_s_per_krpm / 1000.0
        self._air_ratio_gain = min(1.0, settings.sample_time_s / settings.air_ratio_time_constant_s)

    def state(self) -> ModeState:
        """What it has learned (start time, λ seen, last speed, air ratio and whether it is learned),
        for `restore`: a replay's checkpoint (`replay.following`)."""
        return self._started_s, self._lambda_seen, self._last_speed, self._air_per_rpm, self._air_learned

    def restore(self, state: ModeState) -> None:
        self._started_s, self._lambda_seen, self._last_speed, self._air_per_rpm, self._air_learned = state

    def decide(self, inputs: SensorInputs, now_s: float) -> ModeDecision:
        s = self.settings
        if self._started_s is None:
            self._started_s = now_s
        if inputs.lambda_measured is not None:
            self._lambda_seen = True
        speed = inputs.speed_rpm if inputs.speed_rpm is not None else self._last_speed
        if inputs.speed_rpm is not None:
            self._last_speed = inputs.speed_rpm
        air, air_estimated = self._air(inputs, speed)
        healthy = None not in (inputs.speed_rpm, inputs.air_g_per_s, inputs.lambda_measured)
        warming_up = not self._lambda_seen and now_s - self._started_s < s.lambda_warmup_timeout_s
        if warming_up:
            mode = Mode.INIT
        elif not healthy:
            mode = Mode.LIMP
        elif inputs.regen_requested:
            mode = Mode.REGEN
        else:
            mode = Mode.OPEN_LOOP
        regen = mode is Mode.REGEN
        target = inputs.target_lambda if inputs.target_lambda is not None else s.regen_lambda
        return ModeDecision(
            mode=mode,
            closed_loop=regen,
            adapt=mode in (Mode.OPEN_LOOP, Mode.REGEN),
            fuel_enabled=speed is not None and speed > 0.0 and air > 0.0,
            lambda_reference=target if regen else s.open_loop_lambda,
            speed_rpm=speed if speed is not None else 0.0,
            air_g_per_s=air,
            air_estimated=air_estimated,
        )

    def _air(self, inputs: SensorInputs, speed: float | None) -> tuple[float, bool]:
        """Measured air, learning the air-per-rpm ratio; else the speed-density estimate from it."""
        if inputs.air_g_per_s is not None:
            if inputs.speed_rpm is not None and inputs.speed_rpm > 0.0:
                ratio = inputs.air_g_per_s / inputs.speed_rpm
                self._air_per_rpm += self._air_ratio_gain * (ratio - self._air_per_rpm)
                self._air_learned = True
            return inputs.air_g_per_s, False
        if speed is None:
            return 0.0, True
        return self._air_per_rpm * speed, True
