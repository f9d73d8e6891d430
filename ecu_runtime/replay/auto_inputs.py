"""Which way the live ECU of a log took its inputs, found by replaying the log's start each way.

`ecu-runtime run` latches its inputs at releases on the bus clock's grid on SocketCAN and takes
them as they arrive elsewhere (its start log says `input_latch=off`); another ECU may do either.
The log does not say which, and replayed the wrong way every release takes slightly different
frames: the commands differ and α̂ drifts away from the live one, with nothing to show it but the
comparison. So the first `PREFIX_S` of the log in which the ECU commands and the sensors send are
replayed under each way that can apply to it, and the one whose commands agree best with the live
ones is taken; on a tie the latch, which is what `ecu-runtime run` does on SocketCAN. A log whose
times count from its first frame (.asc) cannot be placed on the bus clock's grid, so only the
arrival order applies there.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import cantools
import numpy as np

from ecu_runtime.calibration import Calibration
from ecu_runtime.replay.log_reader import LogContents
from ecu_runtime.replay.offline import LiveInputs, replay_offline
from ecu_runtime.runtime.app import receive_ids

PREFIX_S = 10.0
"""Log time replayed for each candidate, from the first frame of a consumed id at or after the
first command on the ECU's id (the ECU may have run for a while before the engine sent)."""
CANDIDATES = (LiveInputs.LATCHED, LiveInputs.ARRIVAL)
"""In order of preference on a tie."""


@dataclass(frozen=True)
class InputsChoice:
    chosen: LiveInputs
    scores: dict[str, float | None]
    """Per candidate: the fraction of the prefix's live commands the replay gave equal (None: it
    had no live command to compare)."""
    prefix_s: float
    reason: str

    def as_dict(self) -> dict[str, Any]:
        return {
            "requested": LiveInputs.AUTO.value,
            "chosen": self.chosen.value,
            "scores": self.scores,
            "prefix_s": self.prefix_s,
            "reason": self.reason,
        }


def choose_live_inputs(
    cal: Calibration, log: LogContents, db: cantools.database.Database, input_guard_s: float
) -> InputsChoice:
    """The way of taking inputs (`CANDIDATES`) under which the start of `log` replays closest to
    its live ECU; the latch when the log has no command on the ECU's id to tell by."""
    command_id = db.get_message_by_name("INJECTOR_CMD").frame_id
    table = log.table
    standard = ~table.is_extended_id
    on_id = np.flatnonzero((table.arbitration_id == command_id) & standard)
    if not len(on_id):
        return InputsChoice(LiveInputs.LATCHED, {}, 0.0, "no live commands in the log: nothing to follow")
    consumed = np.isin(table.arbitration_id, receive_ids(db, cal), kind="sort") & standard
    inputs = np.flatnonzero(consumed[on_id[0] :])  # the ECU may run long before the engine sends
    start = on_id[0] + (int(inputs[0]) if len(inputs) else 0)
    end = float(table.timestamp[start]) + PREFIX_S
    prefix = LogContents(
        log.path,
        table.take(np.arange(int(np.searchsorted(table.timestamp, end, side="right")))),
        relative_times=log.relative_times,
    )
    candidates = [c for c in CANDIDATES if not (c is LiveInputs.LATCHED and log.relative_times)]
    scores: dict[str, float | None] = {}
    for candidate in candidates:
        try:
            result = replay_offline(cal, prefix, db, live=candidate, input_guard_s=input_guard_s)
        except ValueError:  # nothing to replay this way in the prefix: the whole log will say why
            scores[candidate.value] = None
            continue
        comparison = result.comparison
        scores[candidate.value] = None if comparison is None else comparison.command_agreement
    scored = [c for c in candidates if scores[c.value] is not None]
    if not scored:
        return InputsChoice(candidates[0], scores, PREFIX_S, "no intact live command in the prefix")
    best = max(scored, key=lambda c: scores[c.value] or 0.0)  # max keeps the first of equals
    reason = "the commands of the log's start agree best"
    if log.relative_times:
        reason = "times relative to the first frame (.asc): only the arrival order can be followed"
    return InputsChoice(best, scores, PREFIX_S, reason)
