"""Command outputs that never lose a user's file.

An output file (`record -o FILE`, `a2l -o FILE`) that exists is refused unless `--force`. An
output directory (`--out DIR`) must be new or empty unless `--force`; with `--force`, what
earlier runs of ecu-runtime wrote there (its manifest lists it; the names the command writes are
recognised without one) is removed once the new outputs are in place, so no stale file of an
earlier run (a diesel run's `knock.png` beside a gasoline run's plots) is left, and nothing else
in the directory is touched. No output, and nothing `--force` would remove, may be one of the
command's inputs.

Every file is written under a temporary name in its final directory and renamed into place when
the command has written all of them (a rename within a file system is atomic), so a run that
fails or is interrupted leaves what was there before. The temporary name keeps the file's
extension, which is how the log writers pick their format.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
from collections.abc import Iterable, Iterator
from pathlib import Path
from types import TracebackType

MANIFEST = ".ecu-runtime-outputs.json"
"""In an output directory: which command wrote which files there last."""
TEMPORARY_PREFIX = ".partial-"
SHOWN_ENTRIES = 3


class OutputError(ValueError):
    """An output path that would lose data; the message is one line naming it and what to do."""


def add_output_dir_arguments(parser: argparse.ArgumentParser, contents: str) -> None:
    """`--out DIR` (for `contents`) and the `--force` that lets it hold an earlier run's outputs."""
    parser.add_argument("--out", type=Path, help=f"write {contents} to this new or empty directory")
    parser.add_argument(
        "--force",
        action="store_true",
        help="let --out hold an earlier run's outputs: they are replaced, other files are kept",
    )


def _same_file(a: Path, b: Path) -> bool:
    try:
        return a.resolve() == b.resolve() or (a.exists() and b.exists() and os.path.samefile(a, b))
    except OSError:
        return False


def _refuse_inputs(paths: Iterable[Path], inputs: Iterable[Path], role: str) -> None:
    inputs = list(inputs)
    for path in paths:
        for source in inputs:
            if _same_file(path, source):
                raise OutputError(f"{path}: {role} is this command's input {source}; choose another output")


def partial_name(path: Path) -> Path:
    """`rig.log` → `rig.partial.log`, `rig.log.gz` → `rig.partial.log.gz`: where a recording is
    written until it ends, readable as what it is if the recorder is killed."""
    suffixes = path.suffixes[-2:] if path.suffix.lower() == ".gz" else path.suffixes[-1:]
    ending = "".join(suffixes)
    stem = path.name[: len(path.name) - len(ending)] if ending else path.name
    return path.with_name(f"{stem}.partial{ending}")


class OutputFile:
    """One output file, written at `partial` and renamed to `path` by `commit`."""

    def __init__(self, path: Path, force: bool, inputs: Iterable[Path] = ()) -> None:
        self.path = path
        self.partial = partial_name(path)
        _refuse_inputs([path, self.partial], inputs, "the output")
        if path.is_dir():
            raise OutputError(f"{path}: is a directory; name the file to write")
        for existing in (path, self.partial):
            if existing.exists() and not force:
                what = "exists" if existing == path else "is an earlier run's unfinished output"
                raise OutputError(f"{existing}: {what}; choose another name or pass --force to replace it")
        if not path.parent.is_dir():
            raise OutputError(f"{path}: no such directory {path.parent}")

    def commit(self) -> None:
        os.replace(self.partial, self.path)

    def discard(self) -> None:
        self.partial.unlink(missing_ok=True)


class OutputDir:
    """A command's output directory; `path(name)` is where to write output `name` meanwhile.

    Use as a context manager: on a clean exit the files are renamed into place (`commit`), after
    an exception the temporary ones are removed and the directory is as it was.
    """

    def __init__(
        self, directory: Path, command: str, names: Iterable[str], inputs: Iterable[Path], force: bool
    ) -> None:
        """`names`: every file the command may write there; `inputs`: the files it reads."""
        self.directory = directory
        self.command = command
        self.names = frozenset(names)
        self._written: dict[str, Path] = {}
        self._created = False
        self.committed: list[Path] = []
        """The outputs in place once the run is complete (`commit`)."""
        if directory.exists() and not directory.is_dir():
            raise OutputError(f"{directory}: exists and is not a directory")
        entries = sorted(p.name for p in directory.iterdir()) if directory.is_dir() else []
        self._stale = self._earlier_outputs(entries)
        _refuse_inputs([directory / n for n in self.names | self._stale], inputs, "an output of this run")
        if entries and not force:
            shown = ", ".join(entries[:SHOWN_ENTRIES]) + (", ..." if len(entries) > SHOWN_ENTRIES else "")
            raise OutputError(
                f"{directory}: not empty ({shown}); choose a new directory or pass --force to replace"
                " what an earlier run wrote there"
            )

    def _earlier_outputs(self, entries: list[str]) -> frozenset[str]:
        """What `--force` removes: the manifest's files, this command's names, unfinished files."""
        listed: set[str] = set()
        manifest = self.directory / MANIFEST
        with contextlib.suppress(OSError, ValueError, TypeError, AttributeError):
            listed = {Path(name).name for name in json.loads(manifest.read_text())["files"]}
        present = set(entries)
        unfinished = {n for n in present if n.startswith(TEMPORARY_PREFIX)}
        return frozenset((listed | self.names | unfinished | {MANIFEST}) & present)

    def path(self, name: str) -> Path:
        """The temporary file to write output `name` to (renamed to `name` by `commit`)."""
        if name not in self.names:
            raise ValueError(f"{self.command}: {name} is not one of its outputs")
        if not self._created:
            self._created = not self.directory.exists()
            self.directory.mkdir(parents=True, exist_ok=True)
        temporary = self.directory / f"{TEMPORARY_PREFIX}{os.getpid()}-{name}"
        self._written[name] = temporary
        return temporary

    def final(self, name: str) -> Path:
        """Where output `name` will be once committed (for reports written before the commit)."""
        return self.directory / name

    def commit(self) -> list[Path]:
        """Rename the outputs into place, then remove an earlier run's others; returns the outputs."""
        done = []
        for name, temporary in self._written.items():
            if temporary.exists():
                os.replace(temporary, self.final(name))
                done.append(self.final(name))
        kept = {p.name for p in done}
        for stale in self._stale - kept - {MANIFEST}:
            (self.directory / stale).unlink(missing_ok=True)
        if done:
            manifest = self.directory / f"{TEMPORARY_PREFIX}{os.getpid()}-{MANIFEST}"
            manifest.write_text(json.dumps({"command": self.command, "files": sorted(kept)}, indent=2))
            os.replace(manifest, self.directory / MANIFEST)
        self.committed = done
        return done

    def discard(self) -> None:
        for temporary in self._written.values():
            temporary.unlink(missing_ok=True)
        if self._created:
            with contextlib.suppress(OSError):
                self.directory.rmdir()  # only if nothing else came to be there meanwhile

    def __enter__(self) -> OutputDir:
        return self

    def __exit__(
        self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if kind is None:
            self.commit()
        else:
            self.discard()


@contextlib.contextmanager
def output_dir(
    directory: Path | None, command: str, names: Iterable[str], inputs: Iterable[Path], force: bool
) -> Iterator[OutputDir | None]:
    """`OutputDir` for an optional `--out` (None without one)."""
    if directory is None:
        yield None
        return
    with OutputDir(directory, command, names, inputs, force) as out:
        yield out
