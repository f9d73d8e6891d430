"""The worker function of `ecu-runtime batch replay`: one log replayed under a new calibration (and
a baseline), reduced to one row of plain data.

It runs what `ecu-runtime replay LOG --calibration NEW` runs (the same reader, the same choice of
how the live ECU took its inputs, the same offline replay and the same summary of its agreement
with the logged live ECU), so a row says what that command would. With a baseline the log is
replayed a second time under it, following the log the same way, and the two traces are compared
(`replay.calibration_diff`). The way of taking inputs is chosen with the calibration standing for
the rig: the baseline when there is one (the calibration the logs were recorded with), else the
new one, as `replay` would.

Arguments are plain data, so a task pickles and a worker on another machine needs no file but the
log: calibrations travel as their validated TOML dicts, a log as a path the worker reaches or as
its bytes (base64) with its name (the name's extension gives its format).
"""

from __future__ import annotations

import base64
import tempfile
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ecu_runtime.calibration import Calibration, parse_calibration, to_toml_dict
from ecu_runtime.cli.replay_cmd import offline_summary
from ecu_runtime.replay.auto_inputs import choose_live_inputs
from ecu_runtime.replay.calibration_diff import CalibrationDiff, compare_calibrations
from ecu_runtime.replay.live_inputs import LiveInputs
from ecu_runtime.replay.log_reader import LogContents, read_with_contract
from ecu_runtime.replay.offline import replay_offline
from ecu_runtime.runtime.input_latch import DEFAULT_GUARD_S

if TYPE_CHECKING:
    import cantools

COMMAND_SIGNALS = {"pulse_ms": "InjectorPulse", "fuel_mg": "FuelMass", "phi_command": "PhiCommand"}
"""The trace's command fields and the INJECTOR_CMD signals that carry them (their resolution is
what "equal" means)."""


def replay_args(
    log: str | Path,
    calibration: Calibration,
    baseline: Calibration | None = None,
    live_inputs: str = LiveInputs.AUTO.value,
    input_guard_s: float = DEFAULT_GUARD_S,
    send_bytes: bool = False,
) -> dict[str, Any]:
    """The task arguments for `replay_row`: the log by path (with its size and time of change, so
    that a batch's record of it goes stale when the file changes), or its bytes read here in base64
    (`send_bytes`, for workers that do not share the host's files; JSON carries no bytes)."""
    args: dict[str, Any] = {
        "log": str(log),
        "calibration": to_toml_dict(calibration),
        "baseline_calibration": None if baseline is None else to_toml_dict(baseline),
        "live_inputs": live_inputs,
        "input_guard_s": input_guard_s,
    }
    if send_bytes:
        args["log_base64"] = base64.b64encode(Path(log).read_bytes()).decode("ascii")
    else:
        stat = Path(log).stat()
        args |= {"log_size": stat.st_size, "log_mtime_ns": stat.st_mtime_ns}
    return args


def replay_row(args: dict[str, Any]) -> dict[str, Any]:
    """One log's row: its replay under args["calibration"] against the live ECU and, with
    args["baseline_calibration"], against the baseline's replay. A log that cannot be read or
    replayed raises with one line naming it."""
    started = time.perf_counter()
    name = args["log"]
    if args.get("log_base64") is None:
        log, db = read_with_contract(name)
    else:
        log, db = _read_bytes(name, base64.b64decode(args["log_base64"]))
    load_s = time.perf_counter() - started
    new = parse_calibration(args["calibration"])
    baseline = (
        None if args["baseline_calibration"] is None else parse_calibration(args["baseline_calibration"])
    )
    guard_s = float(args["input_guard_s"])
    live, choice = LiveInputs(args["live_inputs"]), None
    if live is LiveInputs.AUTO:
        choice = choose_live_inputs(baseline if baseline is not None else new, log, db, guard_s)
        live = choice.chosen
    replayed = replay_offline(new, log, db, live=live, input_guard_s=guard_s)
    summary = offline_summary(
        log, replayed, str(new.adaptation.scheme), load_s, time.perf_counter() - started, choice
    )
    row: dict[str, Any] = {
        "log": name,
        "frames_read": summary["frames_read"],
        "skipped_records": summary["skipped_records"],
        "truncated": None if log.truncated is None else log.truncated.describe(),
        "live_inputs": replayed.live_inputs,
        "replayed_s": summary["replayed_s"],
        **_live_columns("new", summary),
    }
    if baseline is not None:
        base = replay_offline(baseline, log, db, live=live, input_guard_s=guard_s)
        base_summary = offline_summary(
            log, base, str(baseline.adaptation.scheme), load_s, time.perf_counter() - started, choice
        )
        row |= _live_columns("baseline", base_summary)
        row |= diff_columns(compare_calibrations(replayed.trace, base.trace, command_resolution(db)))
    return row


def command_resolution(db: cantools.database.Database) -> dict[str, float]:
    """The bus resolution of each commanded trace field (its INJECTOR_CMD signal's scale)."""
    message = db.get_message_by_name("INJECTOR_CMD")
    return {
        field: float(message.get_signal_by_name(signal).scale) for field, signal in COMMAND_SIGNALS.items()
    }


def _live_columns(prefix: str, summary: dict[str, Any]) -> dict[str, Any]:
    """A replay's agreement with the logged live ECU, as `replay --json` reports it (None where the
    log has no live ECU commands)."""
    live = summary["live"]

    def pct(name: str) -> float | None:
        return None if live is None else 100.0 * live[name]

    def get(name: str) -> Any:
        return None if live is None else live[name]

    return {
        f"{prefix}_live_commands_equal_pct": pct("command_agreement"),
        f"{prefix}_live_mode_agreement_pct": pct("mode_agreement"),
        f"{prefix}_live_alpha_hat_max_abs_diff": get("alpha_hat_max_abs_diff"),
        f"{prefix}_live_alpha_hat_mean_abs_diff": get("alpha_hat_mean_abs_diff"),
        f"{prefix}_live_same_mode_sequence": get("same_mode_sequence"),
        f"{prefix}_live_first_difference_s": get("first_difference_s"),
        f"{prefix}_live_not_reproduced": summary["not_reproduced"],
    }


def diff_columns(diff: CalibrationDiff) -> dict[str, Any]:
    """The new replay against the baseline's, as row columns."""
    first = diff.first_mode_difference
    return {
        "diff_releases": diff.releases_compared,
        "diff_commands_equal_pct": 100.0 * diff.commands_equal,
        "diff_first_command_difference_s": diff.first_command_difference_s,
        "diff_alpha_hat_max_abs_diff": diff.alpha_hat_max_abs_diff,
        "diff_alpha_hat_mean_abs_diff": diff.alpha_hat_mean_abs_diff,
        "diff_pulse_max_abs_diff_ms": diff.pulse_max_abs_diff_ms,
        "diff_pulse_mean_abs_diff_ms": diff.pulse_mean_abs_diff_ms,
        "diff_same_mode_sequence": diff.same_mode_sequence,
        "diff_first_mode_difference_s": None if first is None else first.t_s,
        "diff_first_mode_difference": None if first is None else f"{first.new} (baseline {first.baseline})",
        "new_modes": diff.new_mode_runs,
        "baseline_modes": diff.baseline_mode_runs,
        "new_limp_s": diff.new_limp_s,
        "baseline_limp_s": diff.baseline_limp_s,
        "diff_limp_increase_s": diff.limp_increase_s,
        "diff_modes_not_in_baseline": diff.modes_not_in_baseline,
        "diff_new_mode_count": len(diff.modes_not_in_baseline),
    }


def _read_bytes(name: str, data: bytes) -> tuple[LogContents, cantools.database.Database]:
    """A log sent as bytes, read from a temporary file of its name (its extension is its format);
    the contents and any error name the log as sent, not the temporary file."""
    with tempfile.TemporaryDirectory(prefix="ecu-batch-") as tmp:
        path = Path(tmp) / Path(name).name
        path.write_bytes(data)
        try:
            log, db = read_with_contract(path)
        except ValueError as error:
            raise ValueError(str(error).replace(str(path), name)) from None
    log.path = Path(name)
    return log, db
