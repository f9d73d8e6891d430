"""ASAM MCD-1 XCP 1.x numbers: command codes, packet identifiers, error codes, resources, limits.

Values as the standard defines them (the same as pyxcp's ``pyxcp.types``); the limits are this
slave's choices for classic CAN (MAX_CTO = MAX_DTO = 8, one byte of PID per packet).
"""

from __future__ import annotations

from enum import IntEnum, IntFlag


class Cmd(IntEnum):
    """Command codes (first byte of a CTO from the master)."""

    CONNECT = 0xFF
    DISCONNECT = 0xFE
    GET_STATUS = 0xFD
    SYNCH = 0xFC
    GET_COMM_MODE_INFO = 0xFB
    GET_ID = 0xFA
    GET_SEED = 0xF8
    UNLOCK = 0xF7
    SET_MTA = 0xF6
    UPLOAD = 0xF5
    SHORT_UPLOAD = 0xF4
    BUILD_CHECKSUM = 0xF3
    DOWNLOAD = 0xF0
    DOWNLOAD_NEXT = 0xEF
    SHORT_DOWNLOAD = 0xED
    SET_CAL_PAGE = 0xEB
    GET_CAL_PAGE = 0xEA
    COPY_CAL_PAGE = 0xE4
    SET_DAQ_PTR = 0xE2
    WRITE_DAQ = 0xE1
    SET_DAQ_LIST_MODE = 0xE0
    START_STOP_DAQ_LIST = 0xDE
    START_STOP_SYNCH = 0xDD
    GET_DAQ_PROCESSOR_INFO = 0xDA
    GET_DAQ_RESOLUTION_INFO = 0xD9
    GET_DAQ_EVENT_INFO = 0xD7
    FREE_DAQ = 0xD6
    ALLOC_DAQ = 0xD5
    ALLOC_ODT = 0xD4
    ALLOC_ODT_ENTRY = 0xD3


class Err(IntEnum):
    """Error codes of the ERR packet (second byte)."""

    CMD_SYNCH = 0x00
    CMD_BUSY = 0x10
    DAQ_ACTIVE = 0x11
    CMD_UNKNOWN = 0x20
    CMD_SYNTAX = 0x21
    OUT_OF_RANGE = 0x22
    WRITE_PROTECTED = 0x23
    ACCESS_DENIED = 0x24
    ACCESS_LOCKED = 0x25
    PAGE_NOT_VALID = 0x26
    MODE_NOT_VALID = 0x27
    SEGMENT_NOT_VALID = 0x28
    SEQUENCE = 0x29
    DAQ_CONFIG = 0x2A
    MEMORY_OVERFLOW = 0x30
    GENERIC = 0x31
    RESOURCE_TEMPORARY_NOT_ACCESSIBLE = 0x33


class Resource(IntFlag):
    """Resource bits of CONNECT, GET_STATUS, GET_SEED and UNLOCK."""

    CAL_PAG = 0x01
    DAQ = 0x04
    STIM = 0x08
    PGM = 0x10


PID_RES = 0xFF
PID_ERR = 0xFE
PID_EV = 0xFD
PID_MAX_DAQ = 0xFB
"""Highest packet identifier a DTO may carry (absolute ODT numbers 0..0xFB)."""

MAX_CTO = 8
MAX_DTO = 8
MAX_BS = 43
"""Master block mode: frames per block; 43 × 6 data bytes cover the 255-byte maximum of one DOWNLOAD."""
DOWNLOAD_BYTES_PER_FRAME = MAX_CTO - 2
UPLOAD_BYTES_PER_FRAME = MAX_CTO - 1
SEED_LENGTH = 8
KEY_LENGTH = 8
MAX_CHECKSUM_BLOCK = 0x10000
"""Largest BUILD_CHECKSUM block: bounds the work one command can cost the control loop."""

PROTOCOL_LAYER_VERSION = 0x01
TRANSPORT_LAYER_VERSION = 0x01
DRIVER_VERSION = 0x10

CHECKSUM_CRC_32 = 0x09

GET_ID_ASCII = 0
GET_ID_ASAM_MC2 = 1


class XcpError(Exception):
    """A command refused with ``code``; ``extra`` follows the code in the ERR packet."""

    def __init__(self, code: Err, detail: str = "", extra: bytes = b"") -> None:
        super().__init__(f"{code.name}: {detail}" if detail else code.name)
        self.code = code
        self.detail = detail
        self.extra = extra

    def packet(self) -> bytes:
        return bytes((PID_ERR, self.code)) + self.extra
