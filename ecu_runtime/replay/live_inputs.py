"""How the live ECU of a log took its inputs: the replay's choice, named apart from the replay
so that `ecu-runtime replay --help` lists it without loading the runtime."""

from __future__ import annotations

import enum


class LiveInputs(enum.Enum):
    """How the live ECU of a log took its inputs, which the replay's releases follow."""

    LATCHED = "latched"
    """At each release on the grid of the log's clock, the frames stamped up to it."""
    ARRIVAL = "arrival"
    """What had arrived when it drained: taken as the frames logged before its command."""
    IGNORED = "ignored"
    """Not followed: releases on the commands' phase, each taking frames up to its own time."""
    AUTO = "auto"
    """Whichever of LATCHED and ARRIVAL the log's start replays closest to (`auto_inputs`);
    resolved before a replay, which takes one of the others."""
