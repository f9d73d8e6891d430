"""ecu-runtime: engine-controller runtime for lean-burn flex-fuel engines on SocketCAN.

Importing the package does nothing but define `limit_blas_threads`: a command that needs no
linear algebra (`--help`, `schema`, `record`, ...) should not pay for loading numpy and scipy.
The commands that do linear algebra in their loop call it first.
"""

from __future__ import annotations


def limit_blas_threads() -> None:
    """Limit the BLAS/OpenMP thread pools of numpy and scipy to one thread.

    Every matrix here is at most 14×14: worker threads cannot speed that up, and on a loaded
    2-core box their spin-waits made the gain-table design 10-40× slower (0.5-2 s instead of
    50 ms, measured) and would compete with the 25 ms task for the CPU. threadpoolctl limits only
    the libraries already loaded, so both are loaded here first (scipy ships its own OpenBLAS).
    """
    import numpy  # noqa: F401, PLC0415
    import scipy.linalg  # noqa: F401, PLC0415
    from threadpoolctl import threadpool_limits  # noqa: PLC0415

    threadpool_limits(limits=1)
