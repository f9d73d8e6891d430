"""Recording CAN to ASAM MDF4 (`.mf4`): python-can's MF4 writer, with the contract attached and the
data frames written in blocks.

python-can's writer hands asammdf one sample per frame: 20 000 frames took it 1.90 s (95 µs a
frame, a tenth of a core on a bus of 1000 frames/s), and this writer 0.05 s in blocks of 500 (3 µs
a frame), measured in the same run, saving included. Here data frames are kept and
written as one block of samples at each `write_block` (the recorder's flush, every 0.5 s) and at
the end; error and remote frames, rare, go through python-can's writer one by one. asammdf keeps
the samples in a temporary file of its own and writes the MDF only when the recording stops, so a
recorder killed outright leaves an empty `.partial.mf4`: record a bus that may be cut off to a
`.log` or `.blf` instead, which keep what was received. `dbc/engine.dbc` is attached to the file, so
asammdf's `MDF.extract_bus_logging` (and CANape, INCA) decode the signals without being given it.
"""

from __future__ import annotations

import math
from datetime import UTC, datetime
from pathlib import Path

import asammdf  # python-can's writer needs it: missing, the command names the extra
import can
import numpy as np
from can.io.mf4 import STD_DTYPE
from can.util import channel2int, len2dlc

from ecu_runtime.can.contract import DEFAULT_DBC
from ecu_runtime.replay.frame_table import HEAD_BYTES, FrameTable

DATA_FRAME_GROUP = 0
"""python-can's writer's channel group of data frames (then error frames, then remote frames)."""


class BlockMF4Writer(can.MF4Writer):
    """python-can's MF4 writer that appends data frames to the file a block at a time."""

    def __init__(
        self, path: str | Path, database: str | Path = DEFAULT_DBC, compression_level: int = 2
    ) -> None:
        super().__init__(path, database=database, compression_level=compression_level)
        self._pending: list[can.Message] = []
        self._started = False

    @property
    def mdf(self) -> asammdf.MDF:
        """The measurement being written (a caller may add channel groups of its own)."""
        return self._mdf

    @property
    def start_s(self) -> float:
        """When the measurement starts, on the frames' clock: times in it count from here."""
        return self._start_time

    def start_at(self, stamp: float) -> None:
        """The measurement starts at the first frame's whole second: python-can's writer starts
        it when it was opened and stores times relative to it, which loses the microseconds of a
        frame stamped far from then (a simulated run's, from 0 s), in float64."""
        whole = math.floor(stamp)
        self._mdf.header.start_time = datetime.fromtimestamp(whole, UTC)
        self._start_time = self.last_timestamp = float(whole)
        self._started = True

    def on_message_received(self, msg: can.Message) -> None:
        if not self._started and msg.timestamp is not None:
            self.start_at(msg.timestamp)
        if msg.is_error_frame or msg.is_remote_frame:
            super().on_message_received(msg)
        else:
            self._pending.append(msg)

    def write_block(self) -> None:
        """Append the data frames received since the last block to the measurement."""
        frames, self._pending = self._pending, []
        if frames:
            self.write_table(FrameTable.from_messages(frames))

    def write_table(self, table: FrameTable) -> None:
        """Append `table`'s frames (in time order) to the measurement, its data frames as one block."""
        if not len(table):
            return
        if not self._started:
            self.start_at(float(table.timestamp[0]))
        other = table.is_error_frame | table.is_remote_frame
        for i in np.flatnonzero(other).tolist():
            super().on_message_received(table.message(i))
        data = table.take(~other) if other.any() else table
        if not len(data):
            return
        self.last_timestamp = max(self.last_timestamp, float(data.timestamp.max()))
        block = np.zeros(len(data), dtype=STD_DTYPE)
        channels = {c: channel2int(c) or 0 for c in set(data.channel.tolist())}
        block["CAN_DataFrame.BusChannel"] = [channels[c] for c in data.channel.tolist()]
        block["CAN_DataFrame.ID"] = data.arbitration_id
        block["CAN_DataFrame.IDE"] = data.is_extended_id
        block["CAN_DataFrame.Dir"] = ~data.is_rx
        block["CAN_DataFrame.DataLength"] = data.length
        block["CAN_DataFrame.DLC"] = data.dlc
        block["CAN_DataFrame.EDL"] = data.is_fd
        block["CAN_DataFrame.BRS"] = data.is_fd & data.bitrate_switch
        block["CAN_DataFrame.ESI"] = data.is_fd & data.error_state_indicator
        payload = block["CAN_DataFrame.DataBytes"]
        payload[:, :HEAD_BYTES] = data.head
        for i in np.flatnonzero(data.is_fd).tolist():  # MDF's DLC of CAN FD is the code, not the length
            block["CAN_DataFrame.DLC"][i] = len2dlc(int(data.dlc[i]))
            payload[i, : data.length[i]] = np.frombuffer(data.data[i], np.uint8)
        self._mdf.extend(DATA_FRAME_GROUP, [(data.timestamp - self._start_time, None), (block, None)])

    def stop(self) -> None:
        self.write_block()
        super().stop()
