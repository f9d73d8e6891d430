"""`ecu-runtime sim`: the closed loop on the embedded virtual engine, in simulated time."""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import json
import math
import re
import tomllib
from pathlib import Path
from typing import TYPE_CHECKING

from ecu_runtime.cli.overrides import add_override_arguments, apply_overrides
from ecu_runtime.console.commands import add_command_parser
from ecu_runtime.console.output import emit, to_jsonable
from ecu_runtime.console.outputs import add_output_dir_arguments, output_dir
from ecu_runtime.simulation.transports import TRANSPORTS

if TYPE_CHECKING:
    import hil_sim
    from ecu_runtime.calibration.knock_section import KnockSection
    from ecu_runtime.console.outputs import OutputDir
    from ecu_runtime.simulation.knock_matrix import MatrixResult
    from ecu_runtime.simulation.lockstep import SimulationResult
    from ecu_runtime.simulation.plots import Window

CALIBRATIONS = Path(__file__).resolve().parents[2] / "calibrations"
DEFAULT_CALIBRATION = CALIBRATIONS / "lean_burn_e85.toml"
DEFAULT_DIESEL_CALIBRATION = CALIBRATIONS / "diesel_biodiesel.toml"
DEFAULT_SCENARIO = "fuel-switch-step"
OUTPUTS = ("metrics.json", "afr.png", "knock.png", "knock-matrix.png", "trace.mf4")
SENTENCE_END = re.compile(r"\.\s+(?=[A-Z])")
"""A full stop before a capital: `Fig. 3-6` does not end a sentence."""


def shipped_scenarios() -> dict[str, str]:
    """The scenarios hil_sim ships (its package's `scenarios/*.toml`), each with the first
    sentence of its description. Read as TOML without importing hil_sim: its engine (scipy) took
    0.6 s to import, too long for a --help."""
    spec = importlib.util.find_spec("hil_sim")
    locations = (
        [] if spec is None or spec.submodule_search_locations is None else spec.submodule_search_locations
    )
    files = sorted(p for location in locations for p in (Path(location) / "scenarios").glob("*.toml"))
    return {
        p.stem: SENTENCE_END.split(tomllib.loads(p.read_text(encoding="utf-8")).get("description", ""))[0]
        .strip()
        .rstrip(".")
        for p in files
    }


def scenario_help() -> str:
    listed = "\n".join(f"- {name}: {text}" for name, text in shipped_scenarios().items())
    text = f"hil_sim scenario: a file, or one shipped (default {DEFAULT_SCENARIO}):\n{listed}"
    return text.replace("%", "%%")  # argparse formats help with %


def register(sub: argparse._SubParsersAction) -> None:
    parser = add_command_parser(sub, "sim")
    parser.add_argument("--scenario", default=DEFAULT_SCENARIO, metavar="NAME|FILE", help=scenario_help())
    parser.add_argument(
        "--calibration",
        help=f"calibration TOML file (default: {DEFAULT_CALIBRATION.name}, or "
        f"{DEFAULT_DIESEL_CALIBRATION.name} for a scenario with a [diesel] engine)",
    )
    add_override_arguments(parser)
    parser.add_argument("--seed", type=int, help="override the scenario's random seed")
    add_output_dir_arguments(parser, "plots and metrics.json")
    parser.add_argument(
        "--transport",
        choices=TRANSPORTS,
        default="lockstep",
        help="in-process bus: lockstep (single-threaded, fast) or python-can's virtual (same numbers)",
    )
    parser.add_argument("--json", action="store_true", help="metrics as one JSON object on stdout")
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    import hil_sim
    from ecu_runtime.calibration import load_calibration
    from ecu_runtime.simulation.knock_matrix import run_matrix
    from ecu_runtime.simulation.lockstep import run_scenario

    if args.out is not None:
        import ecu_runtime.simulation.mdf_trace  # the [mdf] extra: missing, say so before the run
        import ecu_runtime.simulation.plots  # noqa: F401 - the [sim] extra: missing, say so before the run

    scenario = hil_sim.load_scenario(args.scenario)
    if args.seed is not None:
        scenario = scenario.model_copy(update={"seed": args.seed})
    calibration = Path(args.calibration or default_calibration(scenario))
    cal = apply_overrides(load_calibration(calibration), args)
    inputs = [p for p in (calibration, Path(args.scenario)) if p.is_file()]
    with output_dir(args.out, "sim", OUTPUTS, inputs, args.force) as out:
        if scenario.matrix is not None:
            summary = matrix_summary(run_matrix(cal, scenario))
            render = matrix_table
            plotted = [] if out is None else _plot_matrix(summary, out)
        else:
            result = run_scenario(cal, scenario, transport=args.transport, frames=out is not None)
            summary, render = summary_of(result), as_table
            plotted = [] if out is None else _plot(result, scenario, cal.knock, summary, out)
            if out is not None:
                _write_trace(result, out)
        if out is not None:
            summary["outputs"] = {"plots": [str(out.final(name)) for name in plotted]}
            if scenario.matrix is None:
                summary["outputs"]["trace"] = str(out.final("trace.mf4"))
            out.path("metrics.json").write_text(json.dumps(to_jsonable(summary), indent=2))
    return emit(summary, args.json, render, written=[] if out is None else out.committed)


def default_calibration(scenario: hil_sim.Scenario) -> Path:
    """The shipped calibration of the scenario's engine: the diesel one for a [diesel] engine."""
    return DEFAULT_DIESEL_CALIBRATION if scenario.diesel is not None else DEFAULT_CALIBRATION


def _write_trace(result: SimulationResult, out: OutputDir) -> None:
    from ecu_runtime.simulation.mdf_trace import write_trace_mdf

    trace, frames = result.trace, result.frames
    write_trace_mdf(
        out.path("trace.mf4"), trace, result.scheme, frames=frames, knock=result.knock, sent=frames
    )


def fault_windows(scenario: hil_sim.Scenario) -> list[Window]:
    """The scenario's injected faults, to shade on the figure, each named by its kind."""
    from ecu_runtime.simulation.plots import Window

    return [Window(fault.start_s, fault.end_s, fault.kind) for fault in scenario.faults]


def settled_at(summary: dict) -> float | None:
    """When α̂ settled for good, on the run's clock: the fuel switch plus the settle time."""
    switch, settle = summary["fuel_switch_s"], summary["alpha_settle_time_s"]
    return None if switch is None or settle is None else switch + settle


def _plot(
    result: SimulationResult,
    scenario: hil_sim.Scenario,
    knock: KnockSection | None,
    summary: dict,
    out: OutputDir,
) -> list[str]:
    """Draw the run's figures into `out`; returns their names."""
    from ecu_runtime.simulation.plots import plot_run

    title = f"{result.scenario}, {result.scheme} scheme"
    plot_run(result.trace, title, out.path("afr.png"), fault_windows(scenario), settled_at(summary))
    if result.knock is None or knock is None:
        return ["afr.png"]
    _plot_knock(result, knock, out.path("knock.png"))
    return ["afr.png", "knock.png"]


def _plot_matrix(summary: dict, out: OutputDir) -> list[str]:
    from ecu_runtime.simulation.plots import plot_knock_matrix

    plot_knock_matrix(summary["rows"], summary["scenario"], out.path("knock-matrix.png"))
    return ["knock-matrix.png"]


def _plot_knock(result: SimulationResult, knock: KnockSection, path: Path) -> None:
    from ecu_runtime.simulation.plots import plot_knock

    example = result.knock_examples[-1] if result.knock_examples else None
    rule = knock.mfb75_method == "rule" and isinstance(knock.threshold, float)
    threshold = knock.threshold if rule else math.nan  # no single line to draw otherwise
    plot_knock(result.knock, example, threshold, result.scenario, path)


def summary_of(result: SimulationResult) -> dict:
    from ecu_runtime.simulation.knock_record import knock_stats

    return {
        "scenario": result.scenario,
        "scheme": result.scheme,
        "transport": result.transport,
        "simulated_s": result.duration_s,
        "wall_time_s": result.wall_time_s,
        **result.metrics.as_dict(),
        "timing": dataclasses.asdict(result.timing),
        "task_faults": result.task_faults,
        "rx": result.rx_counters,
        **({} if result.knock is None else {"knock": knock_stats(result.knock).as_dict()}),
    }


def as_table(summary: dict) -> str:
    """The metrics, each time saying what it is measured from (the run's start or the switch)."""
    rows = [
        ("scenario", summary["scenario"]),
        ("scheme", summary["scheme"]),
        ("simulated time", f"{summary['simulated_s']:.1f} s in {summary['wall_time_s']:.2f} s wall"),
        ("sim speed", f"{summary['sim_speed_x']:.0f}x real time"),
        ("fuel switch at", _opt(summary["fuel_switch_s"], "{:.2f} s from the start", "no fuel switch")),
        ("alpha first within 2 %", _after_switch(summary, "alpha_reach_time_s")),
        ("alpha settled within 2 %", _after_switch(summary, "alpha_settle_time_s")),
        ("alpha error MAD", _opt(summary["alpha_error_mad"], "{:.4f}", "-")),
        ("alpha bias (last 20 %)", f"{summary['alpha_bias_pct']:+.2f} %"),
        ("alpha deviation after settle", _opt(summary["alpha_deviation_after_settle_pct"], "{:.2f} %", "-")),
        ("lambda MAD", _opt(summary["lambda_mad"], "{:.4f}", "-")),
        ("lambda MAD in regeneration", _opt(summary["lambda_mad_regen"], "{:.4f}", "no regeneration")),
        ("regenerations", str(summary["regenerations"])),
        ("time in LIMP", f"{summary['limp_time_s']:.2f} s in all"),
        ("deadline misses", str(summary["deadline_misses"])),
        ("task faults", str(summary["task_faults"])),
        *_knock_rows(summary.get("knock")),
    ]
    width = max(len(name) for name, _ in rows)
    return "\n".join(f"{name:<{width}}  {value}" for name, value in rows)


def _after_switch(summary: dict, key: str) -> str:
    """A time measured from the fuel switch, and where that falls on the run's clock."""
    switch = summary["fuel_switch_s"]
    if switch is None:
        return "-"
    after = summary[key]
    return "never" if after is None else f"{after:.2f} s after the fuel switch (at {switch + after:.2f} s)"


def _knock_rows(knock: dict | None) -> list[tuple[str, str]]:
    """A diesel run's knock results over all its cycles (the JSON's `knock`)."""
    if knock is None:
        return []
    return [
        (
            "knock cycles",
            f"{knock['cycles']} ({knock['valid_cycles']} valid, MFB75 found in {knock['detected_cycles']})",
        ),
        (
            "MFB75 mean, true / knock",
            f"{knock['mfb75_true_mean_deg']:.2f}° / {knock['mfb75_estimate_mean_deg']:.2f}° ATDC",
        ),
        ("MFB75 MAD", f"{knock['mfb75_mad_deg']:.2f}°"),
        ("KnockInt mean", f"{knock['knock_int_mean']:.2f} V·° (TDC..TDC+20°)"),
    ]


def _opt(value: float | None, fmt: str, missing: str) -> str:
    return missing if value is None else fmt.format(value)


def matrix_summary(matrix: MatrixResult) -> dict:
    return {
        "scenario": matrix.scenario,
        "wall_time_s": matrix.wall_time_s,
        "mfb75_mad_deg_max": matrix.mfb75_mad_deg_max,
        "mfb75_mad_deg_mean": matrix.mfb75_mad_deg_mean,
        "blend_accuracy": matrix.blend_accuracy,
        "mfb75_detection_rate": matrix.detection_rate,
        "rows": [row.as_dict() for row in matrix.rows],
    }


def matrix_table(summary: dict) -> str:
    """Table 4-2 (MFB75 per test) and Table 4-3 (mean KnockInt per blend and setting)."""
    lines = ["Table 4-2 style: MFB75 over each test window (true = from the pressure, estimate = knock)"]
    lines.append(
        f"{'fuel':<5} {'rpm':>5} {'pilot':>9} {'main':>8} {'true':>6} {'est':>6} {'MAD':>5} {'det':>5}"
        f" {'blend':>6}"
    )
    settings: dict[tuple, dict[str, float]] = {}
    for r in summary["rows"]:
        pilot = (
            "0/0"
            if r["pilot_timing_deg_btdc"] is None
            else f"{r['pilot_timing_deg_btdc']:g}/{r['pilot_pulse_ms']:g}"
        )
        main = f"{r['main_timing_deg_btdc']:g}/{r['main_pulse_ms']:g}"
        lines.append(
            f"{r['fuel']:<5} {r['speed_rpm']:>5.0f} {pilot:>9} {main:>8} {r['mfb75_true_mean_deg']:>6.1f}"
            f" {r['mfb75_estimate_mean_deg']:>6.1f} {r['mfb75_mad_deg']:>5.2f}"
            f" {r['detected_cycles']:>2}/{r['cycles']:<2} {r['blend_class'] or '-':>6}"
        )
        settings.setdefault((r["speed_rpm"], pilot, main), {})[r["fuel"]] = r["knock_int_mean"]
    lines += ["", "Table 4-3 style: mean KnockInt (TDC..TDC+20°) over each test window"]
    fuels = sorted({r["fuel"] for r in summary["rows"]}, key=lambda f: float(f[1:]))
    lines.append(f"{'rpm':>5} {'pilot':>9} {'main':>8} " + " ".join(f"{f:>6}" for f in fuels))
    for (rpm, pilot, main), by_fuel in settings.items():
        lines.append(
            f"{rpm:>5.0f} {pilot:>9} {main:>8} "
            + " ".join(f"{by_fuel.get(f, math.nan):>6.1f}" for f in fuels)
        )
    lines += [
        "",
        f"MFB75 MAD: worst {summary['mfb75_mad_deg_max']:.2f}°, mean {summary['mfb75_mad_deg_mean']:.2f}°"
        " (NaN: a test without any estimate);"
        f" detection {100 * summary['mfb75_detection_rate']:.0f} % of cycles",
        f"blend accuracy: {100 * summary['blend_accuracy']:.0f} % of the 40-cycle windows",
    ]
    return "\n".join(lines)
