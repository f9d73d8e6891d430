"""XCP command packets as the standard lays them out, and what an answer packet is.

The campaigns build their hostile traffic from well-formed packets (then cut, stretched, sent out
of order or with edge values) and judge every answer by its first bytes. The layouts are those of
ASAM MCD-1 XCP 1.x, Part 2 (Intel byte order), written here as ``struct`` formats that include the
command byte; the slave under test has its own reading of them, so the two are independent.
"""

from __future__ import annotations

import struct
from collections.abc import Callable

from ecu_runtime.xcp.constants import (
    DOWNLOAD_BYTES_PER_FRAME,
    MAX_CTO,
    PID_ERR,
    PID_RES,
    Cmd,
    Err,
    Resource,
)
from ecu_runtime.xcp.security import compute_key

LAYOUTS: dict[Cmd, str] = {
    Cmd.CONNECT: "<BB",  # mode
    Cmd.DISCONNECT: "<B",
    Cmd.GET_STATUS: "<B",
    Cmd.SYNCH: "<B",
    Cmd.GET_COMM_MODE_INFO: "<B",
    Cmd.GET_ID: "<BB",  # type
    Cmd.GET_SEED: "<BBB",  # mode, resource
    Cmd.UNLOCK: "<BB",  # remaining key length, then key bytes
    Cmd.SET_MTA: "<BxxBI",  # extension, address
    Cmd.UPLOAD: "<BB",  # count
    Cmd.SHORT_UPLOAD: "<BBxBI",  # count, extension, address
    Cmd.BUILD_CHECKSUM: "<BxxxI",  # block size
    Cmd.DOWNLOAD: "<BB",  # count, then data
    Cmd.DOWNLOAD_NEXT: "<BB",  # remaining count, then data
    Cmd.SHORT_DOWNLOAD: "<BBxBI",  # count, extension, address, then data
    Cmd.SET_CAL_PAGE: "<BBBB",  # mode, segment, page
    Cmd.GET_CAL_PAGE: "<BBB",  # mode, segment
    Cmd.COPY_CAL_PAGE: "<BBBBB",  # source segment, page, target segment, page
    Cmd.SET_DAQ_PTR: "<BxHBB",  # DAQ list, ODT, entry
    Cmd.WRITE_DAQ: "<BBBBI",  # bit offset, size, extension, address
    Cmd.SET_DAQ_LIST_MODE: "<BBHHBB",  # mode, DAQ list, event channel, prescaler, priority
    Cmd.START_STOP_DAQ_LIST: "<BBH",  # mode, DAQ list
    Cmd.START_STOP_SYNCH: "<BB",  # mode
    Cmd.GET_DAQ_PROCESSOR_INFO: "<B",
    Cmd.GET_DAQ_RESOLUTION_INFO: "<B",
    Cmd.GET_DAQ_EVENT_INFO: "<BxH",  # event channel
    Cmd.FREE_DAQ: "<B",
    Cmd.ALLOC_DAQ: "<BxH",  # count
    Cmd.ALLOC_ODT: "<BxHB",  # DAQ list, count
    Cmd.ALLOC_ODT_ENTRY: "<BxHBB",  # DAQ list, ODT, count
}
"""Every command the slave implements, its fixed part as a ``struct`` format."""

DATA_FOLLOWS = frozenset({Cmd.UNLOCK, Cmd.DOWNLOAD, Cmd.DOWNLOAD_NEXT, Cmd.SHORT_DOWNLOAD})
"""Commands whose fixed part is followed by a variable number of bytes."""

ERROR_NAMES = {int(code): code.name for code in Err}


def packet(command: Cmd, *fields: int, data: bytes = b"") -> bytes:
    """The packet of ``command`` with its fields in layout order, then ``data``."""
    return struct.pack(LAYOUTS[command], command, *fields) + data


def fixed_length(command: Cmd) -> int:
    """Bytes of the fixed part of ``command``, the command byte included."""
    return struct.calcsize(LAYOUTS[command])


def field_sizes(command: Cmd) -> list[int]:
    """Byte sizes of the fields after the command byte (pad bytes excluded)."""
    codes = LAYOUTS[command][2:].replace("x", "")
    return [struct.calcsize("<" + code) for code in codes]


def is_positive(answer: bytes) -> bool:
    return answer[:1] == bytes((PID_RES,))


def error_code(answer: bytes) -> int | None:
    """The error code of an ERR packet, None for anything else."""
    return answer[1] if len(answer) >= 2 and answer[0] == PID_ERR else None


def answer_kind(answer: bytes) -> str:
    """``positive``, ``ERR_<name>`` or ``malformed`` (neither, or an error code the standard lacks)."""
    if is_positive(answer):
        return "positive"
    code = error_code(answer)
    if code in ERROR_NAMES:
        return f"ERR_{ERROR_NAMES[code]}"
    return "malformed"


Request = Callable[[bytes], list[bytes]]
"""Sends one command packet, returns the packets that answer it (possibly none)."""


def request_seed(request: Request, resource: Resource) -> bytes | None:
    """GET_SEED in as many parts as the slave sends: the seed, empty if ``resource`` is unlocked
    already, None if the slave refused (the refusal is then the caller's to see)."""
    seed = b""
    answers = request(packet(Cmd.GET_SEED, 0, resource))
    while answers and is_positive(answers[0]) and len(answers[0]) >= 2:
        remaining, part = answers[0][1], answers[0][2:]
        seed += part[:remaining]
        if len(part) >= remaining:
            return seed
        answers = request(packet(Cmd.GET_SEED, 1, 0))
    return None


def unlock(request: Request, resource: Resource, secret: bytes) -> bytes | None:
    """Seed and key for ``resource``: the answer to the last UNLOCK, None if a step was refused."""
    seed = request_seed(request, resource)
    if not seed:
        return None
    return send_key(request, compute_key(secret, seed))


def send_key(request: Request, key: bytes) -> bytes | None:
    """UNLOCK with ``key`` in parts of MAX_CTO - 2 bytes; the answer to the last part."""
    answer: list[bytes] = []
    for offset in range(0, max(len(key), 1), MAX_CTO - 2):
        answer = request(packet(Cmd.UNLOCK, len(key) - offset, data=key[offset : offset + MAX_CTO - 2]))
        if not answer or not is_positive(answer[0]):
            break
    return answer[0] if answer else None


def download_frames(data: bytes) -> list[bytes]:
    """One DOWNLOAD in master block mode: the DOWNLOAD and its DOWNLOAD_NEXTs (6 data bytes each)."""
    step = DOWNLOAD_BYTES_PER_FRAME
    frames = [packet(Cmd.DOWNLOAD, len(data), data=data[:step])]
    frames += [
        packet(Cmd.DOWNLOAD_NEXT, len(data) - offset, data=data[offset : offset + step])
        for offset in range(step, len(data), step)
    ]
    return frames
