"""The paper's figures from a recorded run: λ, α̂ against α, mode, pulse (Figs. 3-6..3-14), and the
knock traces (Figs. 4-4/4-5)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from matplotlib.figure import Figure

from ecu_runtime.runtime.modes import Mode
from ecu_runtime.simulation.knock_record import KnockTrace
from ecu_runtime.simulation.recorder import Trace

if TYPE_CHECKING:
    from ecu_runtime.simulation.lockstep import KnockExample


def plot_run(trace: Trace, title: str, path: Path) -> None:
    """Write the run's figure (λ, α, mode, pulse over time) to `path` as a PNG."""
    # A bare Figure renders with Agg and needs no pyplot backend: headless in CI and on the box.
    fig = Figure(figsize=(11, 10))
    axes = fig.subplots(4, 1, sharex=True, height_ratios=(3, 3, 1, 2))
    t = trace.t
    ax = axes[0]
    ax.plot(t, trace.lambda_measured, lw=0.5, color="0.7", label="λ measured (ECU)")
    ax.plot(t, trace.lambda_true, lw=0.9, color="tab:blue", label="λ true (exhaust)")
    ax.plot(t, trace.lambda_reference, lw=1.2, color="k", ls="--", label="λ reference")
    ax.set_ylabel("λ [-]")
    ax.legend(loc="upper right", fontsize=8)
    ax = axes[1]
    ax.plot(t, trace.alpha_true, lw=1.2, color="k", ls="--", label="α true")
    ax.plot(t, trace.alpha_hat, lw=1.0, color="tab:red", label="α̂ estimate")
    ax.set_ylabel("fuel gain α [-]")
    ax.legend(loc="upper right", fontsize=8)
    ax = axes[2]
    ax.step(t, trace.mode, where="post", color="tab:green")
    ax.set_yticks([m.value for m in Mode], [m.name for m in Mode], fontsize=7)
    ax.set_ylabel("mode")
    ax = axes[3]
    ax.plot(t, trace.pulse_ms, lw=0.8, color="tab:purple")
    ax.set_ylabel("injector pulse [ms]")
    ax.set_xlabel("time [s]")
    for a in axes:
        a.grid(alpha=0.3)
    axes[0].set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110, format="png")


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
        mfb = ax.twinx()
        mfb.plot(c.crank_deg, c.mfb, color="tab:blue", lw=1.2, label="MFB (pressure, 4.2-4.4)")
        mfb.set_ylabel("MFB [-]")
        ax.axvline(c.true_mfb75_deg, color="tab:blue", ls="--", lw=1, label="MFB75 true")
        if r.mfb75_deg is not None:
            ax.axvline(r.mfb75_deg, color="tab:red", lw=1.2, label="MFB75 flag (knock)")
        ax.legend(loc="upper left", fontsize=8)
        ax.set_title(f"{title}: cycle {r.cycle}")
        ax = axes[1]
        degrees = r.first_deg + np.arange(r.knock_int_ca.size)
        ax.bar(degrees + 0.5, r.knock_int_ca, width=0.9, color="tab:orange", label="KnockIntCA (4.6)")
        if not math.isnan(threshold):  # the rule's threshold; the cumulative method has none
            ax.axhline(threshold, color="k", ls="--", lw=1, label=f"threshold {threshold:g}")
        ax.set_xlim(axes[0].get_xlim())
        ax.set_xlabel("crank angle [° ATDC]")
        ax.set_ylabel("KnockIntCA")
        ax.legend(loc="upper right", fontsize=8)
    ax = axes[2]
    ax.plot(trace.t_s, trace.mfb75_true_deg, ".", ms=3, color="tab:blue", label="MFB75 true")
    ax.plot(trace.t_s, trace.mfb75_estimate_deg, ".", ms=3, color="tab:red", label="MFB75 from knock")
    ax.set_ylabel("MFB75 [° ATDC]")
    ax.legend(loc="upper right", fontsize=8)
    ax = axes[3]
    ax.plot(trace.t_s, 100 * trace.blend_true, color="k", ls="--", label="blend true")
    ax.plot(trace.t_s, 100 * trace.blend_estimate, color="tab:green", label="blend estimate (smoothed)")
    ax.set_ylabel("biodiesel [%]")
    ax.set_xlabel("time [s]")
    ax.legend(loc="upper left", fontsize=8)
    for a in axes:
        a.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110, format="png")
