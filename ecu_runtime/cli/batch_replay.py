# A command's module: what only run() needs is imported there, as for ecu_runtime/cli/*_cmd.py.
# ruff: noqa: PLC0415
"""`ecu-runtime batch replay`: a new calibration replayed over every recorded rig log, against the
logged live ECU and a baseline calibration, as a CI gate.

Each log is one task (`batch.replay_task.replay_row`, what `ecu-runtime replay` runs); a log that
cannot be read or replayed is a row with its error, never the end of the batch. The rows beyond
the tolerances (`batch.tolerances`), error rows included, are listed one a line and make the exit
status 1; 0 when every log is within them; 2 for bad input (no logs, a bad calibration or
tolerance), before any task runs.
"""

from __future__ import annotations

import argparse
import csv
import glob
import io
import json
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ecu_runtime.replay.live_inputs import LiveInputs

if TYPE_CHECKING:
    from ecu_runtime.batch.tolerances import Exceedance, Tolerance

FUNCTION = "ecu_runtime.batch.replay_task:replay_row"
EXIT_BEYOND_TOLERANCES = 1
TABLE_COLUMNS = (
    ("live eq %", "live_commands_equal_pct", "{:.2f}"),
    ("live |Δα̂|", "live_alpha_hat_max_abs_diff", "{:.4f}"),
    ("eq %", "diff_commands_equal_pct", "{:.2f}"),
    ("|Δα̂| max", "diff_alpha_hat_max_abs_diff", "{:.4f}"),
    ("|Δα̂| mean", "diff_alpha_hat_mean_abs_diff", "{:.4f}"),
    ("|Δpulse| max ms", "diff_pulse_max_abs_diff_ms", "{:.3f}"),
    ("|Δpulse| mean ms", "diff_pulse_mean_abs_diff_ms", "{:.3f}"),
    ("LIMP +s", "diff_limp_increase_s", "{:+.3f}"),
    ("first mode diff", "diff_first_mode_difference_s", "{:.3f} s"),
)
"""The printed table's columns: header, row column, format. The live columns are of the replay
standing for the rig (the baseline's, else the new one's)."""


def register(sub: argparse._SubParsersAction) -> None:
    """`replay` under the `batch` command's subcommands (`cli.batch_cmd`, whose cluster options it shares)."""
    from ecu_runtime.cli.batch_cmd import add_cluster_arguments

    parser = sub.add_parser(
        "replay",
        help="a new calibration replayed over rig logs, against the live ECU and a baseline (a CI gate)",
        description="Replay each log under --calibration as `ecu-runtime replay` does and, with"
        " --baseline-calibration, under the baseline too; compare each with the logged live ECU and"
        " the baseline's replay. Writes results.parquet, results.csv and summary.json into --out and"
        " prints a table. Exit status 1 when a log is beyond a tolerance or cannot be replayed (each"
        " listed), 0 when all are within them, 2 on bad input.",
    )
    parser.add_argument(
        "logs",
        nargs="+",
        metavar="LOG|DIR|GLOB",
        help="log files, directories (the files in them of a format `replay` reads: .log, .asc, .blf,"
        " .csv, .trc, .mf4, each also .gz) or glob patterns (quoted; ** recurses)",
    )
    parser.add_argument(
        "--calibration", required=True, type=Path, metavar="NEW", help="the new calibration (TOML)"
    )
    parser.add_argument(
        "--baseline-calibration",
        type=Path,
        metavar="OLD",
        help="the calibration to compare with (the one the logs were recorded with)",
    )
    parser.add_argument(
        "--tolerance",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="override a tolerance (repeatable); docs/batch.md lists them",
    )
    parser.add_argument(
        "--live-inputs",
        choices=[m.value for m in LiveInputs],
        default=LiveInputs.AUTO.value,
        help="how the logged live ECU took its inputs, as for `replay` (default %(default)s)",
    )
    parser.add_argument(
        "--input-guard-ms",
        type=float,
        metavar="MS",
        help="with latched: the live ECU's --input-guard-ms (default: replay's, 2)",
    )
    parser.add_argument(
        "--send-logs",
        action="store_true",
        help="send each log's bytes with its task (workers that do not share this machine's files)",
    )
    add_cluster_arguments(parser)
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from ecu_runtime.batch.engine import Task, run_batch
    from ecu_runtime.batch.replay_task import replay_args
    from ecu_runtime.batch.tolerances import exceedances, with_overrides
    from ecu_runtime.calibration import load_calibration
    from ecu_runtime.runtime.input_latch import DEFAULT_GUARD_S

    tolerances = with_overrides(args.tolerance)
    logs = find_logs(args.logs)
    new = load_calibration(args.calibration)
    baseline = None if args.baseline_calibration is None else load_calibration(args.baseline_calibration)
    guard_s = DEFAULT_GUARD_S if args.input_guard_ms is None else args.input_guard_ms / 1e3
    tasks = [
        Task(str(log), FUNCTION, replay_args(log, new, baseline, args.live_inputs, guard_s, args.send_logs))
        for log in logs
    ]
    rows = [
        {**row, "log": row["key"]}
        for row in run_batch(tasks, args.out, args.scheduler, args.workers, args.resume)
    ]
    beyond = [e for row in rows for e in exceedances(row, tolerances)]
    write_results(rows, args.out)
    summary = batch_summary(args, rows, tolerances, beyond)
    _write_text(args.out / "summary.json", json.dumps(summary, indent=2))
    print(results_table(rows, tolerances))
    for name in ("results.parquet", "results.csv", "summary.json"):
        print(f"wrote {args.out / name}")
    if beyond:
        print(f"beyond tolerances ({summary['logs_beyond_tolerances']} of {len(rows)} logs):")
        for exceedance in beyond:
            print(f"  {exceedance.describe()}")
        return EXIT_BEYOND_TOLERANCES
    print(f"all {len(rows)} logs within tolerances")
    return 0


def find_logs(arguments: Sequence[str]) -> list[Path]:
    """The logs the arguments name, in order, each once; ValueError in one line for an argument
    that names none (a missing file, a directory without logs, a pattern matching nothing). A
    directory gives its files of the formats `replay` reads (`log_file.FORMAT_NAMES`, each also
    .gz), not those of its subdirectories (a ** pattern reaches those)."""
    from ecu_runtime.replay.log_file import FORMAT_NAMES

    patterns = [f"*{suffix}{gz}" for suffix in FORMAT_NAMES for gz in ("", ".gz")]
    found: dict[Path, None] = {}
    for text in arguments:
        path = Path(text)
        if glob.has_magic(text):
            matches = [Path(p) for p in sorted(glob.glob(text, recursive=True)) if Path(p).is_file()]
            where = f"no file matches {text}"
        elif path.is_dir():
            matches = sorted({p for pattern in patterns for p in path.glob(pattern) if p.is_file()})
            where = f"{path}: no log in it (no {', '.join(FORMAT_NAMES)} file, nor one of them .gz)"
        elif path.is_file():
            matches, where = [path], ""
        else:
            raise ValueError(f"no such log file or directory: {path}")
        if not matches:
            raise ValueError(where)
        found.update(dict.fromkeys(matches))
    return list(found)


def write_results(rows: Sequence[dict[str, Any]], out: Path) -> None:
    """results.parquet and results.csv, one row per log, every column any row has (lists, such as
    the mode runs, as JSON text), each written whole under a temporary name and renamed."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    columns = list(dict.fromkeys(name for row in rows for name in row))
    flat = [{name: _cell(row.get(name)) for name in columns} for row in rows]
    partial = out / ".partial-results.parquet"
    pq.write_table(pa.table({name: [row[name] for row in flat] for name in columns}), partial)
    partial.replace(out / "results.parquet")
    text = io.StringIO()
    writer = csv.DictWriter(text, columns, lineterminator="\n")
    writer.writeheader()
    writer.writerows(flat)
    _write_text(out / "results.csv", text.getvalue())


def batch_summary(
    args: argparse.Namespace,
    rows: Sequence[dict[str, Any]],
    tolerances: Sequence[Tolerance],
    beyond: Sequence[Exceedance],
) -> dict[str, Any]:
    return {
        "calibration": str(args.calibration),
        "baseline_calibration": None if args.baseline_calibration is None else str(args.baseline_calibration),
        "logs": len(rows),
        "errors": sum(row["error"] is not None for row in rows),
        "logs_beyond_tolerances": len({e.log for e in beyond}),
        "passed": not beyond,
        "tolerances": [
            {
                "name": t.name,
                "limit": t.limit,
                "bound": t.bound,
                "columns": list(t.columns),
                "reason": t.reason,
            }
            for t in tolerances
        ],
        "beyond_tolerances": [
            {"log": e.log, "tolerance": e.tolerance, "value": e.value, "limit": e.limit} for e in beyond
        ],
    }


def results_table(rows: Sequence[dict[str, Any]], tolerances: Sequence[Tolerance]) -> str:
    """One line per log: the figures against the live ECU and the baseline, and its verdict."""
    from ecu_runtime.batch.tolerances import exceedances

    shown = [(h, c, f) for h, c, f in TABLE_COLUMNS if any(_value(row, c) is not None for row in rows)]
    header = ["log", *(h for h, _, _ in shown), "verdict"]
    lines = []
    for row in rows:
        found = exceedances(row, tolerances)
        verdict = "ok" if not found else ", ".join(e.tolerance for e in found)
        cells = [_format(_value(row, c), f) for _, c, f in shown]
        lines.append([row["log"], *cells, verdict if row["error"] is None else "error"])
    widths = [max(len(line[i]) for line in [header, *lines]) for i in range(len(header))]
    return "\n".join(
        "  ".join(cell.ljust(w) for cell, w in zip(line, widths, strict=True)).rstrip()
        for line in [header, *lines]
    )


def _value(row: dict[str, Any], column: str) -> Any:
    """A row's figure; the live ones of the replay standing for the rig (as the tolerances judge)."""
    if column.startswith("live_"):
        return row.get(f"baseline_{column}", row.get(f"new_{column}"))
    return row.get(column)


def _format(value: Any, fmt: str) -> str:
    return "-" if value is None else fmt.format(value)


def _cell(value: Any) -> Any:
    return json.dumps(value) if isinstance(value, list | dict) else value


def _write_text(path: Path, text: str) -> None:
    from ecu_runtime.batch.engine import write_atomically

    write_atomically(path, text)
