"""A replay against the live ECU it was recorded from, both seen only through their CAN output.

The live ECU's INJECTOR_CMD (every 25 ms) gives its mode sequence, its ECU_STATUS (every 100 ms)
its α̂ trajectory; the replayed runtime's frames give the same, decoded the same way (so both carry
the DBC's 1e-4 quantisation of AlphaHat). Each live frame is paired with the replay frame nearest
in time, within half of that message's period, which is how a live release and the replayed one
correspond (the 100 ms status task's phase on the 25 ms grid depends on where the log starts).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ecu_runtime.replay.frames import Columns
from ecu_runtime.runtime.modes import Mode

REPRODUCED_COMMAND_AGREEMENT = 0.99
"""A replay that gives fewer of the live commands equal than this does not reproduce the live ECU."""
REPRODUCED_ALPHA_HAT_DIFF = 1e-3
"""... nor one whose α̂ departs from the live one by more than this anywhere (ten of the DBC's
1e-4 steps of AlphaHat: a replay that takes each release's inputs as the live ECU did gives the
live α̂ to the step)."""


@dataclass(frozen=True)
class LiveComparison:
    live_mode_sequence: list[str]
    replay_mode_sequence: list[str]
    same_mode_sequence: bool
    transition_time_max_diff_s: float | None
    """Largest shift between corresponding mode changes (None unless the sequences are equal)."""
    commands_compared: int
    mode_agreement: float
    """Fraction of paired INJECTOR_CMD frames with the same mode."""
    command_agreement: float
    """Fraction of paired INJECTOR_CMD frames equal in every signal (as decoded, so to the DBC's
    resolution): the same command, not just the same mode."""
    first_difference_s: float | None
    """Live time (on the commands' time base) of the first paired command that differs in any
    signal; None if all are equal."""
    alpha_hat_compared: int
    alpha_hat_max_abs_diff: float | None
    alpha_hat_mean_abs_diff: float | None
    alpha_hat_final_live: float | None
    alpha_hat_final_replay: float | None


def disagreement(comparison: LiveComparison) -> str | None:
    """Why the replay does not reproduce the live ECU, in one line; None if it does."""
    problems = []
    if comparison.command_agreement < REPRODUCED_COMMAND_AGREEMENT:
        problems.append(
            f"commands equal to the live ones in {100 * comparison.command_agreement:.2f} % of"
            f" {comparison.commands_compared} releases (at least {100 * REPRODUCED_COMMAND_AGREEMENT:g} %)"
        )
    diff = comparison.alpha_hat_max_abs_diff
    if diff is not None and diff > REPRODUCED_ALPHA_HAT_DIFF:
        problems.append(f"|Δα̂| up to {diff:.4f} (at most {REPRODUCED_ALPHA_HAT_DIFF:g})")
    return "; ".join(problems) or None


def mode_runs(t: np.ndarray, modes: np.ndarray) -> tuple[list[str], np.ndarray]:
    """The sequence of modes with consecutive repeats collapsed, and when each began."""
    if len(modes) == 0:
        return [], np.zeros(0)
    starts = np.concatenate(([0], np.flatnonzero(modes[1:] != modes[:-1]) + 1))
    return [_mode_name(modes[i]) for i in starts], t[starts]


def _mode_name(value: float) -> str:
    code = int(value)
    return Mode(code).name if code in Mode._value2member_map_ else str(code)


def pair_nearest(t_live: np.ndarray, t_replay: np.ndarray, max_gap_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Indices (live, replay) of each live time and the nearest replay time within `max_gap_s`."""
    if len(t_live) == 0 or len(t_replay) == 0:
        return np.zeros(0, dtype=int), np.zeros(0, dtype=int)
    right = np.clip(np.searchsorted(t_replay, t_live), 0, len(t_replay) - 1)
    left = np.clip(right - 1, 0, len(t_replay) - 1)
    nearest = np.where(np.abs(t_replay[left] - t_live) <= np.abs(t_replay[right] - t_live), left, right)
    close = np.abs(t_replay[nearest] - t_live) <= max_gap_s
    return np.flatnonzero(close), nearest[close]


def compare_live(
    live_cmd: Columns,
    replay_cmd: Columns,
    live_status: Columns,
    replay_status: Columns,
    command_period_s: float,
    status_period_s: float,
) -> LiveComparison:
    live_sequence, live_starts = mode_runs(live_cmd.t, live_cmd.values["Mode"])
    replay_sequence, replay_starts = mode_runs(replay_cmd.t, replay_cmd.values["Mode"])
    same = live_sequence == replay_sequence
    shift = float(np.max(np.abs(live_starts - replay_starts))) if same and live_sequence else None
    i_live, i_replay = pair_nearest(live_cmd.t, replay_cmd.t, command_period_s / 2)
    equal = {
        name: live_cmd.values[name][i_live] == replay_cmd.values[name][i_replay] for name in live_cmd.values
    }
    agreement = float(np.mean(equal["Mode"])) if len(i_live) else 0.0
    same_command = np.logical_and.reduce(list(equal.values()))
    identical = float(np.mean(same_command)) if len(i_live) else 0.0
    differing = np.flatnonzero(~same_command)
    s_live, s_replay = pair_nearest(live_status.t, replay_status.t, status_period_s / 2)
    alpha_live = live_status.values["AlphaHat"][s_live]
    alpha_replay = replay_status.values["AlphaHat"][s_replay]
    diff = np.abs(alpha_live - alpha_replay)
    diff = diff[np.isfinite(diff)]
    return LiveComparison(
        live_mode_sequence=live_sequence,
        replay_mode_sequence=replay_sequence,
        same_mode_sequence=same,
        transition_time_max_diff_s=shift,
        commands_compared=len(i_live),
        mode_agreement=agreement,
        command_agreement=identical,
        first_difference_s=float(live_cmd.t[i_live[differing[0]]]) if len(differing) else None,
        alpha_hat_compared=len(diff),
        alpha_hat_max_abs_diff=float(diff.max()) if len(diff) else None,
        alpha_hat_mean_abs_diff=float(diff.mean()) if len(diff) else None,
        alpha_hat_final_live=_last(live_status.values["AlphaHat"]),
        alpha_hat_final_replay=_last(replay_status.values["AlphaHat"]),
    )


def _last(values: np.ndarray) -> float | None:
    finite = values[np.isfinite(values)]
    return float(finite[-1]) if len(finite) else None
