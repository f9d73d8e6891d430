"""Reading logs of any python-can format; a malformed record costs that record only."""

from __future__ import annotations

import contextlib
import gc
import gzip
import threading
from pathlib import Path

import can
import can.io.mf4
import pytest

from ecu_runtime.can.contract import ContractError, load_contract
from ecu_runtime.replay import log_reader
from ecu_runtime.replay.log_file import LogFileError
from ecu_runtime.replay.log_reader import read_log, read_with_contract
from ecu_runtime.replay.log_writer import write_log


def frames(n: int = 30) -> list[can.Message]:
    return [
        can.Message(
            timestamp=1000.0 + 0.01 * i,
            arbitration_id=0xC0 + i % 3,
            data=bytes([i % 256] * 8),
            is_extended_id=False,
        )
        for i in range(n)
    ]


def write(path: Path, messages: list[can.Message]) -> Path:
    with can.Logger(path) as writer:
        for msg in messages:
            writer.on_message_received(msg)
    return path


def corrupt_line(path: Path, index: int, garbage: str) -> None:
    """Cut line `index` in half and put a garbage line after it."""
    lines = path.read_text().splitlines(keepends=True)
    lines[index] = lines[index][: len(lines[index]) // 2] + "\n"
    lines.insert(index + 1, garbage)
    path.write_text("".join(lines))


@pytest.mark.parametrize("suffix", [".log", ".asc", ".csv", ".trc", ".blf"])
def test_every_format_round_trips(tmp_path: Path, suffix: str):
    original = frames()
    contents = read_log(write(tmp_path / f"x{suffix}", original))
    assert [(m.arbitration_id, bytes(m.data)) for m in contents.frames] == [
        (m.arbitration_id, bytes(m.data)) for m in original
    ]
    span = contents.frames[-1].timestamp - contents.frames[0].timestamp  # .asc, .blf: relative times
    assert span == pytest.approx(original[-1].timestamp - original[0].timestamp, abs=1e-5)
    assert contents.skipped_count == 0 and contents.truncated is None


@pytest.mark.parametrize("suffix", [".log", ".asc", ".csv"])
def test_a_malformed_line_loses_only_itself(tmp_path: Path, suffix: str):
    path = write(tmp_path / f"x{suffix}", frames())
    lines = path.read_text().splitlines()
    middle = len(lines) // 2
    corrupt_line(path, middle, "(12.5) vcan0 1C0#ZZ,garbage\n")
    contents = read_log(path)
    assert len(contents.frames) == 29
    if suffix != ".asc":  # python-can's ASC reader skips unparseable lines silently itself
        assert contents.skipped_count >= 1
        assert contents.skipped[0].where.startswith("line ")


def test_candump_line_errors_are_reported_with_line_and_text(tmp_path: Path):
    path = write(tmp_path / "x.log", frames(5))
    with path.open("a") as log:
        log.write("(1000.100000) vcan0 0C1#0G\n(1000.110000) vcan0\n")
    for msg in frames(3):
        msg.timestamp += 1.0
        with path.open("a") as log:
            log.write(f"({msg.timestamp:f}) vcan0 {msg.arbitration_id:03X}#{msg.data.hex()}\n")
    contents = read_log(path)
    assert len(contents.frames) == 8
    assert [s.where for s in contents.skipped] == ["line 6", "line 7"]
    assert contents.skipped[0].text == "(1000.100000) vcan0 0C1#0G"
    assert "ValueError" in contents.skipped[0].error


def test_gzipped_log_is_read(tmp_path: Path):
    plain = write(tmp_path / "x.log", frames())
    packed = tmp_path / "x.log.gz"
    packed.write_bytes(gzip.compress(plain.read_bytes()))
    assert len(read_log(packed).frames) == 30


def test_corrupt_blf_keeps_the_frames_before_the_damage(tmp_path: Path):
    path = write(tmp_path / "x.blf", frames(20_000))  # several compressed containers
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2] + b"\x00garbage" * 8 + data[len(data) // 2 :])
    contents = read_log(path)
    assert 0 < len(contents.frames) < 20_000
    assert contents.truncated.frames == len(contents.frames)
    assert len(data) // 3 < contents.truncated.at_byte < len(data)  # the damaged container's end
    assert "unreadable" in contents.truncated.reason


def test_frames_out_of_order_are_sorted_by_time(tmp_path: Path):
    shuffled = frames(6)
    shuffled[2], shuffled[4] = shuffled[4], shuffled[2]
    path = tmp_path / "x.log"
    path.write_text(
        "".join(f"({m.timestamp:f}) vcan0 {m.arbitration_id:03X}#{m.data.hex()}\n" for m in shuffled)
    )
    contents = read_log(path)
    assert contents.reordered == 2  # 4, 3, 2: two steps back
    times = [m.timestamp for m in contents.frames]
    assert times == sorted(times)


def test_unknown_format_and_missing_file_are_clear_errors(tmp_path: Path):
    (tmp_path / "x.xyz").write_text("")
    with pytest.raises(LogFileError, match=r"x\.xyz: unknown log format \.xyz"):
        read_log(tmp_path / "x.xyz")
    with pytest.raises(FileNotFoundError, match="no such log file"):
        read_log(tmp_path / "missing.log")


def test_the_log_is_read_with_the_contract_and_either_ones_error_reaches_the_caller(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
):
    """Also without the cyclic collector (its full collections would cost more than the read of a
    long log), which is back on afterwards, after an error too; nothing is left for it to free."""
    path = write(tmp_path / "x.log", frames())
    collecting: list[bool] = []
    monkeypatch.setattr(log_reader, "read_log", lambda p: collecting.append(gc.isenabled()) or read_log(p))
    gc.collect()
    log, db = read_with_contract(path)
    assert gc.collect() == 0, "objects only the cyclic collector could free"
    assert collecting == [False] and gc.isenabled()
    assert log.table == read_log(path).table
    assert [m.name for m in db.messages] == [m.name for m in load_contract().messages]
    with pytest.raises(ContractError, match="not found"):
        read_with_contract(path, tmp_path / "missing.dbc")
    with pytest.raises(FileNotFoundError, match="no such log file"):
        read_with_contract(tmp_path / "missing.log")
    assert gc.isenabled()


def test_blf_keeps_frames_whose_channel_number_does_not_fit(tmp_path: Path):
    """python-can's BLF writer fails on "virtual-70000" (70000 does not fit BLF's 16-bit channel):
    such a frame goes on the default channel, the others keep their number, nothing is lost."""
    frames = [
        can.Message(
            timestamp=1.0 + k, arbitration_id=0x0C0, data=bytes([k]), is_extended_id=False, channel=name
        )
        for k, name in enumerate(["vcan0", "virtual-70000", "can3"])
    ]
    path = tmp_path / "channels.blf"
    assert write_log(path, frames) == 3
    back = read_log(path).frames
    assert [bytes(m.data) for m in back] == [b"\x00", b"\x01", b"\x02"]
    assert [m.channel for m in back] == [0, 0, 3]
    assert frames[1].channel == "virtual-70000"  # the caller's frame is not changed


TEXT_SUFFIXES = (".log", ".asc", ".csv", ".trc")
SUFFIXES = (*TEXT_SUFFIXES, ".blf")


def gzipped(path: Path) -> Path:
    packed = path.with_name(path.name + ".gz")
    packed.write_bytes(gzip.compress(path.read_bytes()))
    return packed


@pytest.mark.parametrize("suffix", [*SUFFIXES, *(s + ".gz" for s in SUFFIXES)])
def test_an_empty_file_is_refused_in_one_line_naming_it(tmp_path: Path, suffix: str):
    path = tmp_path / f"x{suffix}"
    path.write_bytes(gzip.compress(b"") if suffix.endswith(".gz") else b"")
    with pytest.raises(LogFileError, match=rf"^{path}: (empty file|nothing readable.*)$"):
        read_log(path)


@pytest.mark.parametrize("suffix", SUFFIXES)
@pytest.mark.parametrize("compressed", [False, True])
def test_a_file_that_is_no_log_of_its_format_is_refused_in_one_line(
    tmp_path: Path, suffix: str, compressed: bool
):
    path = tmp_path / f"x{suffix}"
    path.write_bytes(b"hello world\nthis is a note, not a CAN log\n")
    path = gzipped(path) if compressed else path
    with pytest.raises(LogFileError) as error:
        read_log(path)
    message = str(error.value)
    assert message.startswith(f"{path}: not a ") and "\n" not in message


def test_random_bytes_are_refused_as_blf_and_as_gzip(tmp_path: Path):
    noise = bytes(range(256)) * 20
    (tmp_path / "x.blf").write_bytes(noise)
    (tmp_path / "x.log.gz").write_bytes(noise)
    with pytest.raises(LogFileError, match=r"x\.blf: not a BLF file"):
        read_log(tmp_path / "x.blf")
    with pytest.raises(LogFileError, match=r"x\.log\.gz: not a gzip file"):
        read_log(tmp_path / "x.log.gz")


@pytest.mark.parametrize("suffix", TEXT_SUFFIXES)
def test_a_text_log_cut_inside_a_line_reads_the_lines_before_it(tmp_path: Path, suffix: str):
    """The cut line is not read at all (its half could parse as a shorter frame), the frames
    before it are, and the cut is reported with its line number and the frames before it."""
    path = write(tmp_path / f"x{suffix}", frames(30))
    lines = path.read_bytes().splitlines(keepends=True)
    cut_line = header_lines(lines, tmp_path / f"probe{suffix}") + 20  # inside the 21st frame's line
    path.write_bytes(b"".join(lines[:cut_line]) + lines[cut_line][: len(lines[cut_line]) // 2])
    contents = read_log(path)
    assert len(contents.frames) == 20
    assert [bytes(m.data) for m in contents.frames] == [bytes(m.data) for m in frames(20)]
    assert contents.truncated.as_dict() == {
        "at_line": cut_line + 1,
        "frames": 20,
        "reason": "the last line is incomplete",
    }


def header_lines(lines: list[bytes], probe: Path) -> int:
    """How many lines of a format's file come before its first frame."""
    for count in range(len(lines)):
        probe.write_bytes(b"".join(lines[: count + 1]))
        with contextlib.suppress(LogFileError):
            if read_log(probe).frames:
                return count
    raise AssertionError("no frame in the file")


def test_a_gzip_stream_that_ends_early_is_read_to_its_last_whole_line(tmp_path: Path):
    plain = write(tmp_path / "x.log", frames(3000))
    packed = gzipped(plain).read_bytes()
    cut = tmp_path / "cut.log.gz"
    cut.write_bytes(packed[: len(packed) // 2])
    contents = read_log(cut)
    n = len(contents.frames)
    assert 0 < n < 3000
    assert [bytes(m.data) for m in contents.frames] == [bytes(m.data) for m in frames(n)]
    assert contents.truncated.at_line == n + 1 and contents.truncated.frames == n
    assert "gzip stream ends early" in contents.truncated.reason


def test_a_blf_file_cut_inside_an_object_reads_the_objects_before_it(tmp_path: Path):
    """python-can's reader takes a cut container's compressed tail as the end of the file and
    says nothing; here the cut is found from the objects' sizes and reported by offset."""
    path = tmp_path / "x.blf"
    writer = can.BLFWriter(path, max_container_size=2000)  # many small containers
    for msg in frames(1000):
        writer.on_message_received(msg)
    writer.stop()
    data = path.read_bytes()
    path.write_bytes(data[: len(data) * 2 // 3])
    contents = read_log(path)
    n = len(contents.frames)
    assert 500 < n < 700
    assert [bytes(m.data) for m in contents.frames] == [bytes(m.data) for m in frames(n)]
    truncated = contents.truncated.as_dict()
    assert set(truncated) == {"at_byte", "frames", "reason"} and truncated["frames"] == n
    assert truncated["at_byte"] < len(data) * 2 // 3 and "incomplete" in truncated["reason"]


def test_a_log_that_ends_with_a_whole_record_is_not_truncated(tmp_path: Path):
    for suffix in SUFFIXES:
        path = write(tmp_path / f"x{suffix}", frames(50))
        assert read_log(path).truncated is None
        assert read_log(gzipped(path)).truncated is None


def test_mf4_without_its_reader_package_names_the_extra(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    monkeypatch.setattr(can.io.mf4, "asammdf", None)  # what python-can's reader sees without it
    (tmp_path / "x.mf4").write_bytes(b"MDF     4.10    ")
    with pytest.raises(
        LogFileError, match=r"x\.mf4: reading ASAM MDF4 needs asammdf: pip install 'ecu-runtime\[mdf\]'"
    ):
        read_log(tmp_path / "x.mf4")


def test_an_mf4_that_is_no_mdf_is_a_one_line_error(tmp_path: Path):
    (tmp_path / "x.mf4").write_bytes(b"not an mdf file at all")
    with pytest.raises(LogFileError, match=r"x\.mf4: not a ASAM MDF4 log: MdfException"):
        read_log(tmp_path / "x.mf4")


@pytest.mark.parametrize("suffix", TEXT_SUFFIXES)
def test_a_file_of_headers_only_is_refused_and_not_read_for_ever(tmp_path: Path, suffix: str):
    """python-can's TRC reader raises from its header scan at the end of such a file every time
    it is restarted: the reader must see that nothing is left instead of restarting it again."""
    path = write(tmp_path / f"x{suffix}", [])
    outcome: list[BaseException | None] = []

    def read() -> None:
        try:
            read_log(path)
            outcome.append(None)
        except LogFileError as exc:
            outcome.append(exc)

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    reader.join(timeout=20)
    assert not reader.is_alive(), "the reader loops on a file without frames"
    assert isinstance(outcome[0], LogFileError) and str(outcome[0]).startswith(f"{path}: ")
