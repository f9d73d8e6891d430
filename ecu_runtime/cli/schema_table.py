"""The calibration schema as a table for people: key, unit, range, default and description.

Read from the JSON Schema (the public contract, so the table cannot say other than the JSON does):
the range from its bounds and enums, the unit as the A2L's (``parameter_unit``: the key's suffix or
its description), the default from a calibration file's value, else the model's default. Keys are
dotted paths as ``cal`` and ``--set`` take them; ``points[]`` stands for every entry of a list of
tables.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Any

from ecu_runtime.calibration import Calibration, CalibrationError, get_parameter
from ecu_runtime.xcp.layout import _unit_or_none

COLUMNS = ("key", "unit", "range", "default", "description")
MAX_DEFAULT_CHARS = 32
"""A long list (Q, a table) is cut so that a key stays one line; the file has it whole."""


@dataclass(frozen=True)
class SchemaRow:
    key: str
    unit: str
    range: str
    default: str
    description: str


def schema_rows(schema: Mapping[str, Any], defaults: Calibration | None = None) -> list[SchemaRow]:
    """One row per key of ``schema`` (the calibration's JSON Schema), defaults taken from ``defaults``."""
    definitions = schema.get("$defs", {})
    return [
        SchemaRow(
            key, _unit(key, node), _range(node, definitions), _default(key, node, defaults), _text(node)
        )
        for key, node in _leaves(schema, definitions, "")
    ]


def render_table(rows: list[SchemaRow]) -> str:
    """Aligned columns, one line per key after a header line; the description is last and unpadded."""
    lines = [COLUMNS, *((r.key, r.unit, r.range, r.default, r.description) for r in rows)]
    widths = [max(len(line[i]) for line in lines) for i in range(len(COLUMNS) - 1)]
    return "\n".join(
        "  ".join(cell.ljust(width) for cell, width in zip(line, widths, strict=False)) + "  " + line[-1]
        for line in lines
    )


def _leaves(
    node: Mapping[str, Any], definitions: Mapping[str, Any], prefix: str
) -> Iterator[tuple[str, Mapping[str, Any]]]:
    """(key, its schema) for every key under ``node``: into sections, and into the entries of a list
    of tables (``points[].speed_rpm``) after the list's own line."""
    for name, prop in node.get("properties", {}).items():
        key = f"{prefix}{name}"
        section = _table(prop, definitions)
        if section is not None:
            yield from _leaves(section, definitions, f"{key}.")
            continue
        yield key, prop
        entry = _table(prop.get("items", {}), definitions) if prop.get("type") == "array" else None
        if entry is not None:
            yield from _leaves(entry, definitions, f"{key}[].")


def _table(prop: Mapping[str, Any], definitions: Mapping[str, Any]) -> Mapping[str, Any] | None:
    """The object schema ``prop`` is (a section, an optional section), or None for a value."""
    variants = [v for v in prop.get("anyOf", [prop]) if v.get("type") != "null"]
    if len(variants) != 1 or "$ref" not in variants[0]:
        return None
    return definitions[variants[0]["$ref"].rsplit("/", 1)[-1]]


def _unit(key: str, node: Mapping[str, Any]) -> str:
    return _unit_or_none(key.rsplit(".", 1)[-1], _text(node)) or "-"


def _range(node: Mapping[str, Any], definitions: Mapping[str, Any]) -> str:
    """``(0, 10]``, ``[1, ∞)``; ``a | b`` for a choice; ``… each, 4×4`` for a list; variants by "or"."""
    variants = [v for v in node.get("oneOf", node.get("anyOf", [])) if v.get("type") != "null"]
    if variants:
        return " or ".join(_range(v, definitions) for v in variants)
    if "$ref" in node:
        return "a " + definitions[node["$ref"].rsplit("/", 1)[-1]].get("title", "table")
    if "enum" in node:
        return " | ".join(str(choice) for choice in node["enum"])
    if node.get("type") == "boolean":
        return "true | false"
    if node.get("type") == "array":
        sizes = []
        while node.get("type") == "array":
            sizes.append(_size(node))
            node = node.get("items", {})
        count = "×".join(sizes) if len(sizes) > 1 else f"{sizes[0]} entries"
        return f"{_range(node, definitions)} each, {count}"
    return _interval(node)


def _interval(node: Mapping[str, Any]) -> str:
    low, low_open = _bound(node, "minimum", "exclusiveMinimum", max)
    high, high_open = _bound(node, "maximum", "exclusiveMaximum", min)
    if low is None and high is None:
        return "any integer" if node.get("type") == "integer" else "any number"
    left = "(-∞" if low is None else ("(" if low_open else "[") + _number(low)
    right = "∞)" if high is None else _number(high) + (")" if high_open else "]")
    return f"{left}, {right}"


def _bound(node: Mapping[str, Any], closed: str, open_: str, tighter: Any) -> tuple[float | None, bool]:
    """The tighter of a closed and an open bound (the open one when they are equal)."""
    candidates = [(node[open_], True)] if open_ in node else []
    if closed in node:
        candidates.append((node[closed], False))
    if not candidates:
        return None, False
    value = tighter(value for value, _ in candidates)
    return value, any(is_open and bound == value for bound, is_open in candidates)


def _size(node: Mapping[str, Any]) -> str:
    """Entries of one list level: ``4``, ``≥2``, ``2..8``, ``≤3`` or ``n`` (any)."""
    low, high = node.get("minItems"), node.get("maxItems")
    if low is not None and high is not None:
        return str(low) if low == high else f"{low}..{high}"
    if low is not None:
        return f"≥{low}"
    return f"≤{high}" if high is not None else "n"


def _default(key: str, node: Mapping[str, Any], defaults: Calibration | None) -> str:
    if defaults is not None and "[]" not in key:
        try:
            return _value(get_parameter(defaults, key))
        except (CalibrationError, AttributeError):
            pass  # a section the file does not have: the model's default, if any
    return _value(node["default"]) if "default" in node else "-"


def _value(value: Any) -> str:
    if value is None:
        return "absent"
    if isinstance(value, str):
        return value
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, float):
        return _number(value)
    if isinstance(value, int):
        return str(value)
    text = repr(_plain(value)).replace(" ", "")
    return text if len(text) <= MAX_DEFAULT_CHARS else text[: MAX_DEFAULT_CHARS - 1] + "…"


def _plain(value: Any) -> Any:
    """Tuples as lists and models as "{...}", so a default reads like TOML."""
    if isinstance(value, tuple | list):
        return [_plain(item) for item in value]
    return value if isinstance(value, int | float | str) else "{...}"


def _number(value: float) -> str:
    """``0.025``, ``20000``, ``1e6``: as a person writes the bound."""
    if float(value).is_integer() and abs(value) < 1e6:
        return str(int(value))
    return f"{value:g}".replace("e+0", "e").replace("e+", "e").replace("e-0", "e-")


def _text(node: Mapping[str, Any]) -> str:
    return " ".join(str(node.get("description", "")).split())
