"""Structured logs: one line per event, as JSON (for journald and log shippers) or as `key=value` text.

Events are ordinary `logging` records carrying an `event` name and a `fields` dict, so the runtime's
own module loggers (a task fault logged by the executive, say) come out in the same format.
"""

from __future__ import annotations

import dataclasses
import enum
import json
import logging
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from datetime import UTC, datetime
from typing import Any, TextIO

import numpy as np

LOGGER_NAME = "ecu_runtime.service"


def _jsonable(value: Any) -> Any:
    """`json.dumps` fallback: numpy scalars and arrays, dataclasses, enums; anything else as text."""
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return dataclasses.asdict(value)
    if isinstance(value, enum.Enum):
        return value.name
    return str(value)


def _timestamp(record: logging.LogRecord) -> str:
    return datetime.fromtimestamp(record.created, UTC).isoformat(timespec="milliseconds")


class JsonFormatter(logging.Formatter):
    """`{"ts", "level", "logger", "event", "msg", ...fields, "exc"?}` on one line."""

    def format(self, record: logging.LogRecord) -> str:
        payload: dict[str, Any] = {
            "ts": _timestamp(record),
            "level": record.levelname.lower(),
            "logger": record.name,
            "event": getattr(record, "event", "log"),
        }
        message = record.getMessage()
        if message:
            payload["msg"] = message
        payload.update(getattr(record, "fields", {}))
        if record.exc_info:
            payload["exc"] = self.formatException(record.exc_info)
        return json.dumps(payload, default=_jsonable, ensure_ascii=False)


class TextFormatter(logging.Formatter):
    """`ts LEVEL event msg key=value ...`; nested values as compact JSON."""

    def format(self, record: logging.LogRecord) -> str:
        parts = [_timestamp(record), record.levelname, getattr(record, "event", "log")]
        message = record.getMessage()
        if message:
            parts.append(message)
        for key, value in getattr(record, "fields", {}).items():
            text = value if isinstance(value, str) else json.dumps(value, default=_jsonable)
            parts.append(f"{key}={text}")
        line = " ".join(parts)
        if record.exc_info:
            line += "\n" + self.formatException(record.exc_info)
        return line


FORMATTERS: dict[str, type[logging.Formatter]] = {"json": JsonFormatter, "text": TextFormatter}


def configure_logging(log_format: str, stream: TextIO | None = None) -> logging.Handler:
    """Route every logger of the process to `stream` (stderr) in `log_format`; returns the handler."""
    if log_format not in FORMATTERS:
        raise ValueError(f"log format must be one of {sorted(FORMATTERS)}, got {log_format!r}")
    handler = logging.StreamHandler(stream if stream is not None else sys.stderr)
    handler.setFormatter(FORMATTERS[log_format]())
    root = logging.getLogger()
    for old in list(root.handlers):
        root.removeHandler(old)
    root.addHandler(handler)
    root.setLevel(logging.INFO)
    return handler


@contextmanager
def routed_logging(log_format: str, stream: TextIO | None = None) -> Iterator[logging.Handler]:
    """`configure_logging` for as long as a command runs: afterwards the root logger has its own
    handlers and level again, so a caller in the same process (a test, a program calling `main`)
    is not left logging to a stream that may be closed by then."""
    root = logging.getLogger()
    handlers, level = list(root.handlers), root.level
    handler = configure_logging(log_format, stream)
    try:
        yield handler
    finally:
        root.removeHandler(handler)
        for old in handlers:
            root.addHandler(old)
        root.setLevel(level)


def log_event(event: str, msg: str = "", level: int = logging.INFO, **fields: Any) -> None:
    """Emit one structured event on the service logger."""
    logging.getLogger(LOGGER_NAME).log(level, msg, extra={"event": event, "fields": fields})
