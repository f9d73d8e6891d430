"""A raw XCP master on a python-can bus: a command out, its answer packets back, nothing more.

The campaigns need a master that does exactly what they say (pyxcp retries, pads and keeps a
receive thread), that survives the ECU dying under it (a request then just times out), and that
costs no import time in the emulated guest. It speaks through the same packets as the fuzzer.
"""

from __future__ import annotations

import math
import time

import can

from campaigns.xcp.packets import download_frames, is_positive, packet
from ecu_runtime.xcp.can_transport import DEFAULT_IDS, XcpCanIds
from ecu_runtime.xcp.constants import UPLOAD_BYTES_PER_FRAME, Cmd


class CanMaster:
    """Requests over ``bus`` (which must receive ``ids.response``); each answer within ``timeout_s``."""

    def __init__(self, bus: can.BusABC, ids: XcpCanIds = DEFAULT_IDS, timeout_s: float = 1.0) -> None:
        self.bus = bus
        self.ids = ids
        self.timeout_s = timeout_s

    def send(self, cto: bytes) -> None:
        self.bus.send(can.Message(arbitration_id=self.ids.command, is_extended_id=False, data=cto))

    def request(self, cto: bytes, answers: int = 1, timeout_s: float | None = None) -> list[bytes]:
        """Send ``cto``, then collect up to ``answers`` response packets (fewer if the time runs out)."""
        self.drain()
        self.send(cto)
        deadline = time.monotonic() + (self.timeout_s if timeout_s is None else timeout_s)
        received: list[bytes] = []
        while len(received) < answers and (answer := self.answer(deadline - time.monotonic())) is not None:
            received.append(answer)
        return received

    def drain(self) -> None:
        """Forget answers that came too late for an earlier request."""
        while self.bus.recv(timeout=0.0) is not None:
            pass

    def read(self, address: int, size: int) -> bytes | None:
        """SET_MTA + UPLOAD; None if a step was refused or unanswered."""
        if not self.ok(packet(Cmd.SET_MTA, 0, address)):
            return None
        frames = self.request(packet(Cmd.UPLOAD, size), math.ceil(size / UPLOAD_BYTES_PER_FRAME))
        data = b"".join(frame[1:] for frame in frames if is_positive(frame))
        return data if len(data) == size else None

    def start_write(self, address: int, data: bytes) -> bool:
        """SET_MTA and one DOWNLOAD block, its answer (once the ECU has validated and persisted the
        change) left to `answer`; False if SET_MTA was refused or unanswered."""
        if not self.ok(packet(Cmd.SET_MTA, 0, address)):
            return False
        for frame in download_frames(data):
            self.send(frame)
        return True

    def answer(self, timeout_s: float) -> bytes | None:
        """The next response packet, if one comes within ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:
            msg = self.bus.recv(timeout=left)
            if msg is not None and msg.arbitration_id == self.ids.response and not msg.is_error_frame:
                return bytes(msg.data)
        return None

    def ok(self, cto: bytes) -> bool:
        answers = self.request(cto)
        return bool(answers) and is_positive(answers[0])
