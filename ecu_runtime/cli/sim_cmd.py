"""`ecu-runtime sim`: the closed loop on the embedded virtual engine, in simulated time."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from ecu_runtime.calibration import load_calibration, parse_assignment, with_updates
from ecu_runtime.cli.output import emit, to_jsonable
from ecu_runtime.control.adaptation import Scheme
from ecu_runtime.simulation.lockstep import TRANSPORTS, SimulationResult, run_scenario
from ecu_runtime.simulation.plots import plot_run

DEFAULT_CALIBRATION = Path(__file__).resolve().parents[2] / "calibrations" / "lean_burn_e85.toml"


def register(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser("sim", help="closed loop on the virtual engine over the virtual bus")
    parser.add_argument("--scenario", default="fuel-switch-step", help="hil_sim scenario name or file")
    parser.add_argument("--scheme", choices=[s.value for s in Scheme], help="override adaptation.scheme")
    parser.add_argument("--calibration", default=str(DEFAULT_CALIBRATION), help="calibration TOML file")
    parser.add_argument(
        "--set",
        dest="updates",
        action="append",
        default=[],
        metavar="PATH=VALUE",
        help="override one calibration parameter (repeatable), e.g. adaptation.gain_regular=0.0025",
    )
    parser.add_argument("--seed", type=int, help="override the scenario's random seed")
    parser.add_argument("--out", type=Path, help="write plots and metrics.json to this directory")
    parser.add_argument(
        "--transport",
        choices=TRANSPORTS,
        default="lockstep",
        help="in-process bus: lockstep (single-threaded, fast) or python-can's virtual (same numbers)",
    )
    parser.add_argument("--json", action="store_true", help="metrics as one JSON object on stdout")
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    cal = load_calibration(args.calibration)
    updates = dict(parse_assignment(text) for text in args.updates)
    if args.scheme:
        updates["adaptation.scheme"] = args.scheme
    if updates:
        cal = with_updates(cal, updates)
    result = run_scenario(cal, args.scenario, seed=args.seed, transport=args.transport)
    summary = summary_of(result)
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "metrics.json").write_text(json.dumps(to_jsonable(summary), indent=2))
        plot_run(result.trace, f"{result.scenario}, {result.scheme} scheme", args.out)
    return emit(summary, args.json, as_table)


def summary_of(result: SimulationResult) -> dict:
    return {
        "scenario": result.scenario,
        "scheme": result.scheme,
        "transport": result.transport,
        "simulated_s": result.duration_s,
        "wall_time_s": result.wall_time_s,
        **result.metrics.as_dict(),
        "timing": vars(result.timing),
        "task_faults": result.task_faults,
        "rx": result.rx_counters,
    }


def as_table(summary: dict) -> str:
    rows = [
        ("scenario", summary["scenario"]),
        ("scheme", summary["scheme"]),
        ("simulated time", f"{summary['simulated_s']:.1f} s in {summary['wall_time_s']:.2f} s wall"),
        ("sim speed", f"{summary['sim_speed_x']:.0f}x real time"),
        ("fuel switch at", _opt(summary["fuel_switch_s"], "{:.2f} s", "no fuel switch")),
        ("alpha first within 2 %", _after_switch(summary, "alpha_reach_time_s")),
        ("alpha settle time (2 %)", _after_switch(summary, "alpha_settle_time_s")),
        ("alpha error MAD", f"{summary['alpha_error_mad']:.4f}"),
        ("alpha bias (last 20 %)", f"{summary['alpha_bias_pct']:+.2f} %"),
        ("alpha deviation after settle", _opt(summary["alpha_deviation_after_settle_pct"], "{:.2f} %", "-")),
        ("lambda MAD", f"{summary['lambda_mad']:.4f}"),
        ("lambda MAD in regeneration", _opt(summary["lambda_mad_regen"], "{:.4f}", "no regeneration")),
        ("regenerations", str(summary["regenerations"])),
        ("time in LIMP", f"{summary['limp_time_s']:.2f} s"),
        ("deadline misses", str(summary["deadline_misses"])),
        ("task faults", str(summary["task_faults"])),
    ]
    width = max(len(name) for name, _ in rows)
    return "\n".join(f"{name:<{width}}  {value}" for name, value in rows)


def _after_switch(summary: dict, key: str) -> str:
    if summary["fuel_switch_s"] is None:
        return "-"
    return _opt(summary[key], "{:.2f} s", "never")


def _opt(value: float | None, fmt: str, missing: str) -> str:
    return missing if value is None else fmt.format(value)
