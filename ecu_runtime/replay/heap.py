"""The heap of a batch replay: glibc's malloc told to keep what is freed for the next allocation.

By default glibc maps every allocation above 128 KiB (numpy's column temporaries) afresh and
unmaps it when it is freed, and gives each thread an arena of its own, whose freed memory the
others cannot reuse. A page the process has not touched before costs a page fault, 2-3 µs on a
virtual machine (measured: 0.6 ms a MiB): reading and replaying the 10-minute bench log took
35 000 of them (80-100 ms of a 0.4 s command), half on memory that had been freed before. With
one arena, allocations up to 64 MiB from the heap and no trimming below 256 MiB free at its
top, freed pages are reused: 18 000 faults, and the command took 446 -> 389 ms (medians of 10
alternating runs). The process keeps its peak heap until it exits, which a command that ends
with its replay can afford (a library caller is left alone).
"""

from __future__ import annotations

import ctypes
import ctypes.util
from collections.abc import Callable

M_TRIM_THRESHOLD = -1
M_MMAP_THRESHOLD = -3
M_ARENA_MAX = -8
SETTINGS = ((M_ARENA_MAX, 1), (M_MMAP_THRESHOLD, 64 << 20), (M_TRIM_THRESHOLD, 256 << 20))
"""glibc's mallopt parameters (malloc.h) and their values here."""


def retain_freed_memory(mallopt: Callable[[int, int], int] | None = None) -> bool:
    """Apply `SETTINGS` with glibc's mallopt, before the threads that allocate start; False
    where there is none (another C library) or glibc refused a setting."""
    call = mallopt if mallopt is not None else _glibc_mallopt()
    return call is not None and all([call(param, value) == 1 for param, value in SETTINGS])  # each one tried


def _glibc_mallopt() -> Callable[[int, int], int] | None:
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name)
    except OSError:
        return None
    if not hasattr(libc, "gnu_get_libc_version"):  # musl and others: other parameter numbers
        return None
    mallopt = libc.mallopt
    mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
    mallopt.restype = ctypes.c_int
    return mallopt
