"""The knock processing's settings from a validated [knock] section: the one place in `knock` that
reads the calibration model."""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, Any, TypeVar

from ecu_runtime.calibration.knock_section import (
    BlendMapSection,
    CumulativeMapSection,
    KnockSection,
)
from ecu_runtime.calibration.knock_section import SpeedLoadTable as SpeedLoadTableSection
from ecu_runtime.knock.settings import (
    BlendMapSettings,
    BlendPoint,
    CumulativeMapSettings,
    CumulativePoint,
    KnockSettings,
    SpeedLoadTable,
)

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

Settings = TypeVar("Settings", bound="DataclassInstance")


def knock_settings(section: KnockSection) -> KnockSettings:
    return _same_fields(
        KnockSettings,
        section,
        threshold=_number_or_table(section.threshold),
        offset_deg=_number_or_table(section.offset_deg),
        blend_map=None if section.blend_map is None else blend_map_settings(section.blend_map),
        cumulative=None if section.cumulative is None else cumulative_map_settings(section.cumulative),
    )


def blend_map_settings(section: BlendMapSection) -> BlendMapSettings:
    points = tuple(_same_fields(BlendPoint, p) for p in section.points)
    return _same_fields(BlendMapSettings, section, points=points)


def cumulative_map_settings(section: CumulativeMapSection) -> CumulativeMapSettings:
    points = tuple(_same_fields(CumulativePoint, p) for p in section.points)
    return _same_fields(CumulativeMapSettings, section, points=points)


def _number_or_table(value: float | SpeedLoadTableSection) -> float | SpeedLoadTable:
    return value if isinstance(value, float) else _same_fields(SpeedLoadTable, value)


def _same_fields(cls: type[Settings], section: Any, **converted: object) -> Settings:
    """`cls` with each field taken from the section's key of its name, or from `converted`."""
    names = (f.name for f in dataclasses.fields(cls))
    return cls(**{name: converted[name] if name in converted else getattr(section, name) for name in names})
