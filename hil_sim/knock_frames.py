"""The diesel's knock frames: each cycle of ``hil_sim.model.diesel_cylinder`` on the bus.

Once the crank has passed a cycle's knock window, the node sends CRANK_SYNC, the window's
KNOCK_SAMPLES (CAN FD, 28 int16 samples per frame) and HIL_TRUTH page 1 (TrueMfb75, TrueBlend,
TrueImep). Layouts come from the DBC: headers are packed with the signal packer, the samples as one
little-endian int16 block whose position is checked against the KNOCK_SAMPLES signals at start.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable

import numpy as np
from cantools.database.can import Database, Message

from hil_sim.codec import SignalPacker, SimFrame, TxMessage
from hil_sim.e2e import COUNTER_MODULUS, crc8
from hil_sim.model.diesel_cylinder import DieselCylinder
from hil_sim.model.ticks import TICK_S

__all__ = ["KnockFrames"]

MICROVOLT = 1e-6
TRUTH_COMBUSTION_PAGE = 1
_SAMPLE = re.compile(r"Sample\d+")


class _SampleFrames:
    """KNOCK_SAMPLES: header by the packer, samples as one int16 block after it."""

    def __init__(self, message: Message) -> None:
        samples = sorted((s for s in message.signals if _SAMPLE.fullmatch(s.name)), key=lambda s: s.start)
        first = samples[0].start
        for k, s in enumerate(samples):
            if (s.start, s.length, s.is_signed, s.byte_order) != (first + 16 * k, 16, True, "little_endian"):
                raise ValueError(f"{message.name}.{s.name}: not the {k}th of consecutive int16 samples")
        self.name = message.name
        self.frame_id = message.frame_id
        self.length = message.length
        self.per_frame = len(samples)
        self.sent = 0
        self._offset = first // 8
        header = {s.name for s in message.signals if not _SAMPLE.fullmatch(s.name)}
        self._pack = SignalPacker(message, names=header).pack
        self.counter = COUNTER_MODULUS - 1

    def frames(self, timestamp: float, cycle: int, counts: np.ndarray, scale_uv: float) -> list[SimFrame]:
        out = []
        for index in range(-(-counts.size // self.per_frame)):
            chunk = counts[index * self.per_frame : (index + 1) * self.per_frame]
            self.counter = (self.counter + 1) % COUNTER_MODULUS
            word = self._pack(
                {
                    "CycleCounter": cycle,
                    "FrameIndex": index,
                    "SamplesInFrame": chunk.size,
                    "SampleScale": scale_uv,
                }
            )
            data = bytearray(self.length)
            data[: self._offset] = (word | self.counter << 8).to_bytes(self._offset, "little")
            data[self._offset : self._offset + 2 * chunk.size] = chunk.astype("<i2").tobytes()
            data[0] = crc8(bytes(data[1:]) + bytes((self.frame_id & 0xFF,)))
            out.append(SimFrame.make(timestamp, self.frame_id, data, True))
        self.sent += len(out)
        return out


class KnockFrames:
    """The frames that report the diesel cylinder's completed cycles."""

    def __init__(self, cylinder: DieselCylinder, db: Database, truth_tx: TxMessage) -> None:
        """``truth_tx``: the node's HIL_TRUTH sender, whose alive counter page 1 shares."""
        self._cylinder = cylinder
        self._sync = TxMessage(db.get_message_by_name("CRANK_SYNC"), TICK_S, False)
        self._samples = _SampleFrames(db.get_message_by_name("KNOCK_SAMPLES"))
        self._truth_tx = truth_tx

    @property
    def frames_sent(self) -> dict[str, int]:
        """The knock frames sent so far (HIL_TRUTH's page 1 is counted with HIL_TRUTH)."""
        return {self._sync.name: self._sync.sent, self._samples.name: self._samples.sent}

    def send_due(self, tick: int, send: Callable[[SimFrame], None]) -> None:
        """Send every cycle whose window closed by ``tick``."""
        t_s = tick * TICK_S
        for cycle, counter in self._cylinder.completed(tick):
            sync = self._sync
            sync.values.update(
                CycleCounter=counter,
                WindowStart=round(cycle.window_start_deg),
                EngineSpeed=cycle.speed_rpm,
                SampleRate=cycle.sample_rate_hz,
                SampleCount=cycle.sample_count,
            )
            send(sync.frame(t_s))
            scale_uv = cycle.knock_full_scale_v / 32768.0 / MICROVOLT
            for frame in self._samples.frames(t_s, counter, cycle.knock_counts(), scale_uv):
                send(frame)
            values = self._truth_tx.values
            mfb75 = cycle.true_mfb75_deg
            values.update(
                TrueCycleCounter=counter,
                TrueMfb75=min(max(mfb75, -50.0), 154.0) if math.isfinite(mfb75) else "SNA",
                TrueBlend=100.0 * cycle.blend.biodiesel_fraction,
                TrueImep=min(max(cycle.imep_bar, 0.0), 655.0),
            )
            send(self._truth_tx.frame(t_s, page=TRUTH_COMBUSTION_PAGE))
