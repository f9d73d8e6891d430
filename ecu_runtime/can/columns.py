"""The message layouts over numpy arrays: a whole log's frames of one message judged and decoded at
once (the replay's columns), with the shifts, masks, scale, offset, SNA codes and E2E facts of
`ecu_runtime.can.layout`, so that a column holds what the receive path decodes from each frame.

Signals are read from each classic (8-byte) frame as one little-endian 64-bit word; the checksum
and counter of frames of any length.
"""

from __future__ import annotations

import numpy as np

from ecu_runtime.can.e2e import COUNTER_MODULO, CRC_INIT, CRC_TABLE, CRC_XOROUT
from ecu_runtime.can.layout import MessageLayout, SignalLayout

WORD_BYTES = 8

_CRC_TABLE = np.frombuffer(CRC_TABLE, dtype=np.uint8)


def words(payloads: np.ndarray) -> np.ndarray:
    """Each row of an (n, 8) uint8 array as the little-endian integer `SignalLayout.raw` reads."""
    if payloads.ndim != 2 or payloads.shape[1] != WORD_BYTES:
        raise ValueError(f"column decoding reads 8-byte frames, not rows of shape {payloads.shape[1:]}")
    return np.ascontiguousarray(payloads, dtype=np.uint8).view("<u8").ravel()


def raw_column(field: SignalLayout, words: np.ndarray) -> np.ndarray:
    """`field.raw` of every word: uint64 codes, or int64 in two's complement for a signed field."""
    raw = (words >> np.uint64(field.start)) & np.uint64(field.mask)
    if not field.is_signed:
        return raw
    signed = raw.astype(np.int64)
    return np.where(signed & field.sign_bit, signed - (field.mask + 1), signed)


def physical_column(field: SignalLayout, words: np.ndarray) -> np.ndarray:
    """`field.physical` of every word: raw · scale + offset, NaN for the SNA code."""
    raw = raw_column(field, words)
    value = raw.astype(float) * field.scale + field.offset
    if field.sna is not None:
        value[raw == field.sna] = np.nan
    return value


def checksums_ok(layout: MessageLayout, payloads: np.ndarray) -> np.ndarray:
    """Per row of an (n, length) uint8 array: whether byte 0 is the E2E checksum of the rest (CRC-8
    SAE J1850 over bytes 1.. and the id's low byte, `e2e.e2e_checksum`), all rows at once with the
    CRC's byte table."""
    crc = np.full(len(payloads), CRC_INIT, dtype=np.uint8)
    for column in (*payloads[:, 1:].T, np.full(len(payloads), layout.frame_id & 0xFF, dtype=np.uint8)):
        crc = _CRC_TABLE[crc ^ column]
    return (crc ^ CRC_XOROUT) == payloads[:, 0]


def counters(payloads: np.ndarray) -> np.ndarray:
    """Per row: the alive counter (low nibble of byte 1, `e2e.counter_of`), as int64."""
    return payloads[:, 1].astype(np.int64) & (COUNTER_MODULO - 1)
