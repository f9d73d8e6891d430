"""Real-time options: each applied or reported with its reason; nothing here is fatal."""

from __future__ import annotations

import ctypes
import errno
import gc
import os
import threading
from collections.abc import Callable
from typing import TypeVar

import pytest

from ecu_runtime.service.realtime_setup import (
    MCL_CURRENT,
    MCL_FUTURE,
    GcPolicy,
    RealtimeOptions,
    apply_cpu_affinity,
    apply_fifo_priority,
    apply_gc_policy,
    apply_mlockall,
    apply_realtime,
)

T = TypeVar("T")


def in_thread(call: Callable[[], T]) -> T:
    """Scheduler and affinity act on the calling thread: keep them off pytest's own."""
    result: list[T] = []
    thread = threading.Thread(target=lambda: result.append(call()))
    thread.start()
    thread.join()
    return result[0]


def test_gc_freeze_moves_start_up_objects_out_of_collections():
    try:
        report = apply_gc_policy(GcPolicy.FREEZE)
        assert report.applied
        assert gc.get_freeze_count() > 1000
        assert f"{gc.get_freeze_count()} objects frozen" in report.detail
    finally:
        gc.unfreeze()


def test_gc_disable_turns_the_collector_off():
    try:
        assert apply_gc_policy(GcPolicy.DISABLE).applied
        assert not gc.isenabled()
    finally:
        gc.enable()


def test_cpu_not_available_is_reported_not_applied():
    missing = max(os.sched_getaffinity(0)) + 1
    report = apply_cpu_affinity(missing)
    assert not report.applied
    assert f"cpu {missing} not available" in report.detail


def test_cpu_affinity_pins_the_calling_thread():
    cpu = min(os.sched_getaffinity(0))
    report, mask = in_thread(lambda: (apply_cpu_affinity(cpu), os.sched_getaffinity(0)))
    assert report.applied
    assert mask == {cpu}
    assert len(os.sched_getaffinity(0)) >= 1  # pytest's thread keeps its own mask


@pytest.mark.parametrize("priority", [0, 100])
def test_fifo_priority_out_of_range_is_refused(priority: int):
    report = apply_fifo_priority(priority)
    assert not report.applied
    assert "within 1..99" in report.detail


def test_fifo_priority_applies_or_says_which_privilege_is_missing():
    report, policy = in_thread(lambda: (apply_fifo_priority(1), os.sched_getscheduler(0)))
    assert report.applied == (policy == os.SCHED_FIFO)
    if not report.applied:
        assert "CAP_SYS_NICE" in report.detail


def test_mlockall_failure_names_errno_and_limit():
    flags_seen = []

    def refusing(flags: int) -> int:
        flags_seen.append(flags)
        ctypes.set_errno(errno.ENOMEM)
        return -1

    report = apply_mlockall(refusing)
    assert flags_seen == [MCL_CURRENT | MCL_FUTURE]
    assert not report.applied
    assert report.detail.startswith("ENOMEM")
    assert "RLIMIT_MEMLOCK" in report.detail


def test_mlockall_success_is_reported():
    assert apply_mlockall(lambda flags: 0).applied


def test_apply_realtime_reports_every_request_in_order():
    missing = max(os.sched_getaffinity(0)) + 1
    reports = apply_realtime(RealtimeOptions(rt_priority=0, cpu=missing))
    assert [r.option for r in reports] == ["gc", "cpu", "rt_priority"]
    assert [r.applied for r in reports] == [True, False, False]
