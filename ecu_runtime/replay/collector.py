"""The cyclic garbage collector paused for a stretch of work that makes no reference cycles.

Its collections run on the count of container objects made, not on what they could free: after
the imports a full one traverses about a hundred thousand live objects (10-30 ms), and a replay
or the parse of the DBC makes enough objects to trigger them while leaving nothing only the
collector could free. Paused, nothing is lost (what cycles there are wait for the next one).
"""

from __future__ import annotations

import contextlib
import gc
from collections.abc import Iterator


@contextlib.contextmanager
def collector_paused() -> Iterator[None]:
    """The cyclic garbage collector off, then as it was (also when the work raises)."""
    enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if enabled:
            gc.enable()
