"""The CAN contract: `dbc/engine.dbc`, loaded once by the runtime and by the tests."""

from __future__ import annotations

from pathlib import Path

import cantools
from cantools.database.can import Message

import ecu_runtime

DEFAULT_DBC = Path(ecu_runtime.__file__).resolve().parents[1] / "dbc" / "engine.dbc"


class ContractError(RuntimeError):
    """The DBC is missing, does not parse, or lacks what the runtime relies on."""


def load_contract(path: str | Path | None = None) -> cantools.database.Database:
    """Parse the DBC strictly (overlapping or oversized signals are errors, not surprises on the bus)."""
    dbc = Path(path) if path is not None else DEFAULT_DBC
    if not dbc.is_file():
        raise ContractError(f"CAN contract not found: {dbc}")
    try:
        db = cantools.database.load_file(dbc, database_format="dbc", strict=True)
    except (cantools.database.Error, ValueError) as exc:
        raise ContractError(f"CAN contract {dbc} does not parse: {exc}") from exc
    except (OSError, UnicodeDecodeError) as exc:
        raise ContractError(f"CAN contract {dbc} cannot be read: {exc}") from exc
    if not db.messages:
        raise ContractError(f"CAN contract {dbc} defines no messages")
    return db


def cycle_time_s(message: Message) -> float:
    """The message's GenMsgCycleTime in seconds: the base of its RX timeout."""
    if not message.cycle_time:
        raise ContractError(f"{message.name}: no GenMsgCycleTime in the contract")
    return message.cycle_time / 1000.0
