"""The pieces of `replay.following`: the live ECU's skips and what counts as the same command."""

from __future__ import annotations

import numpy as np

from ecu_runtime.replay.following import same_command
from ecu_runtime.replay.live_skips import LiveSkips
from ecu_runtime.runtime.clock import SimulatedClock


def test_commands_are_the_same_in_every_signal_but_checksum_and_counter():
    live = bytes([0x4B, 0x15, 0x31, 0x05, 0xD2, 0x04, 0x0C, 0x1E])  # mode 1, counter 5
    assert same_command(bytes([0x99, 0x1A]) + live[2:], live)  # other checksum and counter
    assert not same_command(bytes([0x4B, 0x25]) + live[2:], live)  # mode 2
    assert not same_command(live[:7] + b"\x1f", live)
    assert not same_command(None, live)
    assert not same_command(live, live[:1]) and not same_command(live[:4], live)


def test_a_command_read_as_a_stalled_release_moves_the_skips():
    ran = np.array([True, True, False, False, True, True])
    skips = LiveSkips(SimulatedClock(), ran, 0.025)
    assert skips.next_ran(1) == 4 and skips.next_ran(5) is None
    skips.take_for(2, 4)  # release 2 ran and stalled past 3 and 4
    assert skips.ran.tolist() == [True, True, True, False, False, True]
    assert skips.stalled_past == {3, 4}
    assert skips.next_ran(1) == 2 and skips.next_ran(2) == 5
    assert ran.tolist() == [True, True, False, False, True, True], "the schedule given is not changed"


def test_the_skips_let_time_pass_to_just_before_the_next_release_run():
    clock = SimulatedClock()
    skips = LiveSkips(clock, np.array([True, False, False, True]), 0.025)
    skips.on_step(0.0)
    assert 0.050 < clock.now() < 0.0501  # the executive then skips releases 1 and 2 as overrun
    skips.on_step(0.075)
    assert clock.now() < 0.0501, "no skip after the last release run"
