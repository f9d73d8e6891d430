"""Command outputs never lose a file: refused paths, temporary names, earlier runs' files."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from ecu_runtime.console.outputs import MANIFEST, OutputDir, OutputError, OutputFile, partial_name

NAMES = ("metrics.json", "afr.png", "knock.png")


def contents(directory: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(directory.iterdir())}


def run(
    directory: Path, written: dict[str, bytes], force: bool = False, inputs: tuple[Path, ...] = ()
) -> None:
    with OutputDir(directory, "sim", NAMES, inputs, force) as out:
        for name, data in written.items():
            out.path(name).write_bytes(data)


def test_a_new_directory_gets_the_outputs_and_a_manifest(tmp_path: Path):
    out = tmp_path / "new" / "run"
    run(out, {"metrics.json": b"{}", "afr.png": b"png"})
    assert contents(out).keys() == {"metrics.json", "afr.png", MANIFEST}
    assert json.loads((out / MANIFEST).read_text()) == {
        "command": "sim",
        "files": ["afr.png", "metrics.json"],
    }


def test_a_directory_that_holds_files_is_refused_without_force_and_left_alone(tmp_path: Path):
    (tmp_path / "notes.txt").write_text("mine")
    (tmp_path / "afr.png").write_bytes(b"earlier")
    before = contents(tmp_path)
    with pytest.raises(OutputError, match=r"not empty \(afr\.png, notes\.txt\).*--force"):
        run(tmp_path, {"afr.png": b"new"})
    assert contents(tmp_path) == before


def test_force_replaces_an_earlier_runs_outputs_keeps_other_files_and_leaves_nothing_stale(tmp_path: Path):
    """An earlier (diesel) run wrote knock.png; the new (gasoline) run writes none: it must not be
    left beside the new plots. The user's own file stays."""
    run(tmp_path, {"metrics.json": b"old", "afr.png": b"old", "knock.png": b"old"})
    (tmp_path / "notes.txt").write_text("mine")
    run(tmp_path, {"metrics.json": b"new", "afr.png": b"new"}, force=True)
    assert contents(tmp_path) == {
        "afr.png": b"new",
        "metrics.json": b"new",
        "notes.txt": b"mine",
        MANIFEST: (tmp_path / MANIFEST).read_bytes(),
    }


def test_force_also_clears_the_named_outputs_of_a_directory_without_manifest(tmp_path: Path):
    (tmp_path / "knock.png").write_bytes(b"of an older version")
    run(tmp_path, {"afr.png": b"new"}, force=True)
    assert not (tmp_path / "knock.png").exists()


def test_a_run_that_fails_leaves_the_directory_as_it_was(tmp_path: Path):
    run(tmp_path, {"metrics.json": b"old", "afr.png": b"old"})
    before = contents(tmp_path)
    with pytest.raises(RuntimeError), OutputDir(tmp_path, "sim", NAMES, (), True) as out:
        out.path("metrics.json").write_bytes(b"half")
        raise RuntimeError("the run failed")
    assert contents(tmp_path) == before


def test_a_failed_run_into_a_new_directory_leaves_no_directory(tmp_path: Path):
    with pytest.raises(RuntimeError), OutputDir(tmp_path / "new", "sim", NAMES, (), False) as out:
        out.path("afr.png").write_bytes(b"half")
        raise RuntimeError("the run failed")
    assert not (tmp_path / "new").exists()


def test_until_the_commit_the_outputs_stand_under_temporary_names_with_their_extension(tmp_path: Path):
    with OutputDir(tmp_path, "replay", ("replay.log",), (), False) as out:
        temporary = out.path("replay.log")
        temporary.write_text("(0.0) vcan0 0C0#00\n")
        assert temporary.suffix == ".log" and temporary.name != "replay.log"
        assert not (tmp_path / "replay.log").exists()
    assert (tmp_path / "replay.log").read_text() == "(0.0) vcan0 0C0#00\n" and not temporary.exists()


@pytest.mark.parametrize("force", [False, True])
def test_an_output_or_an_earlier_output_that_is_an_input_is_refused(tmp_path: Path, force: bool):
    run(tmp_path, {"metrics.json": b"{}"})
    source = tmp_path / "metrics.json"  # say, an input of the next command
    with pytest.raises(OutputError, match="is this command's input"):
        OutputDir(tmp_path, "sim", NAMES, [source], force)
    other = tmp_path / "elsewhere"
    other.mkdir()
    link = other / "link.json"
    link.symlink_to(source)
    with pytest.raises(OutputError, match="is this command's input"):
        OutputDir(tmp_path, "sim", NAMES, [link], force)
    assert source.read_bytes() == b"{}"


def test_an_input_beside_the_outputs_that_no_output_touches_is_fine(tmp_path: Path):
    (tmp_path / "rig.log").write_text("x")
    run(tmp_path, {"afr.png": b"png"}, force=True, inputs=(tmp_path / "rig.log",))
    assert (tmp_path / "rig.log").read_text() == "x"


def test_an_output_file_that_exists_is_refused_unless_forced(tmp_path: Path):
    path = tmp_path / "rig.log"
    path.write_text("ten thousand frames")
    with pytest.raises(OutputError, match=r"rig\.log: exists; .*--force"):
        OutputFile(path, force=False)
    output = OutputFile(path, force=True)
    output.partial.write_text("new")
    assert path.read_text() == "ten thousand frames"  # untouched until the new file is complete
    output.commit()
    assert path.read_text() == "new" and not output.partial.exists()


def test_an_unfinished_output_file_of_an_earlier_run_is_kept_unless_forced(tmp_path: Path):
    path = tmp_path / "rig.log"
    partial_name(path).write_text("what a killed recorder left")
    with pytest.raises(OutputError, match=r"rig\.partial\.log: is an earlier run's unfinished output"):
        OutputFile(path, force=False)


@pytest.mark.parametrize(
    ("name", "partial"),
    [("rig.log", "rig.partial.log"), ("rig.log.gz", "rig.partial.log.gz"), ("a.b.blf", "a.b.partial.blf")],
)
def test_a_partial_file_keeps_the_extensions_that_say_its_format(tmp_path: Path, name: str, partial: str):
    assert partial_name(tmp_path / name) == tmp_path / partial
