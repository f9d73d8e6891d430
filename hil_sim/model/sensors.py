"""What the engine's sensors read: the physical value plus each sensor's own noise, range and state.

A reading draws from its sensor's noise stream only when it is taken (a frame that is not sent takes
none), so a sensor's noise depends only on the seed and on how often it was read. Ranges are the
sensors' output ranges, which the DBC signals cover.
"""

from __future__ import annotations

from typing import Protocol

from hil_sim.model.noise import NoiseStream
from hil_sim.model.ticks import TICKS_PER_S
from hil_sim.scenario import Scenario

__all__ = ["SENSOR_OK", "SENSOR_WARMUP", "SNA", "SensedEngine", "Sensors"]

SENSOR_OK, SENSOR_WARMUP = 0, 1  # the λ sensor's own state (LAMBDA.SensorState)
SNA = "SNA"  # signal not available: the sensor gives no value
MAX_SPEED_RPM = 8000.0
MAX_AIR_G_PER_S = 600.0


class SensedEngine(Protocol):
    """The part of the engine model the sensors look at."""

    speed_rpm: float
    phi_sensor: float  # Φ at the λ sensor element, after its lag

    def maf_at(self, tick: int) -> float: ...


class Sensors:
    """Engine-speed pick-up, hot-film MAF and wide-band λ sensor of one engine."""

    def __init__(
        self,
        engine: SensedEngine,
        scenario: Scenario,
        lambda_noise: NoiseStream,
        maf_noise: NoiseStream,
        speed_noise: NoiseStream,
    ) -> None:
        self._engine = engine
        self._lambda_noise, self._maf_noise, self._speed_noise = lambda_noise, maf_noise, speed_noise
        sensor = scenario.lambda_sensor
        self._lambda_sigma, self._lambda_range = sensor.noise, (sensor.min_lambda, sensor.max_lambda)
        self._warmup_ticks = round(sensor.warmup_s * TICKS_PER_S)
        self._maf_sigma, self._speed_sigma_rpm = scenario.maf_sensor.noise, scenario.speed_sensor.noise_rpm

    def speed_rpm(self, tick: int) -> float:
        rpm = self._engine.speed_rpm + self._speed_sigma_rpm * self._speed_noise.take()
        return min(max(rpm, 0.0), MAX_SPEED_RPM)

    def air_mass_flow_g_per_s(self, tick: int) -> float:
        air = self._engine.maf_at(tick) * (1.0 + self._maf_sigma * self._maf_noise.take())
        return min(max(air, 0.0), MAX_AIR_G_PER_S)

    def lambda_reading(self, tick: int) -> float | str:
        """λ, clamped to the sensor's range; `SNA` while the sensor warms up."""
        if tick < self._warmup_ticks:
            return SNA
        low, high = self._lambda_range
        reading = (1.0 + self._lambda_sigma * self._lambda_noise.take()) / self._engine.phi_sensor
        return low if reading < low else high if reading > high else reading

    def lambda_state(self, tick: int) -> int:
        return SENSOR_WARMUP if tick < self._warmup_ticks else SENSOR_OK
