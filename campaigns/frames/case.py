"""A saved input of the campaign: the rig's configuration and the hostile frames, as JSON.

The run is deterministic given both, so a file replays what the campaign saw exactly. A file
written for a violation also names it; copied into `tests/campaigns/regressions/`, it becomes a
regression test (the runtime must then run it without any violation).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

from campaigns.frames.checker import Violation
from campaigns.frames.hostile import HostileFrame, ScriptedNode
from campaigns.frames.rig import Rig, RigConfig, RunResult

FORMAT = 1
_NON_FINITE = {"nan": math.nan, "inf": math.inf, "-inf": -math.inf}


@dataclass(frozen=True)
class Case:
    config: RigConfig
    frames: tuple[HostileFrame, ...]
    violation: Violation | None = None
    """What the campaign saw when it saved the case (None for a case written without one)."""


def replay(case: Case) -> RunResult:
    """Run the case's hostile frames against a fresh rig of its configuration."""
    return Rig(case.config).run(ScriptedNode(case.frames))


def save_case(case: Case, path: Path) -> None:
    doc: dict[str, Any] = {
        "format": FORMAT,
        "violation": None if case.violation is None else asdict(case.violation),
        "config": asdict(case.config),
        "frames": [_frame_json(frame) for frame in case.frames],
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc, indent=1, allow_nan=False) + "\n")


def load_case(path: Path) -> Case:
    """A case file; ValueError naming the file and the problem if it is not one."""
    try:
        doc = json.loads(path.read_text())
        if doc.get("format") != FORMAT:
            raise ValueError(f"format {doc.get('format')!r}, expected {FORMAT}")
        config = doc["config"]
        config["faults"] = tuple(tuple(fault) for fault in config.get("faults", ()))
        violation = doc.get("violation")
        return Case(
            RigConfig(**config),
            tuple(_frame_of(frame) for frame in doc["frames"]),
            None if violation is None else Violation(**violation),
        )
    except (OSError, KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"{path}: not a frame-fuzzing case: {exc}") from exc


def _frame_json(frame: HostileFrame) -> dict[str, Any]:
    doc = {f.name: getattr(frame, f.name) for f in fields(frame)}
    doc["data"] = frame.data.hex()
    if not math.isfinite(frame.stamp_s):
        doc["stamp_s"] = str(frame.stamp_s)
    return doc


def _frame_of(doc: dict[str, Any]) -> HostileFrame:
    doc = dict(doc)
    doc["data"] = bytes.fromhex(doc["data"])
    stamp = doc["stamp_s"]
    doc["stamp_s"] = _NON_FINITE[stamp] if isinstance(stamp, str) else float(stamp)
    return HostileFrame(**doc)
