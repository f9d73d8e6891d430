"""What an XCP fuzzing master does, step by step: the actions of a campaign and of its saved traces.

An action is a command packet, a seed/key unlock (done against whatever seed the slave hands out,
so a saved trace stays valid), collecting the deferred answer of a write, a DAQ event of the
ECU, or waiting (the slave's back-off clock moves on). A trace is a list of actions, one JSON
object per line, so a violating input can be replayed and checked in a test.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from ecu_runtime.xcp.constants import Resource


@dataclass(frozen=True)
class Send:
    """One command packet, any bytes."""

    cto: bytes


@dataclass(frozen=True)
class Unlock:
    """GET_SEED + UNLOCK of ``resource`` with the right key, or with a wrong one."""

    resource: Resource
    wrong: bool = False


@dataclass(frozen=True)
class Complete:
    """Collect the answer of the deferred command, if one is outstanding (waiting for the worker)."""


@dataclass(frozen=True)
class Event:
    """The ECU fires DAQ event ``channel`` (as its tasks do after a step)."""

    channel: int


@dataclass(frozen=True)
class Wait:
    """The master waits ``seconds`` (the slave's seed/key back-off clock advances)."""

    seconds: float


Action = Send | Unlock | Complete | Event | Wait


def to_json(action: Action) -> str:
    match action:
        case Send(cto):
            return json.dumps({"send": cto.hex()})
        case Unlock(resource, wrong):
            return json.dumps({"unlock": resource.name, "wrong": wrong})
        case Complete():
            return json.dumps({"complete": True})
        case Event(channel):
            return json.dumps({"event": channel})
        case Wait(seconds):
            return json.dumps({"wait": seconds})
    raise TypeError(f"not an action: {action!r}")


def from_json(line: str) -> Action:
    """The action of one trace line; ValueError says what is wrong with it."""
    try:
        item = json.loads(line)
        if "send" in item:
            return Send(bytes.fromhex(item["send"]))
        if "unlock" in item:
            return Unlock(Resource[item["unlock"]], bool(item.get("wrong", False)))
        if "complete" in item:
            return Complete()
        if "event" in item:
            return Event(int(item["event"]))
        if "wait" in item:
            return Wait(float(item["wait"]))
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"not a trace line: {line.strip()!r} ({exc})") from None
    raise ValueError(f"not a trace line: {line.strip()!r}")


def save_trace(path: Path, actions: Iterable[Action]) -> None:
    path.write_text("".join(to_json(action) + "\n" for action in actions), encoding="utf-8")


def load_trace(path: Path) -> list[Action]:
    return [from_json(line) for line in path.read_text(encoding="utf-8").splitlines() if line.strip()]
