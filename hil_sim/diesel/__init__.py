"""The single-cylinder DI diesel of Chapter 4 and its knock sensor.

``DieselEngineModel(geometry, sensor_config, seed).cycle(speed_rpm, blend, injection)`` returns a
``DieselCycle``: the knock samples of the crank window (V, 60 kHz), the pressure trace and the true
MFB curve measured from it by the paper's (4.2)–(4.4), MFB75 and the other figures of the cycle.
No CAN here: ``hil_sim.model.diesel_cylinder`` puts it behind the engine model's cylinder
interface and ``hil_sim.knock_frames`` turns a cycle into frames.
"""

from hil_sim.diesel.combustion import CombustionParameters, OperatingConditions
from hil_sim.diesel.fuel import BIODIESEL, DIESEL, Blend, FuelProperties
from hil_sim.diesel.geometry import EngineGeometry
from hil_sim.diesel.injection import InjectionSettings, InjectorParameters
from hil_sim.diesel.knock_sensor import KnockSensor, KnockSensorConfig, to_int16_counts
from hil_sim.diesel.mfb import MfbCurve, combustion_pressure_rise, crossing_angle, mass_fraction_burned
from hil_sim.diesel.model import SPEED_RANGE_RPM, DieselCycle, DieselEngineModel

__all__ = [
    "BIODIESEL",
    "DIESEL",
    "SPEED_RANGE_RPM",
    "Blend",
    "CombustionParameters",
    "DieselCycle",
    "DieselEngineModel",
    "EngineGeometry",
    "FuelProperties",
    "InjectionSettings",
    "InjectorParameters",
    "KnockSensor",
    "KnockSensorConfig",
    "MfbCurve",
    "OperatingConditions",
    "combustion_pressure_rise",
    "crossing_angle",
    "mass_fraction_burned",
    "to_int16_counts",
]
