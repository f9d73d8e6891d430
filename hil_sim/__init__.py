"""hil_sim: the virtual engine (ENGINE, LNT and HIL nodes of dbc/engine.dbc).

A plant deliberately harder than the controller's three-lag model: a pure exhaust transport
delay, per-cycle injection with shot-to-shot noise, partial burn past the lean limit, fuel-line
blend dynamics, a lagged and noisy λ sensor with warm-up, a biased MAF and a lean-NOx trap that
asks for regeneration. It shares nothing with ``ecu_runtime`` but the DBC file.

The physics is ``hil_sim.model`` (no bus); ``hil_sim.node.VirtualEngine`` is that model with its CAN
node (commands, frames, E2E, faults on frames). See docs/virtual-engine.md.
"""

from hil_sim.codec import default_dbc_path
from hil_sim.model.engine import Truth
from hil_sim.node import EngineStats, VirtualEngine
from hil_sim.scenario import Scenario, ScenarioError, list_scenarios, load_scenario, parse_scenario

__all__ = [
    "EngineStats",
    "Scenario",
    "ScenarioError",
    "Truth",
    "VirtualEngine",
    "default_dbc_path",
    "list_scenarios",
    "load_scenario",
    "parse_scenario",
]
