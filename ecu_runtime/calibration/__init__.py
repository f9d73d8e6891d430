"""Calibration schema and loading: the paper's plant, LQG, adaptation and reference parameters.

Parameters are addressed as ``section.key`` (e.g. ``lqg.Kr``); see :mod:`.schema` for the models
and :mod:`.loading` for file loading, error reporting and updates.
"""

from ecu_runtime.calibration.loading import (
    CalibrationError,
    calibration_json_schema,
    get_parameter,
    load_calibration,
    parse_assignment,
    parse_calibration,
    to_toml_dict,
    with_updates,
)
from ecu_runtime.calibration.schema import (
    AdaptationScheme,
    AdaptationSection,
    Calibration,
    InjectorSection,
    LqgSection,
    ModesSection,
    PlantSection,
    ReferencesSection,
)

__all__ = [
    "AdaptationScheme",
    "AdaptationSection",
    "Calibration",
    "CalibrationError",
    "InjectorSection",
    "LqgSection",
    "ModesSection",
    "PlantSection",
    "ReferencesSection",
    "calibration_json_schema",
    "get_parameter",
    "load_calibration",
    "parse_assignment",
    "parse_calibration",
    "to_toml_dict",
    "with_updates",
]
