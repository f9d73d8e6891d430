"""Per parameter set (all runs of one combination, over the seeds): median, p5, p95 and worst
of each metric, and how many runs met each target: what a sweep is read by."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

from ecu_runtime.batch.engine import RESERVED
from ecu_runtime.batch.targets import TARGETS

TABLE_METRICS = (
    "alpha_reach_time_s",
    "alpha_settle_time_s",
    "alpha_error_mad",
    "alpha_bias_pct",
    "alpha_deviation_after_settle_pct",
    "lambda_mad",
    "lambda_mad_regen",
    "regenerations",
    "limp_time_s",
    "deadline_misses",
    "task_faults",
    "sim_speed_x",
)
"""The metrics the printed table shows (those of `sim`'s table); summary.json has every one."""
LOWER_IS_WORSE = frozenset({"sim_speed_x"})
MAGNITUDE_IS_WORSE = frozenset({"alpha_bias_pct"})
NONE_IS_NEVER = frozenset({"alpha_reach_time_s", "alpha_settle_time_s"})
"""Times a run reports as None when α̂ never got there: its worst is then "never" (None)."""


def percentile(values: Sequence[float], q: float) -> float:
    """The q-th percentile, linear between the closest ranks (numpy's default)."""
    ordered = sorted(values)
    rank = (len(ordered) - 1) * q / 100
    low, high = math.floor(rank), math.ceil(rank)
    return ordered[low] + (ordered[high] - ordered[low]) * (rank - low)


def worst(metric: str, values: Sequence[float], missing: int) -> float | None:
    if metric in NONE_IS_NEVER and missing:
        return None
    if not values:
        return None
    if metric in MAGNITUDE_IS_WORSE:
        return max(values, key=abs)
    return min(values) if metric in LOWER_IS_WORSE else max(values)


def metric_names(rows: Sequence[Mapping[str, Any]], parameters: Sequence[str]) -> list[str]:
    """The numeric columns of the rows, in the order they first appear."""
    skip = {*RESERVED, *parameters}
    names: dict[str, None] = {}
    for row in rows:
        for name, value in row.items():
            if name not in skip and (value is None or _number(value)):
                names.setdefault(name)
    return [name for name in names if any(_number(row.get(name)) for row in rows)]


def _number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def metric_stats(metric: str, runs: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Over the runs without error: `runs` with a value, `missing` (None: never got there)."""
    good = [row for row in runs if row["error"] is None]
    values = [row[metric] for row in good if _number(row.get(metric))]
    missing = len(good) - len(values)
    stats = {
        name: percentile(values, q) if values else None
        for name, q in (("median", 50), ("p5", 5), ("p95", 95))
    }
    return {**stats, "worst": worst(metric, values, missing), "runs": len(values), "missing": missing}


def summarize(rows: Sequence[Mapping[str, Any]], grouping: Sequence[str]) -> list[dict[str, Any]]:
    """One entry per distinct value of the `grouping` columns (the swept parameters), in the
    order of the rows: its runs, errors, statistics per metric and targets met."""
    groups: dict[tuple[str, ...], list[Mapping[str, Any]]] = {}
    for row in rows:
        groups.setdefault(tuple(repr(row[name]) for name in grouping), []).append(row)
    metrics = metric_names(rows, [*grouping, "seed"])
    return [
        {
            "parameters": {name: runs[0][name] for name in grouping},
            "runs": len(runs),
            "errors": sum(row["error"] is not None for row in runs),
            "seeds": [row["seed"] for row in runs if "seed" in row],
            "metrics": {metric: metric_stats(metric, runs) for metric in metrics},
            "targets": [_targets_met(target, runs) for target in TARGETS],
        }
        for runs in groups.values()
    ]


def _targets_met(target: Any, runs: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    verdicts = [target.met(row) for row in runs]
    applicable = [v for v in verdicts if v is not None]
    return {"target": target.text(), "source": target.source, "met": sum(applicable), "of": len(applicable)}


def as_table(summary: Sequence[Mapping[str, Any]]) -> str:
    """The printed table: per parameter set, the main metrics and the targets met."""
    blocks = []
    for entry in summary:
        named = " ".join(f"{name}={value}" for name, value in entry["parameters"].items())
        errors = f", {entry['errors']} with an error" if entry["errors"] else ""
        lines = [f"{named}: {entry['runs']} runs{errors}"]
        lines.append(f"  {'metric':<34} {'median':>9} {'p5':>9} {'p95':>9} {'worst':>9} {'missing':>7}")
        for metric in (m for m in TABLE_METRICS if m in entry["metrics"]):
            s = entry["metrics"][metric]
            never = "never" if metric in NONE_IS_NEVER else "-"
            cells = [_cell(s[name], "-") for name in ("median", "p5", "p95")] + [_cell(s["worst"], never)]
            lines.append(f"  {metric:<34} " + " ".join(f"{c:>9}" for c in cells) + f" {s['missing']:>7}")
        for met in entry["targets"]:
            counted = f"{met['met']}/{met['of']}" if met["of"] else "n/a"
            lines.append(f"  target {met['target']}: {counted} runs ({met['source']})")
        blocks.append("\n".join(lines))
    return "\n\n".join(blocks)


def _cell(value: float | None, missing: str) -> str:
    return missing if value is None else f"{value:.4g}"
