"""The replay command's heap settings: glibc's mallopt with each parameter, and a real one applies."""

from __future__ import annotations

import platform
import subprocess
import sys

import pytest

from ecu_runtime.replay.heap import M_ARENA_MAX, M_MMAP_THRESHOLD, M_TRIM_THRESHOLD, retain_freed_memory


def test_every_setting_is_given_to_mallopt_and_a_refusal_is_reported():
    calls: list[tuple[int, int]] = []
    assert retain_freed_memory(lambda param, value: calls.append((param, value)) or 1)
    assert calls == [(M_ARENA_MAX, 1), (M_MMAP_THRESHOLD, 64 << 20), (M_TRIM_THRESHOLD, 256 << 20)]
    assert not retain_freed_memory(lambda param, value: 0 if param == M_MMAP_THRESHOLD else 1)


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="glibc's mallopt")
def test_glibcs_mallopt_takes_the_settings():
    """In a process of its own: the settings last until it exits."""
    code = "from ecu_runtime.replay.heap import retain_freed_memory; print(retain_freed_memory())"
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True)
    assert out.stdout.strip() == "True"
