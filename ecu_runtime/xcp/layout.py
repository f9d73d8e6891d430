"""The calibration memory image: every calibration parameter at a fixed address, derived from the schema.

The pydantic calibration model is the single description of a calibration (STYLE.md: one configuration
description generates the firmware struct and the tuning tool's description), so the XCP memory image,
the A2L and the validation all come from it. Layout rules:

- Sections start at ``CAL_BASE + i·SECTION_STRIDE`` in the schema's section order (a section larger
  than one stride pushes the later ones by whole strides); keys follow in field order, each
  parameter 8-byte aligned. A key appended to a section moves no other address; a stored tune is
  TOML addressed by name, so no layout change can corrupt it.
- A parameter is a leaf of the calibration: a number, a string choice, or a list/matrix of numbers.
  Its name is its path: ``references.open_loop_lambda``, nested sections and tables continue it
  (``knock.threshold.values``, ``knock.blend_map.points[0].knock_int``).
- Reals are little-endian IEEE float64 (exactly the value the TOML holds), integers SLONG, string
  choices (``Literal``) UBYTE codes in declaration order, booleans UBYTE 0/1.
- The shape of the image (list lengths, whether a number-or-table field is a table, which optional
  sections exist) is that of the calibration it is built from; the A2L is generated from a
  calibration file for that reason. A write can change values, never the shape.
- A list of reference points is laid out field by field: each field of every point follows the
  same field of the point before, so it is one array (a curve over the point index, or a map over
  the point index and the field's own axis, :data:`POINT_AXES`).
- Bytes that belong to no parameter (alignment padding, unused strides) read as 0 and may only be
  written with 0.
- A curve (:data:`CURVES`) is its values and its axis, each a parameter; an axis whose first point
  the schema does not store (the Table 3-3 schedule starts at |λ error| = 0) gets one empty element
  before it, which reads as that 0 and takes no other value, so the axis in memory has as many
  points as the curve has values and a tool reads both as they are.

Limits come from the pydantic constraints (``gt``/``ge``/``lt``/``le``; an exclusive bound is
reported as the bound itself, the calibration model enforces the strict rule). Units come from the
key's suffix (``_s``, ``_ms``, ``_rpm``, ``_g_per_s``, ...), else from the unit its description
states, else from the field a table belongs to (``knock.threshold.values``); a parameter with none of
these is a schema error, so every characteristic in the A2L carries a unit.

Every parameter also records the dotted path that ``with_updates`` accepts for it (the leaf itself,
or the whole number-or-table field or list of points it sits in), so a write is validated by the
calibration model exactly as a file would be.
"""

from __future__ import annotations

import hashlib
import math
import re
import struct
import types
import typing
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import annotated_types
from pydantic import BaseModel
from pydantic.fields import FieldInfo

from ecu_runtime.calibration import Calibration, get_parameter

CAL_BASE = 0x0001_0000
SECTION_STRIDE = 0x400
SLOT_ALIGN = 8

READ_ONLY = {
    "plant.sample_time_s": "the executive's period is fixed when the runtime starts",
    "knock.sample_rate_hz": "the band-pass follows the sample rate each CRANK_SYNC reports; this value "
    "only designs it ahead, at start-up",
}
"""Parameters a calibration write may not change, with the reason (reported in the A2L and the log)."""

CURVES = {"adaptation.schedule_gain": "adaptation.schedule_lambda_error"}
"""Curve values → their axis. The schedule's gain i holds from axis point i up to point i + 1."""

AXES_FROM_ZERO = frozenset({"adaptation.schedule_lambda_error"})
"""Axes whose first point, 0, is implied: the first gain of Table 3-3 applies below the first breakpoint."""

POINT_AXES = {
    "knock.blend_map.points": "knock.blend_map.classes",
    "knock.cumulative.points": "knock.cumulative.fractions",
}
"""Lists of reference points → the axis of their per-entry fields (knock_int per class, ...)."""

_POINT_PATH = re.compile(r"(?P<points>.+\.points)\[\d+\]\.(?P<field>\w+)")

_SUFFIX_UNITS = (
    ("_g_per_s_per_krpm", "g/s/krpm"),
    ("_g_per_s", "g/s"),
    ("_percent", "%"),
    ("_rpm", "rpm"),
    ("_ms", "ms"),
    ("_hz", "Hz"),
    ("_bar", "bar"),
    ("_deg_btdc", "deg"),
    ("_deg", "deg"),
    ("_s", "s"),
)
_DESCRIPTION_UNITS = (
    (", λ²", "lambda^2"),
    (", kg/kg", "kg/kg"),
    ("signal units × crank degrees", "signal*deg"),
    ("crank degrees", "deg"),
    (", cycles", "cycles"),
    ("dimensionless", "-"),
    ("fractions", "-"),
)

Location = tuple[str | int, ...]


class LayoutError(ValueError):
    """The schema or a calibration cannot be mapped onto the memory image."""


class ValueEncodingError(ValueError):
    """Bytes that do not decode to a value of the parameter's type (e.g. an unknown choice code)."""


@dataclass(frozen=True, slots=True)
class ScalarType:
    """An ASAP2 data type and its little-endian ``struct`` code."""

    a2l_name: str
    code: str
    size: int
    minimum: float
    maximum: float

    def pack(self, value: Any) -> bytes:
        return struct.pack("<" + self.code, value)

    def unpack(self, data: bytes) -> Any:
        return struct.unpack("<" + self.code, data)[0]


FLOAT64 = ScalarType("FLOAT64_IEEE", "d", 8, -1.7976931348623157e308, 1.7976931348623157e308)
FLOAT32 = ScalarType("FLOAT32_IEEE", "f", 4, -3.4028234663852886e38, 3.4028234663852886e38)
SLONG = ScalarType("SLONG", "i", 4, -(2**31), 2**31 - 1)
ULONG = ScalarType("ULONG", "I", 4, 0, 2**32 - 1)
UBYTE = ScalarType("UBYTE", "B", 1, 0, 255)


@dataclass(frozen=True, slots=True)
class Parameter:
    """One calibration parameter in the image: a scalar, or an array of ``shape`` (row-major)."""

    path: str
    address: int
    dtype: ScalarType
    shape: tuple[int, ...]
    unit: str
    lower: float
    upper: float
    description: str
    update_path: str
    """The dotted path ``with_updates`` takes for this parameter (itself, or the field it sits in)."""
    location: Location = ()
    """Where the parameter sits inside the value at ``update_path`` (empty: it is that value)."""
    choices: tuple[Any, ...] = ()
    """For a string choice or a boolean: the values the codes 0, 1, ... stand for."""
    read_only_reason: str | None = None

    @property
    def count(self) -> int:
        return math.prod(self.shape)

    @property
    def size(self) -> int:
        return self.count * self.dtype.size

    @property
    def end(self) -> int:
        return self.address + self.size

    def value_in(self, cal: Calibration) -> Any:
        """This parameter's value in ``cal`` (tuples for arrays, as the model holds it)."""
        value = get_parameter(cal, self.update_path)
        for step in self.location:
            value = value[step] if isinstance(step, int) else getattr(value, step)
        return value

    def encode(self, value: Any) -> bytes:
        return b"".join(self.dtype.pack(self._code(element)) for element in _flatten(value, len(self.shape)))

    def decode(self, data: bytes) -> Any:
        """The value the bytes hold, in the form ``with_updates`` accepts (nested lists for arrays)."""
        width = self.dtype.size
        flat = [self._value(self.dtype.unpack(data[i : i + width])) for i in range(0, self.size, width)]
        return _nest(flat, self.shape)

    def _code(self, element: Any) -> Any:
        return self.choices.index(element) if self.choices else element

    def _value(self, raw: Any) -> Any:
        if not self.choices:
            return raw
        if raw >= len(self.choices):
            raise ValueEncodingError(f"{self.path}: code {raw} is not one of 0..{len(self.choices) - 1}")
        return self.choices[raw]


@dataclass(frozen=True, slots=True)
class Axis:
    """An axis in memory: ``parameter``'s points, starting at ``address`` (the parameter's own, or one
    element before it when its first point is the implied 0)."""

    parameter: Parameter
    address: int

    @property
    def points(self) -> int:
        return (self.parameter.end - self.address) // self.parameter.dtype.size

    @property
    def from_zero(self) -> bool:
        return self.address < self.parameter.address


@dataclass(frozen=True, slots=True)
class Curve:
    """A curve in memory: ``values`` over ``axis``."""

    values: Parameter
    axis: Axis


@dataclass(frozen=True, slots=True)
class Map:
    """A speed × load table in memory: ``values`` (row-major, a row per speed) over ``x`` (load,
    stored fastest) and ``y`` (speed)."""

    values: Parameter
    x: Axis
    y: Axis


@dataclass(frozen=True, slots=True)
class PointField:
    """One field of every point of a list of reference points, contiguous in memory: a curve over the
    point index, or, for a field with one entry per class or fraction, a map over that ``axis``
    (x, the entries of a point) and the point index (y)."""

    name: str
    """The field's path without the point index: ``knock.blend_map.points.knock_int``."""
    members: tuple[Parameter, ...]
    axis: Axis | None

    @property
    def first(self) -> Parameter:
        return self.members[0]


@dataclass(frozen=True)
class _Leaf:
    """A parameter before it has an address."""

    path: str
    update_path: str
    location: Location
    annotation: Any
    metadata: tuple[Any, ...]
    description: str
    inherited_unit: str | None
    value: Any


class CalibrationLayout:
    """Addresses and types of every parameter of calibrations shaped like the one it was built from."""

    def __init__(self, parameters: Sequence[Parameter], size: int) -> None:
        self.parameters = tuple(parameters)
        self.by_path = {p.path: p for p in self.parameters}
        self.base = CAL_BASE
        self.size = size
        self._cells = [(p.address + i * p.dtype.size, p) for p in self.parameters for i in range(p.count)]
        self._owned = bytearray(size)
        for p in self.parameters:
            self._owned[p.address - self.base : p.end - self.base] = b"\x01" * p.size

    @classmethod
    def from_calibration(cls, shape_of: Calibration) -> CalibrationLayout:
        """The layout of the schema, with shapes and present sections taken from ``shape_of``."""
        parameters: list[Parameter] = []
        next_free = CAL_BASE
        sections = list(Calibration.model_fields.items())
        for index, (name, field) in enumerate(sections):
            value = getattr(shape_of, name)
            if value is None:
                continue
            base = max(CAL_BASE + index * SECTION_STRIDE, _round_up(next_free, SECTION_STRIDE))
            offset = base
            for leaf in _leaves(name, name, (), field.annotation, value, field, None, updatable=True):
                if leaf.path in AXES_FROM_ZERO:
                    offset += SLOT_ALIGN
                parameter = _parameter(leaf, offset)
                parameters.append(parameter)
                offset += _round_up(parameter.size, SLOT_ALIGN)
            next_free = offset
        size = max(len(sections) * SECTION_STRIDE, _round_up(next_free, SECTION_STRIDE) - CAL_BASE)
        return cls(parameters, size)

    @property
    def end(self) -> int:
        return self.base + self.size

    @property
    def curves(self) -> list[Curve]:
        """The curves of this layout, each with its values and its axis."""
        return [
            Curve(self.by_path[values], self._axis(axis_path))
            for values, axis_path in CURVES.items()
            if values in self.by_path
        ]

    @property
    def maps(self) -> list[Map]:
        """The speed × load tables of this layout (a number-or-table field that holds a table)."""
        tables = [p.path.removesuffix(".values") for p in self.parameters if p.path.endswith(".values")]
        return [
            Map(self.by_path[f"{t}.values"], self._axis(f"{t}.load_imep_bar"), self._axis(f"{t}.speed_rpm"))
            for t in tables
            if f"{t}.speed_rpm" in self.by_path and f"{t}.load_imep_bar" in self.by_path
        ]

    @property
    def point_fields(self) -> list[PointField]:
        """Every field of every list of reference points, in layout order."""
        groups: dict[str, list[Parameter]] = {}
        for p in self.parameters:
            match = _POINT_PATH.fullmatch(p.path)
            if match:
                groups.setdefault(f"{match['points']}.{match['field']}", []).append(p)
        fields = []
        for name, members in groups.items():
            axis_path = POINT_AXES.get(name.rsplit(".", 1)[0], "")
            axis = self._axis(axis_path) if members[0].shape and axis_path in self.by_path else None
            fields.append(PointField(name, tuple(members), axis))
        return fields

    @property
    def axes(self) -> dict[str, Axis]:
        """Every parameter that is the axis of a curve or a map, by path."""
        axes = [c.axis for c in self.curves] + [f.axis for f in self.point_fields if f.axis]
        axes += [axis for m in self.maps for axis in (m.x, m.y)]
        return {axis.parameter.path: axis for axis in axes}

    def _axis(self, path: str) -> Axis:
        axis = self.by_path[path]
        return Axis(axis, axis.address - (SLOT_ALIGN if path in AXES_FROM_ZERO else 0))

    def contains(self, address: int, length: int) -> bool:
        return self.base <= address and address + length <= self.end

    def encode(self, cal: Calibration) -> bytes:
        """The whole segment for ``cal`` (unused bytes zero)."""
        image = bytearray(self.size)
        for p in self.parameters:
            start = p.address - self.base
            image[start : start + p.size] = p.encode(p.value_in(cal))
        return bytes(image)

    def cells(self, address: int, end: int) -> Iterator[tuple[int, Parameter]]:
        """(cell address, parameter) of every scalar or array element overlapping [address, end)."""
        for cell_address, p in self._cells:
            if cell_address < end and address < cell_address + p.dtype.size:
                yield cell_address, p

    def owned(self, address: int) -> bool:
        """Whether ``address`` (inside the segment) holds a byte of some parameter."""
        return bool(self._owned[address - self.base])

    def changed(self, before: bytes, after: bytes) -> list[Parameter]:
        """The parameters whose bytes differ between two segment images."""
        return [
            p
            for p in self.parameters
            if before[p.address - self.base : p.end - self.base]
            != after[p.address - self.base : p.end - self.base]
        ]

    def updates(self, cal: Calibration, parameters: Sequence[Parameter], image: bytes) -> dict[str, Any]:
        """``with_updates`` arguments that give ``parameters`` the values ``image`` holds.

        A parameter inside a table or a list of points updates the whole field it sits in: the
        field's current value from ``cal`` with the changed parameters put in.
        """
        updates: dict[str, Any] = {}
        for p in parameters:
            value = p.decode(image[p.address - self.base : p.end - self.base])
            if not p.location:
                updates[p.update_path] = value
                continue
            if p.update_path not in updates:
                updates[p.update_path] = plain_value(get_parameter(cal, p.update_path))
            target = updates[p.update_path]
            for step in p.location[:-1]:
                target = target[step]
            target[p.location[-1]] = value
        return updates

    def shape_problems(self, cal: Calibration) -> list[str]:
        """Why ``cal`` does not fit this layout (other shapes, missing or extra parts); empty if it fits."""
        try:
            other = CalibrationLayout.from_calibration(cal)
        except LayoutError as exc:
            return [str(exc)]
        mine = {p.path: p for p in self.parameters}
        theirs = {p.path: p for p in other.parameters}
        problems = [f"{path}: not in this calibration" for path in mine if path not in theirs]
        problems += [f"{path}: not in the layout" for path in theirs if path not in mine]
        problems += [
            f"{path}: shape {theirs[path].shape}, the layout has {p.shape}"
            for path, p in mine.items()
            if path in theirs and (theirs[path].shape, theirs[path].dtype) != (p.shape, p.dtype)
        ]
        return problems

    def digest(self) -> str:
        """Hex SHA-256 of the paths, addresses, types and shapes: changes exactly when the layout does."""
        text = ";".join(f"{p.path}@{p.address:x}:{p.dtype.a2l_name}{p.shape}" for p in self.parameters)
        return hashlib.sha256(text.encode()).hexdigest()


def parameter_unit(key: str, description: str, inherited: str | None = None) -> str:
    """The unit of a key: its name's suffix, else its description, else the enclosing field's ("-": none)."""
    for suffix, unit in _SUFFIX_UNITS:
        if key.endswith(suffix):
            return unit
    for marker, unit in _DESCRIPTION_UNITS:
        if marker in description:
            return unit
    if inherited is not None:
        return inherited
    raise LayoutError(f"{key}: no unit in the name or the description; the schema must state one")


def values_of(cal: Calibration, layout: CalibrationLayout) -> Mapping[str, Any]:
    """Parameter path → value in ``cal`` for every parameter of ``layout`` (listings, the audit log)."""
    return {p.path: p.value_in(cal) for p in layout.parameters}


def _leaves(
    path: str,
    update_path: str,
    location: Location,
    annotation: Any,
    value: Any,
    field: FieldInfo | None,
    inherited_unit: str | None,
    updatable: bool,
) -> Iterator[_Leaf]:
    """The parameters under one field, walking models, number-or-table unions and lists of models."""
    metadata = tuple(field.metadata) if field is not None else ()
    description = (field.description or "") if field is not None else ""
    if value is None:
        return
    key = path.rsplit(".", 1)[-1]
    if isinstance(value, BaseModel):
        if _is_value_union(annotation):
            # A number-or-table field holding a table: with_updates takes the table as a whole, and
            # its entries have the unit of the field (``threshold.values`` are thresholds).
            updatable, update_path, location = False, path, ()
            inherited_unit = _unit_or_none(key, description)
        for name, child in type(value).model_fields.items():
            child_path = f"{path}.{name}"
            child_update, child_location = (child_path, ()) if updatable else (update_path, (*location, name))
            yield from _leaves(
                child_path,
                child_update,
                child_location,
                child.annotation,
                getattr(value, name),
                child,
                inherited_unit,
                updatable,
            )
        return
    if isinstance(value, tuple) and value and isinstance(value[0], BaseModel):
        # A list of models (reference points): with_updates takes the list as a whole. Laid out
        # field by field (every point's speed, then every point's timing, ...), so each field of all
        # points is one array in memory: a curve or a map over the point index (``point_fields``).
        per_point = [
            list(
                _leaves(f"{path}[{index}]", update_path, (*location, index), None, element, None, None, False)
            )
            for index, element in enumerate(value)
        ]
        for same_field in zip(*per_point, strict=True):
            yield from same_field
        return
    yield _Leaf(
        path, update_path, location, _branch(annotation, value), metadata, description, inherited_unit, value
    )


def _is_value_union(annotation: Any) -> bool:
    """A union of alternatives (a number or a table), as opposed to an optional section ``X | None``."""
    stripped = _strip(annotation)
    if typing.get_origin(stripped) not in (typing.Union, types.UnionType):
        return False
    return len([a for a in typing.get_args(stripped) if a is not type(None)]) > 1


def _unit_or_none(key: str, description: str) -> str | None:
    try:
        return parameter_unit(key, description)
    except LayoutError:
        return None


def _branch(annotation: Any, value: Any) -> Any:
    """For a union (a number or a table), the member that ``value`` is an instance of."""
    stripped = _strip(annotation)
    if typing.get_origin(stripped) not in (typing.Union, types.UnionType):
        return annotation
    for member in typing.get_args(stripped):
        base = _strip(member)
        if isinstance(base, type) and isinstance(value, base):
            return member
    raise LayoutError(f"value {value!r} matches no member of {annotation!r}")


def _parameter(leaf: _Leaf, address: int) -> Parameter:
    depth = 0
    element: Any = leaf.annotation
    while typing.get_origin(_strip(element)) is tuple:
        element = typing.get_args(_strip(element))[0]
        depth += 1
    lower, upper = _bounds(leaf.metadata, leaf.annotation, element)
    key = leaf.path.rsplit(".", 1)[1]
    base_type = _strip(element)
    choices: tuple[Any, ...] = ()
    if typing.get_origin(base_type) is Literal:
        dtype, choices, unit = UBYTE, typing.get_args(base_type), ""
    elif base_type is bool:
        dtype, choices, unit = UBYTE, (False, True), ""
    elif base_type is int:
        dtype, unit = SLONG, parameter_unit(key, leaf.description, leaf.inherited_unit)
    elif base_type is float:
        dtype, unit = FLOAT64, parameter_unit(key, leaf.description, leaf.inherited_unit)
    else:
        raise LayoutError(f"{leaf.path}: type {base_type!r} has no memory representation")
    if choices:
        lower, upper = 0, len(choices) - 1
    return Parameter(
        path=leaf.path,
        address=address,
        dtype=dtype,
        shape=_shape(leaf.value, depth),
        unit=unit,
        lower=max(lower, dtype.minimum),
        upper=min(upper, dtype.maximum),
        description=leaf.description,
        update_path=leaf.update_path,
        location=leaf.location,
        choices=choices,
        read_only_reason=READ_ONLY.get(leaf.path),
    )


def _bounds(field_metadata: Sequence[Any], annotation: Any, element: Any) -> tuple[float, float]:
    """Lower and upper limits from the field's, the annotation's and the element type's constraints."""
    lower, upper = -math.inf, math.inf
    for rule in [*field_metadata, *_annotated_metadata(annotation), *_annotated_metadata(element)]:
        if isinstance(rule, annotated_types.Gt | annotated_types.Ge):
            lower = max(lower, float(rule.gt if isinstance(rule, annotated_types.Gt) else rule.ge))
        elif isinstance(rule, annotated_types.Lt | annotated_types.Le):
            upper = min(upper, float(rule.lt if isinstance(rule, annotated_types.Lt) else rule.le))
    return lower, upper


def _annotated_metadata(annotation: Any) -> list[Any]:
    """Constraints attached by ``Annotated[...]`` (directly or inside a nested ``FieldInfo``)."""
    rules: list[Any] = []
    while typing.get_origin(annotation) is typing.Annotated:
        args = typing.get_args(annotation)
        for extra in args[1:]:
            rules.extend(extra.metadata if isinstance(extra, FieldInfo) else [extra])
        annotation = args[0]
    return rules


def _strip(annotation: Any) -> Any:
    while typing.get_origin(annotation) is typing.Annotated:
        annotation = typing.get_args(annotation)[0]
    return annotation


def _shape(value: Any, depth: int) -> tuple[int, ...]:
    shape = []
    for _ in range(depth):
        shape.append(len(value))
        value = value[0] if len(value) else ()
    return tuple(shape)


def _flatten(value: Any, depth: int) -> list[Any]:
    if depth == 0:
        return [value]
    return [element for row in value for element in _flatten(row, depth - 1)]


def _nest(flat: list[Any], shape: tuple[int, ...]) -> Any:
    if not shape:
        return flat[0]
    if len(shape) == 1:
        return flat
    step = math.prod(shape[1:])
    return [_nest(flat[i : i + step], shape[1:]) for i in range(0, len(flat), step)]


def plain_value(value: Any) -> Any:
    """Models as dicts and tuples as lists, all the way down, so parts of the value can be replaced."""
    if isinstance(value, BaseModel):
        return {key: plain_value(getattr(value, key)) for key in type(value).model_fields}
    if isinstance(value, tuple | list):
        return [plain_value(v) for v in value]
    return value


def _round_up(size: int, align: int) -> int:
    return -(-size // align) * align
