"""`batch sim`'s runs: one task per scenario, combination of swept values and seed, run in the
worker by the functions `ecu-runtime sim` uses (the scenario and calibration as their TOML text,
so that a worker on another machine needs no file of this one)."""

from __future__ import annotations

import tomllib
from collections.abc import Mapping, Sequence
from importlib import resources
from pathlib import Path
from typing import Any

from ecu_runtime.batch.engine import Task
from ecu_runtime.batch.grid import Sweep, combinations, describe, validate

FUNCTION = "ecu_runtime.batch.sim_task:run_sim"


def run_sim(args: dict[str, Any]) -> dict[str, Any]:
    """One `sim --json` run: its summary, nested sections flattened to dotted keys."""
    import hil_sim  # noqa: PLC0415 - in the worker
    from ecu_runtime.calibration import parse_calibration, with_updates  # noqa: PLC0415
    from ecu_runtime.cli.sim_cmd import summary_of  # noqa: PLC0415
    from ecu_runtime.simulation.lockstep import run_scenario  # noqa: PLC0415

    scenario = hil_sim.parse_scenario(tomllib.loads(args["scenario"]), args["scenario_source"])
    scenario = scenario.model_copy(update={"seed": args["seed"]})
    cal = with_updates(parse_calibration(tomllib.loads(args["calibration"])), args["updates"])
    return flatten(summary_of(run_scenario(cal, scenario)))


def flatten(summary: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """{"timing": {"max_ms": 1}} → {"timing.max_ms": 1}: one column per metric."""
    flat: dict[str, Any] = {}
    for name, value in summary.items():
        if isinstance(value, Mapping):
            flat.update(flatten(value, f"{prefix}{name}."))
        else:
            flat[f"{prefix}{name}"] = value
    return flat


def scenario_file(name: str) -> Path:
    """The file `hil_sim.load_scenario(name)` reads: a shipped scenario's by name first."""
    shipped = Path(str(resources.files("hil_sim") / "scenarios" / f"{name}.toml"))
    return shipped if shipped.is_file() else Path(name)


def sim_tasks(
    scenarios: Sequence[str], calibration: Path | None, sweeps: Sequence[Sweep], seeds: Sequence[int]
) -> tuple[list[Task], dict[str, dict[str, Any]]]:
    """The tasks of the grid, each scenario's calibration checked with every combination first,
    and each task's parameters by key (the row's leading columns)."""
    import hil_sim  # noqa: PLC0415
    from ecu_runtime.calibration import load_calibration  # noqa: PLC0415
    from ecu_runtime.cli.sim_cmd import default_calibration  # noqa: PLC0415

    tasks: list[Task] = []
    parameters: dict[str, dict[str, Any]] = {}
    for name in scenarios:
        scenario = hil_sim.load_scenario(name)
        if scenario.matrix is not None:
            raise ValueError(f"{name}: a knock test matrix, with its own tables: run it with ecu-runtime sim")
        cal_path = calibration or default_calibration(scenario)
        validate(load_calibration(cal_path), sweeps, str(cal_path))
        common = {
            "scenario": scenario_file(name).read_text(encoding="utf-8"),
            "scenario_source": name,
            "calibration": cal_path.read_text(encoding="utf-8"),
        }
        for updates in combinations(sweeps):
            for seed in seeds:
                key = f"{name} {describe(updates)} seed={seed}"
                tasks.append(Task(key, FUNCTION, {**common, "updates": updates, "seed": seed}))
                parameters[key] = {"scenario": name, **updates, "seed": seed}
    return tasks, parameters
