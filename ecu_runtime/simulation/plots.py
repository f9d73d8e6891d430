"""The paper's figures from a recorded run, drawn to answer an engineer's questions: λ against its
reference (Figs. 3-6..3-14) with the regenerations, LIMP and the scenario's fault windows shaded;
α̂ against α with the ±2 % band and where it settled; the engine speed and the air the ECU
used; the mode; the injector pulse; and, for a replay, the logged live ECU's α̂ and pulse over
the replayed ones. The knock traces (Figs. 4-4/4-5) and the knock matrix (Tables 4-2/4-3) have
figures of their own.

Each file is a bare matplotlib Figure rendered with Agg: no pyplot backend, headless on a box and
in CI. Legends sit beside the axes, never on the data; a λ spike (a sensor fault) does not set the
λ axis, so a regeneration's detail stays visible.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from ecu_runtime.runtime.modes import Mode
from ecu_runtime.simulation.knock_record import KnockTrace
from ecu_runtime.simulation.recorder import Trace

if TYPE_CHECKING:
    from ecu_runtime.simulation.lockstep import KnockExample

ALPHA_BAND = 0.02
"""The settling band of α̂ around α (the metrics' 2 %)."""
LAMBDA_PERCENTILES = (0.2, 99.0)
"""λ values outside these percentiles (a spike, the lean swing after a fuel step) do not widen
the λ axis; how far the trace runs off it is written on the panel."""
SHADES = {Mode.REGEN: ("tab:green", "regeneration"), Mode.LIMP: ("tab:red", "LIMP")}
LEGEND = {"loc": "upper left", "bbox_to_anchor": (1.01, 1.0), "fontsize": 8, "borderaxespad": 0.0}


@dataclass(frozen=True)
class Window:
    """A stretch of the run to shade on every panel (a fault the scenario injected)."""

    start_s: float
    end_s: float
    label: str


@dataclass(frozen=True)
class LiveEcu:
    """The logged live ECU's output, on the replay's time base: its commands' pulse and its
    ECU_STATUS α̂."""

    command_t: np.ndarray
    pulse_ms: np.ndarray
    status_t: np.ndarray
    alpha_hat: np.ndarray


def plot_run(
    trace: Trace,
    title: str,
    path: Path,
    faults: Sequence[Window] = (),
    settled_at_s: float | None = None,
    live: LiveEcu | None = None,
) -> Figure:
    """Write the run's figure to `path` as a PNG, and return it. `faults`: windows to shade;
    `settled_at_s`: when α̂ settled for good in the 2 % band (marked); `live`: a replay's logged
    live ECU."""
    fig = Figure(figsize=(12, 13.5))
    axes = fig.subplots(6, 1, sharex=True, height_ratios=(3, 3, 1.5, 1.5, 1, 2))
    t = trace.t
    _plot_lambda(axes[0], trace)
    _plot_alpha(axes[1], trace, settled_at_s, live)
    ax = axes[2]
    if np.isfinite(trace.speed_rpm).any():
        ax.plot(t, trace.speed_rpm, lw=0.9, color="tab:brown", label="engine speed")
    ax.plot(t, trace.ecu_speed_rpm, lw=0.7, color="k", ls=":", label="speed the ECU used")
    ax.set_ylabel("speed [rpm]")
    ax = axes[3]
    ax.plot(t, trace.ecu_air_g_per_s, lw=0.8, color="tab:cyan", label="air the ECU used (MAF, else estimate)")
    ax.set_ylabel("air [g/s]")
    mode_ax = axes[4]
    mode_ax.step(t, trace.mode, where="post", color="tab:green", label="ECU mode")
    mode_ax.set_yticks([m.value for m in Mode], [m.name for m in Mode], fontsize=7)
    mode_ax.set_ylabel("mode")
    ax = axes[5]
    ax.plot(t, trace.pulse_ms, lw=0.8, color="tab:purple", label="pulse (ECU)")
    if live is not None and len(live.command_t):
        ax.plot(live.command_t, live.pulse_ms, lw=0.6, color="tab:orange", ls="--", label="pulse (live ECU)")
    ax.set_ylabel("injector pulse [ms]")
    ax.set_xlabel("time [s]")
    for ax in axes:
        _shade(ax, trace, faults, labelled=ax is mode_ax)
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(**LEGEND)
    _name_faults(axes[0], faults)
    axes[0].set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110, format="png")
    return fig


def _plot_lambda(ax: Axes, trace: Trace) -> None:
    t = trace.t
    ax.plot(t, trace.lambda_measured, lw=0.5, color="0.6", label="λ measured (ECU)")
    if np.isfinite(trace.lambda_true).any():
        ax.plot(t, trace.lambda_true, lw=0.9, color="tab:blue", label="λ true (exhaust)")
    ax.plot(t, trace.lambda_reference, lw=1.2, color="k", ls="--", label="λ reference")
    shown = np.concatenate([trace.lambda_measured, trace.lambda_true])
    shown = shown[np.isfinite(shown)]
    if len(shown):
        lo, hi = np.percentile(shown, LAMBDA_PERCENTILES)
        reference = trace.lambda_reference[np.isfinite(trace.lambda_reference)]
        if len(reference):
            lo, hi = min(lo, float(reference.min())), max(hi, float(reference.max()))
        margin = 0.08 * (hi - lo) or 0.05
        ax.set_ylim(lo - margin, hi + margin)
        off = [
            f"{what} {value:.2f}"
            for what, value in (("min", shown.min()), ("max", shown.max()))
            if not lo - margin <= value <= hi + margin
        ]
        if off:
            ax.text(
                0.995,
                0.97,
                "off the scale: λ " + ", ".join(off),
                transform=ax.transAxes,
                ha="right",
                va="top",
                fontsize=7,
                color="0.3",
            )
    ax.set_ylabel("λ [-]")


def _plot_alpha(ax: Axes, trace: Trace, settled_at_s: float | None, live: LiveEcu | None) -> None:
    t = trace.t
    if np.isfinite(trace.alpha_true).any():
        ax.plot(t, trace.alpha_true, lw=1.2, color="k", ls="--", label="α true")
        ax.fill_between(
            t,
            trace.alpha_true * (1 - ALPHA_BAND),
            trace.alpha_true * (1 + ALPHA_BAND),
            color="0.8",
            alpha=0.6,
            lw=0,
            label="±2 % of α",
        )
    ax.plot(t, trace.alpha_hat, lw=1.0, color="tab:red", label="α̂ (ECU)")
    if live is not None and len(live.status_t):
        ax.step(
            live.status_t,
            live.alpha_hat,
            where="post",
            lw=0.8,
            color="tab:orange",
            ls="--",
            label="α̂ (live ECU)",
        )
    if settled_at_s is not None:
        ax.axvline(
            settled_at_s, color="tab:red", lw=1.0, ls=":", label=f"settled (2 %) at {settled_at_s:.1f} s"
        )
    ax.set_ylabel("fuel gain α [-]")


def _shade(ax: Axes, trace: Trace, faults: Sequence[Window], labelled: bool) -> None:
    """The regenerations and LIMP (from the ECU's modes) and the fault windows, shaded on one
    panel; `labelled`: the panel whose legend names them (the mode panel), each kind once."""
    for mode, (colour, label) in SHADES.items():
        for k, (start, end) in enumerate(_runs(trace.t, trace.mode == mode, trace.period_s)):
            ax.axvspan(
                start, end, color=colour, alpha=0.12, lw=0, label=label if labelled and k == 0 else None
            )
    for k, window in enumerate(faults):
        label = "fault window (scenario)" if labelled and k == 0 else None
        ax.axvspan(
            window.start_s, window.end_s, facecolor="none", edgecolor="0.4", hatch="//", lw=0, label=label
        )


def _name_faults(ax: Axes, faults: Sequence[Window]) -> None:
    """Each fault window's kind, written at its start along the top of `ax`."""
    for window in faults:
        ax.annotate(
            window.label,
            (window.start_s, 1.0),
            xycoords=("data", "axes fraction"),
            xytext=(2, -2),
            textcoords="offset points",
            fontsize=7,
            va="top",
            rotation=90,
            color="0.25",
        )


def _runs(t: np.ndarray, inside: np.ndarray, period_s: float) -> list[tuple[float, float]]:
    """The [start, end) times of each run of consecutive samples where `inside` holds."""
    if not len(t) or not inside.any():
        return []
    edges = np.diff(np.concatenate(([0], inside.astype(np.int8), [0])))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
    return [(float(t[a]), float(t[b]) + period_s) for a, b in zip(starts, ends, strict=True)]


def plot_knock(
    trace: KnockTrace, example: KnockExample | None, threshold: float, title: str, path: Path
) -> None:
    """Write the knock figure to `path` as a PNG, Figs. 4-4/4-5 style: one cycle's knock signal
    with the MFB curve and the MFB75 flags, its KnockIntCA against the threshold, then MFB75 and
    the blend cycle by cycle."""
    fig = Figure(figsize=(11, 11))
    axes = fig.subplots(4, 1, height_ratios=(3, 2, 2, 2))
    if example is not None:
        c, r = example.cycle, example.result
        ax = axes[0]
        ax.plot(c.knock_angles_deg, c.knock_samples_v, lw=0.5, color="tab:gray", label="knock sensor [V]")
        ax.set_xlim(r.first_deg - 5, r.first_deg + r.knock_int_ca.size + 5)
        ax.set_ylabel("knock [V]")
        ax.set_xlabel("crank angle [° ATDC]")
        mfb = ax.twinx()
        mfb.plot(c.crank_deg, c.mfb, color="tab:blue", lw=1.2, label="MFB (pressure, 4.2-4.4)")
        mfb.set_ylabel("MFB [-]")
        ax.axvline(c.true_mfb75_deg, color="tab:blue", ls="--", lw=1, label="MFB75 true")
        if r.mfb75_deg is not None:
            ax.axvline(r.mfb75_deg, color="tab:red", lw=1.2, label="MFB75 flag (knock)")
        lines, labels = ax.get_legend_handles_labels()
        more, more_labels = mfb.get_legend_handles_labels()
        ax.legend(lines + more, labels + more_labels, **LEGEND)
        ax.set_title(f"{title}: cycle {r.cycle}")
        ax = axes[1]
        degrees = r.first_deg + np.arange(r.knock_int_ca.size)
        ax.bar(degrees + 0.5, r.knock_int_ca, width=0.9, color="tab:orange", label="KnockIntCA (4.6)")
        if not math.isnan(threshold):  # the rule's threshold; the cumulative method has none
            ax.axhline(threshold, color="k", ls="--", lw=1, label=f"threshold {threshold:g}")
        ax.set_xlim(axes[0].get_xlim())
        ax.set_xlabel("crank angle [° ATDC]")
        ax.set_ylabel("KnockIntCA [V·°]")
        ax.legend(**LEGEND)
    ax = axes[2]
    ax.plot(trace.t_s, trace.mfb75_true_deg, ".", ms=3, color="tab:blue", label="MFB75 true")
    ax.plot(trace.t_s, trace.mfb75_estimate_deg, ".", ms=3, color="tab:red", label="MFB75 from knock")
    ax.set_ylabel("MFB75 [° ATDC]")
    ax.legend(**LEGEND)
    ax = axes[3]
    ax.plot(trace.t_s, 100 * trace.blend_true, color="k", ls="--", label="blend true")
    ax.plot(trace.t_s, 100 * trace.blend_estimate, color="tab:green", label="blend estimate (smoothed)")
    ax.set_ylabel("biodiesel [%]")
    ax.set_xlabel("time [s]")
    ax.legend(**LEGEND)
    for a in axes:
        a.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110, format="png")


def plot_knock_matrix(rows: Sequence[dict], title: str, path: Path) -> None:
    """Write the knock matrix's figure to `path` as a PNG (Tables 4-2/4-3 as points): MFB75 from
    knock against the true one per test, on the identity line, and the mean KnockInt per test,
    by fuel."""
    fig = Figure(figsize=(12, 5.5))
    left, right = fig.subplots(1, 2)
    fuels = sorted({r["fuel"] for r in rows}, key=lambda f: float(f[1:]))
    for fuel in fuels:
        mine = [r for r in rows if r["fuel"] == fuel]
        true = [r["mfb75_true_mean_deg"] for r in mine]
        left.plot(true, [r["mfb75_estimate_mean_deg"] for r in mine], "o", ms=5, label=fuel)
        right.plot(range(len(mine)), [r["knock_int_mean"] for r in mine], "o-", ms=4, lw=0.8, label=fuel)
    shown = [
        v for r in rows for v in (r["mfb75_true_mean_deg"], r["mfb75_estimate_mean_deg"]) if math.isfinite(v)
    ]
    if shown:
        lo, hi = min(shown) - 1.0, max(shown) + 1.0
        left.plot([lo, hi], [lo, hi], color="k", lw=0.8, ls="--", label="estimate = true")
    left.set_xlabel("MFB75 true [° ATDC]")
    left.set_ylabel("MFB75 from knock [° ATDC]")
    left.set_title(f"{title}: MFB75 per test (window means)")
    right.set_xlabel("test of the fuel (speed, pilot, main in the matrix's order)")
    right.set_ylabel("KnockInt, TDC..TDC+20° [V·°]")
    right.set_title("mean KnockInt per test")
    for ax in (left, right):
        ax.grid(alpha=0.3)
        ax.legend(**LEGEND)
    fig.tight_layout()
    fig.savefig(path, dpi=110, format="png")
