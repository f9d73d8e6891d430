"""Writing frames to a log with python-can's writer for the file's extension (.log, .asc, .blf, ...)."""

from __future__ import annotations

import copy
from collections.abc import Iterable
from pathlib import Path

import can
from can.util import channel2int

BLF_CHANNELS = 0xFFFF
"""BLF's channel field is 16 bits and 1-based: python-can writes a name's trailing number plus one."""


class BlfChannels(can.Listener):
    """python-can's BLF writer takes the trailing digits of a channel name ("vcan0" → 0) as BLF's
    channel number and fails on one that does not fit (a virtual channel named by a uuid, say);
    such frames are written on the writer's default channel instead of losing the recording."""

    def __init__(self, writer: can.Listener) -> None:
        self.writer = writer

    def on_message_received(self, msg: can.Message) -> None:
        number = channel2int(msg.channel)
        if number is not None and not 0 <= number < BLF_CHANNELS - 1:
            msg = copy.copy(msg)
            msg.channel = None
        self.writer.on_message_received(msg)

    def stop(self) -> None:
        self.writer.stop()


def open_log_writer(path: str | Path) -> can.Listener:
    """python-can's writer for `path`'s extension (ValueError for one it has no writer for)."""
    writer = can.Logger(path)
    return BlfChannels(writer) if isinstance(writer, can.BLFWriter) else writer


def flush_log(writer: can.Listener) -> None:
    """Hand everything `writer` holds to the operating system, so that a process killed after
    this leaves it in the file. python-can's BLF writer keeps up to a 128 KiB container in
    memory until it is full; its `_flush` is the one way to write that container early."""
    inner = writer.writer if isinstance(writer, BlfChannels) else writer
    if isinstance(inner, can.BLFWriter):
        inner._flush()
    file = getattr(inner, "file", None)
    if file is not None and not file.closed:
        file.flush()


def write_log(path: str | Path, frames: Iterable[can.Message]) -> int:
    """Write `frames` (in time order: text writers clamp a timestamp that goes back); returns the count.

    Raises ValueError for an extension python-can has no writer for.
    """
    count = 0
    writer = open_log_writer(path)
    try:
        for msg in frames:
            writer.on_message_received(msg)
            count += 1
    finally:
        writer.stop()
    return count
