"""A log's stamps in the whole microseconds the live latch decided on (`input_latch.bus_microsecond`).

candump -l, python-can's text writers and `ecu-runtime record` keep whole microseconds, which read
back as the nearest float (up to 0.12 µs off at this epoch): a log whose stamps all lie that near
whole microseconds is rounded to them. A log of finer stamps (a BLF of python-can's float stamps
from another recorder) is truncated, as the latch truncates.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ecu_runtime.runtime.input_latch import NUDGE_US, US_PER_S

WHOLE_WITHIN_US = 0.3
"""Stamps this near whole microseconds are taken as written in them (a float read back from one
is within 0.12 µs; one of finer stamps is this near on 60 % of its frames, never on all of them)."""


def logged_microseconds(stamps_s: Sequence[float]) -> np.ndarray:
    """Each stamp's bus microsecond (int64), as the live latch took it."""
    stamps = np.asarray(stamps_s, dtype=float)
    whole = np.floor(stamps)
    fraction_us = (stamps - whole) * US_PER_S
    nearest = np.round(fraction_us)
    if np.all(np.abs(fraction_us - nearest) < WHOLE_WITHIN_US):
        micro = nearest
    else:
        micro = np.floor(fraction_us + NUDGE_US)
    return whole.astype(np.int64) * US_PER_S + micro.astype(np.int64)
