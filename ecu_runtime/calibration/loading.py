"""Loading, validating, querying and updating calibrations.

Everything here raises :class:`CalibrationError` with one line per problem in the form
``section.key = value: rule``, so a calibration engineer never has to read a pydantic traceback.
"""

from __future__ import annotations

import difflib
import os
import tomllib
import types
import typing
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

from pydantic import BaseModel, ValidationError
from pydantic_core import ErrorDetails

from ecu_runtime.calibration.schema import CROSS_FIELD_ERROR, FIELD_RULE_ERROR, Calibration

__all__ = [
    "CalibrationError",
    "calibration_json_schema",
    "get_parameter",
    "load_calibration",
    "parse_assignment",
    "parse_calibration",
    "to_toml_dict",
    "with_updates",
]

_MAX_VALUE_CHARS = 80

# Pydantic error type -> rule text; placeholders are filled from the error's ``ctx``.
_RULES = {
    "greater_than": "must be > {gt}",
    "greater_than_equal": "must be >= {ge}",
    "less_than": "must be < {lt}",
    "less_than_equal": "must be <= {le}",
    "finite_number": "must be a finite number",
    "float_type": "must be a number",
    "int_type": "must be an integer",
    "tuple_type": "must be a list",
    "model_type": "must be a table",
    "model_attributes_type": "must be a table",
    "literal_error": "must be one of {expected}",
    "too_short": "must have at least {min_length} entries",
    "too_long": "must have at most {max_length} entries",
}


class CalibrationError(ValueError):
    """Invalid or unreadable calibration; ``problems`` holds one line per problem.

    When ``source`` (a file name) is given, every line of the message is prefixed with it, so the
    message stays grep-able like a compiler diagnostic.
    """

    def __init__(self, problems: str | Iterable[str], source: str | None = None) -> None:
        self.problems: tuple[str, ...] = (problems,) if isinstance(problems, str) else tuple(problems)
        self.source = source
        prefix = f"{source}: " if source else ""
        super().__init__("\n".join(prefix + problem for problem in self.problems))


def load_calibration(path: str | os.PathLike[str]) -> Calibration:
    """Read and validate a calibration TOML file."""
    source = os.fspath(path)
    try:
        with open(source, "rb") as file:
            data = tomllib.load(file)
    except OSError as exc:
        raise CalibrationError(f"cannot read calibration file: {exc.strerror or exc}", source) from None
    except tomllib.TOMLDecodeError as exc:
        raise CalibrationError(f"TOML syntax error: {exc}", source) from None
    except UnicodeDecodeError as exc:
        raise CalibrationError(f"not UTF-8 text: {exc.reason} at byte {exc.start}", source) from None
    return _validate(data, source)


def parse_calibration(data: Mapping[str, Any]) -> Calibration:
    """Validate an already-parsed calibration (e.g. a TOML dict) with the same rules as files."""
    return _validate(data, source=None)


def calibration_json_schema() -> dict[str, Any]:
    """JSON Schema of :class:`Calibration` (cross-field rules are only in the field descriptions)."""
    return Calibration.model_json_schema()


def to_toml_dict(cal: Calibration) -> dict[str, Any]:
    """Plain nested dict (lists, floats, strings) that :func:`parse_calibration` accepts back."""
    return cal.model_dump(mode="json")


def get_parameter(cal: Calibration, path: str) -> Any:
    """Value at a dotted path such as ``"references.open_loop_lambda"`` (or a whole section)."""
    parts = _split_path(path)
    value: Any = cal
    for depth, part in enumerate(parts):
        value = getattr(value, part)
        if value is None and depth < len(parts) - 1:
            raise CalibrationError(f"{'.'.join(parts[: depth + 1])}: section not present in this calibration")
    return value


def with_updates(cal: Calibration, updates: Mapping[str, Any]) -> Calibration:
    """New calibration with dotted-path updates applied atomically; ``cal`` itself is unchanged.

    The result is validated as a whole, so cross-field rules see the updated values together; if any
    path or value is invalid nothing is applied. Values with ``tolist()`` (numpy) are converted first.
    """
    problems: list[str] = []
    data = cal.model_dump()
    for path, value in updates.items():
        try:
            parts = _split_path(path)
        except CalibrationError as exc:
            problems.extend(exc.problems)
            continue
        _set_in(data, parts, _plain(value))
    if problems:
        raise CalibrationError(problems)
    return _validate(data, source=None)


def parse_assignment(text: str) -> tuple[str, Any]:
    """``"section.key=VALUE"`` (VALUE a TOML value: ``0.0025``, ``"dual-gain"``, ``[1, 2]``) as a
    (path, value) pair for :func:`with_updates`; the path itself is checked there."""
    path, sep, literal = text.partition("=")
    path, literal = path.strip(), literal.strip()
    if not sep or not path or not literal:
        raise CalibrationError(f"{text!r}: expected section.key=VALUE")
    try:
        return path, tomllib.loads(f"value = {literal}")["value"]
    except tomllib.TOMLDecodeError:
        pass
    if literal.replace("-", "").replace("_", "").isalnum() and not literal[0].isdigit():
        return path, literal  # a bare word such as dual-gain: a string
    raise CalibrationError(f"{text!r}: {literal!r} is not a TOML value (number, string, boolean or list)")


def _validate(data: Mapping[str, Any], source: str | None) -> Calibration:
    """Validate ``data`` and translate pydantic's errors into a :class:`CalibrationError`."""
    if not isinstance(data, Mapping):
        raise CalibrationError(f"calibration must be a table of sections, got {type(data).__name__}", source)
    try:
        return Calibration.model_validate(dict(data))
    except ValidationError as exc:
        raise CalibrationError(_describe_all(exc.errors()), source) from None


def _describe_all(errors: Sequence[ErrorDetails]) -> list[str]:
    """One or more message lines per pydantic error."""
    return [line for error in errors for line in _describe(error)]


def _describe(error: ErrorDetails) -> list[str]:
    """Message lines for one pydantic error: ``dotted.path = value: rule``."""
    loc, kind, ctx = error["loc"], error["type"], error.get("ctx", {})
    path = _format_loc(loc)
    if kind == CROSS_FIELD_ERROR:
        prefix = f"{path}." if path else ""
        return [prefix + line for line in str(ctx["detail"]).splitlines()]
    if kind == FIELD_RULE_ERROR:
        return [f"{path}: {ctx['detail']}"]
    if kind == "missing":
        return [f"{path}: missing required {'section' if len(loc) == 1 else 'key'}"]
    if kind == "extra_forbidden":
        return [f"{path}: unknown key{_suggestion(loc)}"]
    return [f"{path} = {_format_value(error['input'])}: {_rule(error)}"]


def _rule(error: ErrorDetails) -> str:
    """Rule text for a constraint error, falling back to pydantic's own (decapitalised) message."""
    kind, ctx = error["type"], error.get("ctx", {})
    if kind == "value_error" and "error" in ctx:
        return str(ctx["error"])
    template = _RULES.get(kind)
    if template is None:
        message = error["msg"]
        return message[:1].lower() + message[1:]
    rule = template.format(**{key: _format_bound(value) for key, value in ctx.items()})
    if kind in ("too_short", "too_long") and isinstance(error["input"], Sequence):
        rule += f", has {len(error['input'])}"
    return rule


def _format_bound(value: Any) -> Any:
    """Constraint bounds as written in the contract: ``> 0`` rather than pydantic's coerced ``> 0.0``."""
    if isinstance(value, float) and value.is_integer():
        return int(value)
    return value


def _format_loc(loc: tuple[int | str, ...]) -> str:
    """``("lqg", "Q", 2)`` -> ``"lqg.Q[2]"``."""
    text = ""
    for part in loc:
        text += f"[{part}]" if isinstance(part, int) else (f".{part}" if text else str(part))
    return text


def _format_value(value: Any) -> str:
    """TOML-like rendering of an offending value, truncated so one problem stays one line."""
    text = f'"{value}"' if isinstance(value, str) else repr(value)
    if len(text) > _MAX_VALUE_CHARS:
        text = text[: _MAX_VALUE_CHARS - 3] + "..."
    return text


def _suggestion(loc: tuple[int | str, ...]) -> str:
    """`` (did you mean 'x'?)`` for a misspelt key, or ``""`` when nothing is close."""
    model = _model_at(tuple(str(part) for part in loc[:-1]))
    if model is None:
        return ""
    matches = difflib.get_close_matches(str(loc[-1]), list(model.model_fields), n=1)
    return f" (did you mean '{matches[0]}'?)" if matches else ""


def _section_type(annotation: Any) -> type[BaseModel] | None:
    """The model class of a field annotation, unwrapping ``X | None`` (optional sections)."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    if typing.get_origin(annotation) in (typing.Union, types.UnionType):
        members = [_section_type(arg) for arg in typing.get_args(annotation) if arg is not type(None)]
        if len(members) == 1:
            return members[0]
    return None


def _model_at(parts: tuple[str, ...]) -> type[BaseModel] | None:
    """Model class reached by following ``parts`` from :class:`Calibration`, if they name sections."""
    model: type[BaseModel] | None = Calibration
    for part in parts:
        if model is None or part not in model.model_fields:
            return None
        model = _section_type(model.model_fields[part].annotation)
    return model


def _split_path(path: Any) -> tuple[str, ...]:
    """Check a dotted parameter path against the schema and return its parts."""
    if not isinstance(path, str) or not path:
        raise CalibrationError(f"{path!r}: parameter path must be a non-empty string like 'plant.tau1_s'")
    parts = tuple(path.split("."))
    for depth, part in enumerate(parts):
        parent = _model_at(parts[:depth])
        if parent is None:
            raise CalibrationError(f"{path}: unknown parameter ({'.'.join(parts[:depth])} is not a section)")
        if part not in parent.model_fields:
            where = ".".join(parts[:depth]) or "calibration"
            raise CalibrationError(f"{path}: unknown parameter ({where} has no key '{part}')")
    return parts


def _set_in(data: dict[str, Any], parts: tuple[str, ...], value: Any) -> None:
    """Set ``value`` at ``parts`` in a nested dict, creating an absent (optional) section."""
    target = data
    for part in parts[:-1]:
        if not isinstance(target.get(part), dict):
            target[part] = {}
        target = target[part]
    target[parts[-1]] = value


def _plain(value: Any) -> Any:
    """Models become dicts and numpy arrays/scalars become Python values, so pydantic can validate them."""
    if isinstance(value, BaseModel):
        return value.model_dump()
    tolist = getattr(value, "tolist", None)
    return tolist() if callable(tolist) else value
