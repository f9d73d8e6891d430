"""Real-time set-up of the process that runs the 25 ms loop; every option optional and reported.

Why each option (what the deadline monitor sees without it):
- SCHED_FIFO priority: under the default scheduler any busy process on the core delays a release by
  a time slice (milliseconds); a FIFO thread preempts every ordinary one.
- CPU affinity: pinning the loop to a core that nothing else is pinned to (ideally one isolated with
  `isolcpus=`) keeps its caches warm and keeps it off the core serving interrupts.
- mlockall(MCL_CURRENT | MCL_FUTURE): a page fault on a swapped or not yet touched page costs
  milliseconds; locking keeps them out of the loop.
- Garbage collector: a full collection walks every tracked object (numpy, scipy, cantools and
  pydantic make that hundreds of thousands) and takes milliseconds. `freeze` moves everything made
  during start-up into a permanent generation that collections skip, so the remaining collections
  only see the few young objects the loop makes; `disable` turns the collector off (openpilot's
  choice), which is only safe because the loop makes no reference cycles; a long run shows it in
  the summary's `gc` counts.

The scheduler and affinity calls act on the calling thread (Linux semantics of pid 0), so they
are made by the thread that then runs the loop. A failed option is reported with its reason and,
unless the caller asked for strictness, the service runs without it.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import enum
import errno
import gc
import os
import platform
import resource
from collections.abc import Callable
from dataclasses import dataclass

MCL_CURRENT = 1
MCL_FUTURE = 2
# mlockall's flag values differ on these architectures (0x2000/0x4000); not supported here.
_OTHER_MCL_ARCHS = ("alpha", "ppc", "powerpc", "sparc")


class GcPolicy(enum.StrEnum):
    DEFAULT = "default"
    DISABLE = "disable"
    FREEZE = "freeze"


@dataclass(frozen=True)
class RealtimeOptions:
    rt_priority: int | None = None
    """SCHED_FIFO priority (1..99); None: keep the default scheduler."""
    cpu: int | None = None
    """Pin the loop to this CPU; None: any CPU."""
    mlockall: bool = False
    gc_policy: GcPolicy = GcPolicy.DEFAULT


@dataclass(frozen=True)
class OptionReport:
    option: str
    requested: str
    applied: bool
    detail: str
    """What was done, or why it could not be."""


class RealtimeSetupError(OSError):
    """A requested real-time option could not be applied and the caller required all of them."""


def apply_gc_policy(policy: GcPolicy) -> OptionReport:
    """Call after start-up (the runtime built), so `freeze` covers its objects."""
    if policy is GcPolicy.DEFAULT:
        return OptionReport("gc", policy.value, True, "generational collector unchanged")
    gc.collect()
    if policy is GcPolicy.DISABLE:
        gc.disable()
        return OptionReport("gc", policy.value, True, "collected once, then disabled")
    gc.freeze()
    return OptionReport("gc", policy.value, True, f"collected, {gc.get_freeze_count()} objects frozen")


def apply_mlockall(libc_mlockall: Callable[[int], int] | None = None) -> OptionReport:
    requested = "MCL_CURRENT|MCL_FUTURE"
    machine = platform.machine().lower()
    if any(machine.startswith(arch) for arch in _OTHER_MCL_ARCHS):
        return OptionReport("mlockall", requested, False, f"MCL_* flag values not known for {machine}")
    call = libc_mlockall if libc_mlockall is not None else _libc_mlockall()
    if call is None:
        return OptionReport("mlockall", requested, False, "no C library with mlockall found")
    if call(MCL_CURRENT | MCL_FUTURE) == 0:
        return OptionReport("mlockall", requested, True, "current and future pages locked in RAM")
    err = ctypes.get_errno()
    detail = f"{errno.errorcode.get(err, err)}: {os.strerror(err)}"
    if err in (errno.ENOMEM, errno.EPERM):
        soft, _ = resource.getrlimit(resource.RLIMIT_MEMLOCK)
        limit = "unlimited" if soft == resource.RLIM_INFINITY else f"{soft // 1024} KiB"
        detail += f" (RLIMIT_MEMLOCK {limit}; needs CAP_IPC_LOCK or LimitMEMLOCK=infinity)"
    return OptionReport("mlockall", requested, False, detail)


def _libc_mlockall() -> Callable[[int], int] | None:
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name, use_errno=True)
    except OSError:
        return None
    return getattr(libc, "mlockall", None)


def apply_cpu_affinity(cpu: int) -> OptionReport:
    requested = f"cpu {cpu}"
    allowed = sorted(os.sched_getaffinity(0))
    if cpu not in allowed:
        return OptionReport("cpu", requested, False, f"cpu {cpu} not available to this process: {allowed}")
    try:
        os.sched_setaffinity(0, {cpu})
    except OSError as exc:
        return OptionReport("cpu", requested, False, _os_error(exc))
    return OptionReport("cpu", requested, True, f"loop thread pinned to cpu {cpu}")


def apply_fifo_priority(priority: int) -> OptionReport:
    requested = f"SCHED_FIFO {priority}"
    low, high = os.sched_get_priority_min(os.SCHED_FIFO), os.sched_get_priority_max(os.SCHED_FIFO)
    if not low <= priority <= high:
        return OptionReport("rt_priority", requested, False, f"priority must be within {low}..{high}")
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except OSError as exc:
        detail = _os_error(exc)
        if exc.errno == errno.EPERM:
            soft, _ = resource.getrlimit(resource.RLIMIT_RTPRIO)
            detail += f" (needs CAP_SYS_NICE or RLIMIT_RTPRIO >= {priority}; it is {soft})"
        return OptionReport("rt_priority", requested, False, detail)
    return OptionReport("rt_priority", requested, True, f"loop thread runs SCHED_FIFO at priority {priority}")


def apply_realtime(options: RealtimeOptions) -> list[OptionReport]:
    """Apply what `options` asks, in the order that makes each effective; one report per request.

    The collector policy comes first (its collection allocates), then the memory lock (covering
    what start-up touched), then affinity and the scheduler, right before the loop.
    """
    reports = [apply_gc_policy(options.gc_policy)]
    if options.mlockall:
        reports.append(apply_mlockall())
    if options.cpu is not None:
        reports.append(apply_cpu_affinity(options.cpu))
    if options.rt_priority is not None:
        reports.append(apply_fifo_priority(options.rt_priority))
    return reports


def _os_error(exc: OSError) -> str:
    code = errno.errorcode.get(exc.errno, str(exc.errno)) if exc.errno is not None else "error"
    return f"{code}: {exc.strerror or exc}"
