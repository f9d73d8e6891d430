"""A one-line progress bar on stderr, drawn only when stderr is a terminal (never into logs or pipes)."""

from __future__ import annotations

import sys
from typing import TextIO

WIDTH = 30


class ProgressBar:
    def __init__(self, label: str, stream: TextIO | None = None, enabled: bool | None = None) -> None:
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = self.stream.isatty() if enabled is None else enabled
        self.label = label
        self._shown = -1

    def __call__(self, fraction: float) -> None:
        """Redraw at `fraction` (0..1) of the work; only when the whole percent changed."""
        percent = int(min(max(fraction, 0.0), 1.0) * 100)
        if not self.enabled or percent == self._shown:
            return
        self._shown = percent
        filled = percent * WIDTH // 100
        self.stream.write(f"\r{self.label} [{'#' * filled}{'.' * (WIDTH - filled)}] {percent:3d}%")
        self.stream.flush()

    def close(self) -> None:
        if self.enabled and self._shown >= 0:
            self.stream.write("\n")
            self.stream.flush()
