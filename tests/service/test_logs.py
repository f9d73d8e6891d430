"""Structured log lines: one JSON object per event with its fields, or key=value text."""

from __future__ import annotations

import io
import json
import logging
import sys

import numpy as np
import pytest

from ecu_runtime.service.logs import (
    JsonFormatter,
    TextFormatter,
    configure_logging,
    log_event,
    routed_logging,
)
from ecu_runtime.service.realtime_setup import OptionReport


def record(**fields: object) -> logging.LogRecord:
    rec = logging.LogRecord("ecu_runtime.service", logging.WARNING, __file__, 1, "bus down", None, None)
    rec.event = "bus_error"
    rec.fields = fields
    return rec


def test_json_line_carries_event_level_message_and_fields():
    line = JsonFormatter().format(record(send_errors=np.int64(3), ratio=np.float64(0.5)))
    payload = json.loads(line)
    assert "\n" not in line
    assert payload["event"] == "bus_error"
    assert payload["level"] == "warning"
    assert payload["msg"] == "bus down"
    assert payload["send_errors"] == 3 and payload["ratio"] == 0.5
    assert payload["ts"].endswith("+00:00")


def test_json_line_serialises_dataclasses_and_exceptions():
    rec = record(report=OptionReport("cpu", "cpu 1", False, "EPERM"))
    try:
        raise RuntimeError("boom")
    except RuntimeError:
        rec.exc_info = sys.exc_info()
    payload = json.loads(JsonFormatter().format(rec))
    assert payload["report"] == {"option": "cpu", "requested": "cpu 1", "applied": False, "detail": "EPERM"}
    assert "RuntimeError: boom" in payload["exc"]


def test_text_line_is_key_value():
    line = TextFormatter().format(record(send_errors=3, detail="Network is down"))
    assert " WARNING bus_error bus down send_errors=3 detail=Network is down" in line


def test_configured_root_logger_formats_other_modules_too():
    stream = io.StringIO()
    root = logging.getLogger()
    saved = (list(root.handlers), root.level)
    try:
        configure_logging("json", stream)
        logging.getLogger("ecu_runtime.runtime.executive").error("task %s failed", "AfrTask")
        log_event("running", period_ms=25.0)
    finally:
        root.handlers[:] = saved[0]
        root.setLevel(saved[1])
    first, second = (json.loads(line) for line in stream.getvalue().splitlines())
    assert first["event"] == "log" and first["msg"] == "task AfrTask failed"
    assert second["event"] == "running" and second["period_ms"] == 25.0


def test_a_command_run_in_process_leaves_the_callers_logging_as_it_was():
    """`run` called through `main` (a test, a program) routes the logs only while it runs: a
    handler left on a stream closed since made every later log record a '--- Logging error ---'."""
    root = logging.getLogger()
    mine = logging.StreamHandler(io.StringIO())
    saved = (list(root.handlers), root.level)
    root.addHandler(mine)
    root.setLevel(logging.WARNING)
    stream = io.StringIO()
    try:
        with routed_logging("json", stream) as handler:
            assert root.handlers == [handler]
            log_event("running", period_ms=25.0)
        assert root.handlers == [*saved[0], mine] and root.level == logging.WARNING
        logging.getLogger("ecu_runtime").warning("after the command")
    finally:
        root.handlers[:] = saved[0]
        root.setLevel(saved[1])
    assert [json.loads(line)["event"] for line in stream.getvalue().splitlines()] == ["running"]
    assert mine.stream.getvalue() == "after the command\n"


def test_unknown_log_format_is_refused():
    with pytest.raises(ValueError, match="log format"):
        configure_logging("xml")
