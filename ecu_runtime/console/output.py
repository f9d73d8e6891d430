"""Shared output helpers: numpy to JSON, and matrix printing. numpy is not imported to print a
result without it (`record`, `cal`, `schema`): only the matrix printing needs it, and loads it."""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import numpy as np


def to_jsonable(value: Any) -> Any:
    """Numpy arrays and scalars (whatever has `tolist`) to lists and Python numbers, NaN and
    infinities to null (JSON has none), recursively."""
    if hasattr(value, "tolist"):
        value = value.tolist()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {key: to_jsonable(item) for key, item in value.items()}
    if isinstance(value, list | tuple):
        return [to_jsonable(item) for item in value]
    return value


def print_json(payload: dict[str, Any]) -> None:
    print(json.dumps(to_jsonable(payload), indent=2))


def emit(
    summary: dict[str, Any],
    as_json: bool,
    render: Callable[[dict[str, Any]], str],
    written: Sequence[Path] = (),
) -> int:
    """A command's result: one JSON object with --json (which names its files itself), else the
    human-readable rendering followed by the path of each file the command wrote."""
    if as_json:
        print_json(summary)
    else:
        print(render(summary))
        for path in written:
            print(f"wrote {path}")
    return 0


def warn(command: str, message: str) -> None:
    """One warning line on stderr: the command goes on, but the user must know."""
    print(f"ecu-runtime {command}: warning: {message}", file=sys.stderr)


def format_matrix(name: str, matrix: np.ndarray, digits: int = 6) -> str:
    import numpy as np  # noqa: PLC0415 - loaded by the design that made the matrix

    rows = np.atleast_2d(matrix)
    body = "\n".join("  [" + ", ".join(f"{v:{digits + 4}.{digits}f}" for v in row) + "]" for row in rows)
    return f"{name} =\n{body}"


def format_vector(values: np.ndarray, digits: int = 4) -> str:
    import numpy as np  # noqa: PLC0415

    return "[" + ", ".join(f"{v:.{digits}f}" for v in np.ravel(values)) + "]"
