"""The paper's figures from a recorded run: λ (reference, true, measured), α̂ against α, mode, pulse."""

from __future__ import annotations

from pathlib import Path

from matplotlib.figure import Figure

from ecu_runtime.runtime.modes import Mode
from ecu_runtime.simulation.recorder import Trace


def plot_run(trace: Trace, title: str, out_dir: Path) -> list[Path]:
    """Write `afr.png` (λ, α, mode, pulse over time); returns the files written."""
    out_dir.mkdir(parents=True, exist_ok=True)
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
    path = out_dir / "afr.png"
    fig.savefig(path, dpi=110)
    return [path]
