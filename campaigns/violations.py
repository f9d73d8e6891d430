"""Breaches of a campaign's invariants: counted by kind, the first few of each described."""

from __future__ import annotations

from collections import Counter

EXAMPLES_KEPT = 5


class Violations(Counter[str]):
    """A count per kind of violation (empty: every invariant held) and ``examples`` of each."""

    def __init__(self) -> None:
        super().__init__()
        self.examples: dict[str, list[str]] = {}

    def add(self, kind: str, detail: str) -> None:
        self[kind] += 1
        kept = self.examples.setdefault(kind, [])
        if len(kept) < EXAMPLES_KEPT:
            kept.append(detail)
