"""`ecu-runtime batch`: many runs at once on a Dask cluster (`sim` here, `replay` in
`batch_replay`), each run's row kept as it arrives so that the same command again resumes."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ecu_runtime.cli import batch_replay
from ecu_runtime.cli.sim_cmd import DEFAULT_SCENARIO, scenario_help
from ecu_runtime.console.commands import add_command_parser
from ecu_runtime.control.adaptation import Scheme

if TYPE_CHECKING:
    from collections.abc import Sequence

    from ecu_runtime.batch.grid import Sweep

DEFAULT_PLOT_METRIC = "alpha_settle_time_s"
SCHEME = "adaptation.scheme"


def register(sub: argparse._SubParsersAction) -> None:
    parser = add_command_parser(sub, "batch")
    commands = parser.add_subparsers(dest="batch_command", required=True, metavar="SUBCOMMAND")
    _register_sim(commands)
    batch_replay.register(commands)


def add_cluster_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--out", type=Path, required=True, help="the batch's directory: rows, results, summary"
    )
    parser.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="an existing Dask cluster's scheduler, e.g. tcp://10.0.0.5:8786 (default: a cluster on "
        "this machine, one single-threaded worker process per core)",
    )
    parser.add_argument("--workers", type=int, metavar="N", help="worker processes of the embedded cluster")
    parser.add_argument(
        "--resume",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="skip the runs already done in --out (default); errored ones run again",
    )


def _register_sim(commands: argparse._SubParsersAction) -> None:
    parser = commands.add_parser(
        "sim",
        help="sim over a grid of scenarios, calibration values and seeds",
        description="Run `ecu-runtime sim` once per combination of --scenario, --scheme, the --set "
        "values and --seeds. Writes rows.jsonl (as the runs arrive), results.parquet, results.csv, "
        "summary.json and a plot into --out, and prints per parameter set the median, p5, p95 and "
        "worst of each metric and how many runs met each target of docs/simulation.md.",
    )
    parser.add_argument(
        "--scenario", nargs="+", default=[DEFAULT_SCENARIO], metavar="NAME|FILE", help=scenario_help()
    )
    parser.add_argument(
        "--scheme", nargs="+", choices=[s.value for s in Scheme], help="adaptation.scheme values"
    )
    parser.add_argument(
        "--calibration", help="calibration TOML file (default: the one `sim` takes for the scenario)"
    )
    parser.add_argument("--seeds", required=True, metavar="LIST", help="seeds and ranges, e.g. 1-200,250")
    parser.add_argument(
        "--set",
        dest="sweeps",
        action="append",
        default=[],
        metavar="PATH=V1,V2,...",
        help="sweep a calibration parameter over these values (repeatable: every combination)",
    )
    add_cluster_arguments(parser)
    parser.add_argument(
        "--plot-metric",
        default=DEFAULT_PLOT_METRIC,
        metavar="NAME",
        help=f"the metric plotted against the first --set path, or the seed (default {DEFAULT_PLOT_METRIC})",
    )
    parser.set_defaults(run=run_sim)


def sweeps_of(args: argparse.Namespace) -> list[Sweep]:
    from ecu_runtime.batch.grid import Sweep, parse_sweep

    sweeps = [parse_sweep(text) for text in args.sweeps]
    if args.scheme:
        if any(sweep.path == SCHEME for sweep in sweeps):
            raise ValueError(f"--scheme and --set {SCHEME}: give the schemes once")
        sweeps.insert(0, Sweep(SCHEME, tuple(args.scheme)))
    return sweeps


def run_sim(args: argparse.Namespace) -> int:
    import distributed  # noqa: F401 - the [batch] extra: missing, say so before anything else
    import pyarrow  # noqa: F401

    import ecu_runtime.simulation.plots  # noqa: F401 - the [sim] extra (matplotlib), before the runs
    from ecu_runtime.batch.engine import run_batch, write_atomically
    from ecu_runtime.batch.grid import parse_seeds
    from ecu_runtime.batch.sim_task import sim_tasks
    from ecu_runtime.batch.summary import as_table, summarize

    sweeps = sweeps_of(args)
    calibration = None if args.calibration is None else Path(args.calibration)
    tasks, parameters = sim_tasks(args.scenario, calibration, sweeps, parse_seeds(args.seeds))
    try:
        rows = run_batch(tasks, args.out, args.scheduler, args.workers, args.resume)
    except KeyboardInterrupt:
        print(f"interrupted: the finished runs are in {args.out}; the same command resumes")
        return 130
    results = [{**parameters[row["key"]], **_without(row, parameters[row["key"]])} for row in rows]
    grouping = ["scenario", *(sweep.path for sweep in sweeps)]
    summary = summarize(results, grouping)
    batch_replay.write_results(results, args.out)
    document = {"runs": len(results), "errors": sum(r["error"] is not None for r in results), "sets": summary}
    write_atomically(args.out / "summary.json", json.dumps(document, indent=2))
    plot = plot_metric(results, args.plot_metric, grouping, args.out)
    print(as_table(summary))
    for name in ("results.parquet", "results.csv", "summary.json", plot.name):
        print(f"wrote {args.out / name}")
    return 0


def _without(row: dict[str, Any], parameters: dict[str, Any]) -> dict[str, Any]:
    """The run's columns but those the parameters name (`scenario` stays as given on the line)."""
    return {name: value for name, value in row.items() if name not in parameters}


def plot_metric(rows: Sequence[dict[str, Any]], metric: str, grouping: Sequence[str], out: Path) -> Path:
    """`metric` of every run against the first swept parameter (or the seed), a median line per
    combination of the others; a run that never got there (None) is left out and counted."""
    from matplotlib.figure import Figure

    from ecu_runtime.batch.summary import percentile

    if not any(isinstance(row.get(metric), int | float) for row in rows):
        known = sorted({k for row in rows for k, v in row.items() if isinstance(v, int | float)})
        raise ValueError(f"--plot-metric {metric}: no run reports it; numeric columns: {', '.join(known)}")
    x_name = grouping[1] if len(grouping) > 1 else "seed"
    series_names = [name for name in grouping if name != x_name]
    xs = list(dict.fromkeys(json.dumps(row[x_name]) for row in rows))
    figure = Figure(figsize=(8, 4.5))
    axes = figure.subplots()
    series: dict[str, list[dict[str, Any]]] = {}
    for row in rows:
        series.setdefault(" ".join(f"{n}={row[n]}" for n in series_names), []).append(row)
    for label, runs in series.items():
        by_x: dict[int, list[float]] = {}
        for row in runs:
            if isinstance(row.get(metric), int | float):
                by_x.setdefault(xs.index(json.dumps(row[x_name])), []).append(row[metric])
        missing = len(runs) - sum(len(v) for v in by_x.values())
        points = axes.plot(
            [x for x, values in by_x.items() for _ in values],
            [v for values in by_x.values() for v in values],
            "o",
            alpha=0.4,
        )[0]
        medians = sorted((x, percentile(values, 50)) for x, values in by_x.items())
        suffix = f" ({missing} runs without a value)" if missing else ""
        if medians:
            line = zip(*medians, strict=True)
            axes.plot(*line, "-", color=points.get_color(), label=f"{label} median{suffix}")
    axes.set_xticks(range(len(xs)), [x.strip('"') for x in xs], rotation=30 if len(xs) > 8 else 0)
    axes.set_xlabel(x_name)
    axes.set_ylabel(metric)
    axes.set_title(f"{metric} against {x_name}, every run and the median")
    axes.legend(fontsize="small")
    figure.tight_layout()
    path = out / f"{metric}-vs-{x_name}.png"
    partial = out / f".partial-{path.name}"
    figure.savefig(partial, format="png", dpi=100)
    partial.replace(path)
    return path
