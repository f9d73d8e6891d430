"""The per-step path that `ECU_RUNTIME_COMPILE=1 pip install .` compiles with mypyc (setup.py),
and which of it runs compiled here. Compiled, the replay loop runs 7.98 times as fast, all of
`replay_offline` 5.93 times and `ecu-runtime replay` with the read of its log 3.85 times
(`python bench/compiled_speedup.py --pairs 5`, docs/performance.md): the read is numpy and
python-can code that is not compiled. The source is the same, type-checked by mypy as it builds."""

from __future__ import annotations

import importlib.machinery
import importlib.util

COMPILED_MODULES = (
    "ecu_runtime.can.codec",
    "ecu_runtime.can.e2e",
    "ecu_runtime.can.layout",
    "ecu_runtime.can.validity",
    "ecu_runtime.control.adaptation",
    "ecu_runtime.control.afr_controller",
    "ecu_runtime.control.estimator",
    "ecu_runtime.control.fueling",
    "ecu_runtime.control.gain_table",
    "ecu_runtime.control.plant",
    "ecu_runtime.control.tracker",
    "ecu_runtime.replay.frame_feed",
    "ecu_runtime.replay.live_skips",
    "ecu_runtime.replay.sent_frames",
    "ecu_runtime.runtime.afr_task",
    "ecu_runtime.runtime.app",
    "ecu_runtime.runtime.clock",
    "ecu_runtime.runtime.executive",
    "ecu_runtime.runtime.modes",
    "ecu_runtime.runtime.sensor_inputs",
    "ecu_runtime.runtime.status_task",
    "ecu_runtime.runtime.timing",
    "ecu_runtime.simulation.recorder",
)
"""Everything a 25 ms step and a received frame run through, beside python-can and cantools."""


def compiled_now() -> list[str]:
    """The modules of `COMPILED_MODULES` this interpreter loads as compiled extensions."""
    compiled = []
    for name in COMPILED_MODULES:
        spec = importlib.util.find_spec(name)
        if spec is not None and isinstance(spec.loader, importlib.machinery.ExtensionFileLoader):
            compiled.append(name)
    return compiled
