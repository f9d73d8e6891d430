"""Writing frames to a log with python-can's writer for the file's extension (.log, .asc, .blf, ...)."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import can


def write_log(path: str | Path, frames: Iterable[can.Message]) -> int:
    """Write `frames` (in time order: text writers clamp a timestamp that goes back); returns the count.

    Raises ValueError for an extension python-can has no writer for.
    """
    count = 0
    with can.Logger(path) as writer:
        for msg in frames:
            writer.on_message_received(msg)
            count += 1
    return count
