"""Accepted calibrations on disk: atomic, integrity-checked, with the previous one kept; and the audit log.

The file is ordinary calibration TOML (``ecu-runtime sim --calibration`` reads it) preceded by one
comment line holding the SHA-256 of everything after it. A write goes to a temporary file in the
same directory, is fsynced and renamed over the old file (a rename is atomic on POSIX), and the
directory is fsynced so the rename itself survives a power cut. Before that the current file is
hard-linked to ``<name>.prev`` if its integrity line matches (a damaged file must not replace the
last good one), so at every instant a complete file exists under the name and the last good one
under ``.prev``. A save also removes the temporaries of writers that died mid-save.

Loading tries the file, then ``.prev``: a file whose digest does not match (truncated, edited,
bit rot), that is not valid TOML, or that the calibration model refuses is refused with one line
saying why, and the next candidate is used; the caller falls back to the shipped calibration when
both are refused.

The audit log is JSON lines: when, who (the XCP session and transport), what (path, old and new
value) and the outcome of each calibration change request. A request that replaces the file writes
two: ``pending`` (with a request id and the SHA-256 the new file's integrity line will carry)
before the file is touched, and its outcome after. A power cut between the two leaves a trailing
pending line, which the next start resolves against the file it loaded: ``accepted`` if that is
the pending file, ``lost`` if not (both marked ``resolved_at_start``). So the trail never misses a
calibration the ECU runs, nor calls one accepted that never took effect. A line cut short by a
power cut stays a line of its own, which the reader skips and reports.
"""

from __future__ import annotations

import contextlib
import datetime
import hashlib
import json
import logging
import os
import tomllib
import uuid
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

from ecu_runtime.calibration import Calibration, CalibrationError, parse_calibration, to_toml_dict

log = logging.getLogger(__name__)

HEADER_PREFIX = "# ecu-runtime calibration sha256="

PENDING, ACCEPTED, REFUSED, LOST = "pending", "accepted", "refused", "lost"
"""The outcomes of audit entries (see the module doc)."""


class StoreError(RuntimeError):
    """A calibration could not be written (disk full, permissions)."""


@dataclass(frozen=True)
class LoadResult:
    """What :meth:`CalibrationStore.load` found: the calibration (None if no candidate was usable),
    the file it came from, one line per refused candidate, and the SHA-256 of its integrity line."""

    calibration: Calibration | None
    source: Path | None
    refused: tuple[str, ...] = field(default=())
    sha256: str | None = None


def toml_text(cal: Calibration) -> str:
    """The calibration as TOML that :func:`tomllib.loads` + ``parse_calibration`` read back exactly.

    ``repr`` of a float is the shortest text that parses to the same double, and valid TOML for
    every finite value (the calibration model rejects NaN and infinity).
    """
    lines: list[str] = []
    for section, values in to_toml_dict(cal).items():
        if values is None:
            continue
        lines.append(f"[{section}]")
        lines.extend(f"{key} = {_toml_value(value)}" for key, value in values.items() if value is not None)
        lines.append("")
    return "\n".join(lines)


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, dict):  # nested tables of [knock] (threshold tables, the blend map)
        items = (f"{key} = {_toml_value(v)}" for key, v in value.items() if v is not None)
        return "{" + ", ".join(items) + "}"
    raise TypeError(f"no TOML form for {type(value).__name__}")


def serialise(cal: Calibration) -> bytes:
    body = toml_text(cal).encode()
    return f"{HEADER_PREFIX}{hashlib.sha256(body).hexdigest()}\n".encode() + body


def calibration_digest(cal: Calibration) -> str:
    """The SHA-256 in the integrity line of ``cal``'s file: how the audit log names that file."""
    return hashlib.sha256(toml_text(cal).encode()).hexdigest()


def verified_body(data: bytes) -> bytes:
    """What follows the integrity line; CalibrationError if that line is missing or does not match."""
    header, newline, body = data.partition(b"\n")
    if not newline or not header.startswith(HEADER_PREFIX.encode()):
        raise CalibrationError("no integrity line (not written by ecu-runtime, or truncated)")
    expected = header[len(HEADER_PREFIX) :].decode("ascii", "replace").strip()
    actual = hashlib.sha256(body).hexdigest()
    if expected != actual:
        raise CalibrationError("integrity check failed: SHA-256 of the content does not match its header")
    return body


def deserialise(data: bytes) -> Calibration:
    """Check the integrity line, then parse and validate; CalibrationError says what is wrong."""
    body = verified_body(data)
    try:
        data_dict = tomllib.loads(body.decode())
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise CalibrationError(f"not valid TOML: {exc}") from None
    return parse_calibration(data_dict)


class CalibrationStore:
    """The persisted working calibration at ``path`` (and the previous one at ``path.prev``)."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self.previous = self.path.with_name(self.path.name + ".prev")

    def save(self, cal: Calibration) -> None:
        data = serialise(cal)
        temporary = self.path.with_name(f".{self.path.name}.{os.getpid()}.tmp")
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._remove_stale_temporaries()
            with open(temporary, "wb") as file:
                file.write(data)
                file.flush()
                os.fsync(file.fileno())
            if self._intact(self.path):
                self._keep_previous()
            os.replace(temporary, self.path)
            self._fsync_directory()
        except OSError as exc:
            with contextlib.suppress(OSError):
                temporary.unlink(missing_ok=True)
            raise StoreError(f"cannot write {self.path}: {exc.strerror or exc}") from exc

    def load(self, check: Callable[[Calibration], Sequence[str]] = lambda cal: ()) -> LoadResult:
        """The newest usable candidate; ``check`` returns extra problems (e.g. a layout mismatch)."""
        refused = []
        for candidate in (self.path, self.previous):
            if not candidate.exists():
                continue
            try:
                data = candidate.read_bytes()
                cal = deserialise(data)
                problems = list(check(cal))
                if problems:
                    raise CalibrationError(problems)
            except (OSError, CalibrationError) as exc:
                reason = "; ".join(exc.problems) if isinstance(exc, CalibrationError) else str(exc)
                refused.append(f"{candidate}: refused: {reason}")
                continue
            digest = hashlib.sha256(data.partition(b"\n")[2]).hexdigest()  # verified: the header's
            return LoadResult(cal, candidate, tuple(refused), digest)
        return LoadResult(None, None, tuple(refused))

    @staticmethod
    def _intact(path: Path) -> bool:
        """Whether ``path`` holds a complete file of ours: a damaged one must not replace ``.prev``."""
        try:
            verified_body(path.read_bytes())
        except (OSError, CalibrationError):
            return False
        return True

    def _remove_stale_temporaries(self) -> None:
        """Temporaries a writer left when it died mid-save (power cut, SIGKILL), once its process is gone."""
        for path in self.path.parent.glob(f".{self.path.name}.*.tmp"):  # .prev's links match too
            pid = path.name.rsplit(".", 2)[-2]
            if pid.isdigit() and int(pid) != os.getpid() and not _process_exists(int(pid)):
                path.unlink(missing_ok=True)

    def _keep_previous(self) -> None:
        link = self.previous.with_name(f".{self.previous.name}.{os.getpid()}.tmp")
        link.unlink(missing_ok=True)
        os.link(self.path, link)
        os.replace(link, self.previous)

    def _fsync_directory(self) -> None:
        fd = os.open(self.path.parent, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _process_exists(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's
        return True
    return True


@dataclass(frozen=True)
class AuditRecords:
    """The audit log as read: its entries, and one line of text per line that is not an entry."""

    entries: list[dict[str, Any]]
    skipped: list[str]


class AuditLog:
    """Append-only JSON lines: the pending line and the outcome of each calibration change request.

    A power cut during an append can leave the beginning of a line without its newline. The next
    append then starts on a new line (and logs a warning), so the fragment stays a line of its
    own: :meth:`read` skips it and reports it in ``skipped``; every other line is intact.
    """

    def __init__(
        self, path: str | os.PathLike[str], clock: Callable[[], datetime.datetime] | None = None
    ) -> None:
        self.path = Path(path)
        self._clock = clock or (lambda: datetime.datetime.now(datetime.UTC))

    def record(
        self,
        who: str,
        changes: Mapping[str, tuple[Any, Any]],
        outcome: str,
        reason: str = "",
        request: str = "",
        sha256: str = "",
    ) -> None:
        """One entry; ``request`` and ``sha256`` tie an outcome to its pending line and file."""
        entry: dict[str, Any] = {
            "time": self._now(),
            "who": who,
            "changes": [
                {"path": p, "old": _plain(old), "new": _plain(new)} for p, (old, new) in changes.items()
            ],
            "outcome": outcome,
        }
        for key, value in (("request", request), ("sha256", sha256), ("reason", reason)):
            if value:
                entry[key] = value
        self._append(entry)

    def begin(self, who: str, changes: Mapping[str, tuple[Any, Any]], sha256: str) -> str:
        """The pending line of a request about to replace the file holding ``sha256``; its request id.

        Written (and fsynced) before the file is touched: an OSError here must stop the write.
        """
        request = uuid.uuid4().hex[:16]
        self.record(who, changes, PENDING, request=request, sha256=sha256)
        return request

    def resolve_interrupted(self, loaded: LoadResult) -> dict[str, Any] | None:
        """At start: the outcome of a request the ECU stopped in (the last entry is its pending line).

        It is ``accepted`` if the file the start ``loaded`` is the one the request wrote, else
        ``lost``; the entry appended is returned (None if no request was interrupted).
        """
        entries = self.read().entries
        if not entries or entries[-1].get("outcome") != PENDING:
            return None
        pending = entries[-1]
        running = str(loaded.source) if loaded.source is not None else "the shipped calibration"
        in_force = loaded.sha256 is not None and loaded.sha256 == pending.get("sha256")
        found = f"in force ({running})" if in_force else f"not in force (running {running})"
        entry = {
            **pending,
            "time": self._now(),
            "outcome": ACCEPTED if in_force else LOST,
            "resolved_at_start": True,
            "reason": f"the ECU stopped during the request; at start its file was {found}",
        }
        self._append(entry)
        return entry

    def read(self) -> AuditRecords:
        """Every entry, and ``<file>:<line>: ...`` for each line that is not one (see the class)."""
        if not self.path.exists():
            return AuditRecords([], [])
        entries: list[dict[str, Any]] = []
        skipped: list[str] = []
        for number, line in enumerate(self.path.read_bytes().split(b"\n"), 1):
            if not line.strip():
                continue
            try:
                entry = json.loads(line)
            except ValueError as exc:  # JSONDecodeError and UnicodeDecodeError
                skipped.append(f"{self.path}:{number}: not a JSON line ({exc})")
                continue
            if isinstance(entry, dict):
                entries.append(entry)
            else:
                skipped.append(f"{self.path}:{number}: not a JSON object")
        return AuditRecords(entries, skipped)

    def entries(self) -> list[dict[str, Any]]:
        """The outcome of every request, in order: the entries but the pending lines."""
        return [entry for entry in self.read().entries if entry.get("outcome") != PENDING]

    def _now(self) -> str:
        return self._clock().isoformat(timespec="milliseconds")

    def _append(self, entry: Mapping[str, Any]) -> None:
        line = (json.dumps(entry, ensure_ascii=False) + "\n").encode()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.path, "a+b") as file:
            if _ends_unterminated(file):
                log.warning("%s: its last line was cut short (a power cut during an append?)", self.path)
                line = b"\n" + line
            file.write(line)
            file.flush()
            os.fsync(file.fileno())


def _ends_unterminated(file: BinaryIO) -> bool:
    """Whether a file opened for appending ends inside a line."""
    size = file.seek(0, os.SEEK_END)
    if size == 0:
        return False
    file.seek(size - 1)
    return file.read(1) != b"\n"


def _plain(value: Any) -> Any:
    if isinstance(value, tuple | list):
        return [_plain(v) for v in value]
    return value
