"""ecu-runtime: engine-controller runtime for lean-burn flex-fuel engines on SocketCAN.

Importing the package limits BLAS/OpenMP thread pools to one thread. Every matrix here is at
most 14×14: worker threads cannot speed that up, and on a loaded 2-core box their spin-waits made
the gain-table design 10-40× slower (1-2 s instead of 50 ms, measured) and would compete with the
25 ms task for the CPU.
"""

import numpy  # noqa: F401  (loads numpy's BLAS so that the limit below reaches it)
import scipy.linalg  # noqa: F401  (scipy ships its own OpenBLAS)
from threadpoolctl import threadpool_limits

threadpool_limits(limits=1)
