"""The diesel engine over CAN FD and an XCP master against `ecu-runtime run` on vcan0, one run.

`hil-sim --fd` plays the Chapter 4 engine (knock frames on CAN FD, the ECU fuels it); the ECU
runs both tasks and serves XCP on 0x7E0/0x7E1 with a key file. The master is pyxcp (configured
in code), the A2L is the one `ecu-runtime a2l` writes, the addresses are read from it. Checks:
one ECU_KNOCK per combustion cycle, valid; XCP connect, GET_ID, locked until unlocked, a
parameter read at its A2L address, a write that changes the running loop (open-loop λ 2.9 → 2.5
makes PhiCommand 0.4), an out-of-range write refused with the value unchanged, BUILD_CHECKSUM,
a DAQ list streaming α̂ at the 25 ms event (set up with pyxcp, its DTOs read off the bus),
`ecu-runtime cal measure` recording step and knock signals to MDF4 as a process of its own, and
after a restart of the ECU the persisted value.
"""

from __future__ import annotations

import bisect
import itertools
import json
import re
import signal
import struct
import subprocess
import sys
import time
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import can
import cantools
import pytest
from asammdf import MDF
from pyxcp.master import Master
from pyxcp.types import XcpResponseError

from ecu_runtime.cli.main import main as ecu_runtime_cli  # the user's a2l command
from ecu_runtime.xcp.client import pyxcp_config
from tests.vcan.conftest import CHANNEL, is_frame_of
from tests.vcan.test_hil_two_processes import START_TIMEOUT_S, parse_candump, start, wait_for, wait_or_explain
from tests.vcan.test_vcan_can_utils import CandumpLog

ROOT = Path(__file__).resolve().parents[2]
DBC = cantools.database.load_file(ROOT / "dbc" / "engine.dbc")
SECRET = bytes(range(32))
LAMBDA = "references.open_loop_lambda"
ERR_OUT_OF_RANGE = 0x22
ERR_ACCESS_LOCKED = 0x25
XCP_RESPONSE_ID = 0x7E1
OPEN_LOOP = 1
ENGINE_DURATION_S = 3600.0
MIN_VALID_KNOCK_FRACTION = 0.8
"""Of the cycles sent, answered with a complete window (see the test)."""
INJECTOR_CMD = DBC.get_message_by_name("INJECTOR_CMD")
ALPHA_HAT_LSB = DBC.get_message_by_name("ECU_STATUS").get_signal_by_name("AlphaHat").scale


@dataclass
class Session:
    frames: list[tuple[float, int, bytes]] = field(default_factory=list)
    marks: dict[str, float] = field(default_factory=dict)
    results: dict[str, object] = field(default_factory=dict)

    def of(self, name: str, since: float = 0.0, until: float = float("inf")) -> list[tuple[float, dict]]:
        message = DBC.get_message_by_name(name)
        return [
            (t, message.decode(d, decode_choices=False))
            for t, i, d in self.frames
            if i == message.frame_id and since <= t < until and len(d) == message.length
        ]


def a2l_address(a2l: str, name: str) -> int:
    """ECU address of a CHARACTERISTIC (in its header) or MEASUREMENT (ECU_ADDRESS line)."""
    characteristic = re.search(
        rf"/begin CHARACTERISTIC {re.escape(name)} \"[^\"]*\" VALUE (0x[0-9A-F]+)", a2l
    )
    if characteristic:
        return int(characteristic.group(1), 16)
    measurement = re.search(rf"/begin MEASUREMENT {re.escape(name)} .*?ECU_ADDRESS (0x[0-9A-F]+)", a2l, re.S)
    assert measurement, name
    return int(measurement.group(1), 16)


def read_real(x: Master, address: int) -> float:
    x.setMta(address)
    return struct.unpack("<d", x.upload(8))[0]


def ecu_cmd(calibration: Path, key: Path, state: Path) -> list[str]:
    return [
        sys.executable, "-m", "ecu_runtime.cli.main", "run", "--interface", "socketcan", "--channel", CHANNEL,
        "--calibration", str(calibration), "--xcp-key-file", str(key), "--xcp-state-dir", str(state),
    ]  # fmt: skip


def vcan_master() -> Master:
    """pyxcp on vcan0 with this module's key; 5 s answer timeout for the emulated guest."""
    return Master("can", config=pyxcp_config("socketcan", CHANNEL, secret=SECRET, timeout_s=5.0))


def xcp_session(a2l: str) -> dict[str, object]:
    """The master's part: connect, identify, locked, unlock, read, write, refused write, checksum."""
    results: dict[str, object] = {}
    address = a2l_address(a2l, LAMBDA)
    with vcan_master() as x:
        x.connect()
        x.getCommModeInfo()
        results["id"] = x.identifier(1)
        try:
            x.setMta(address)
            x.download(bytes(6))  # one classic frame (MAX_CTO 8); pyxcp's push splits longer ones
            results["locked_error"] = None
        except XcpResponseError as exc:
            results["locked_error"] = int(exc.get_error_code())
        x.cond_unlock("CALPAG")
        results["read"] = read_real(x, address)
        results["write_at"] = time.time()
        x.push(address, 0, struct.pack("<d", 2.5))
        results["write_acked"] = time.time()  # on a starved guest, 1 s after sending was once too soon
        results["after_write"] = read_real(x, address)
        try:
            x.push(address, 0, struct.pack("<d", 3.5))
            results["out_of_range_error"] = None
        except XcpResponseError as exc:
            results["out_of_range_error"] = int(exc.get_error_code())
        results["after_refused"] = read_real(x, address)
        segment = re.search(
            r"/begin MEMORY_SEGMENT calibration .*?DATA RAM INTERN (0x[0-9A-F]+) (0x[0-9A-F]+)", a2l, re.S
        )
        assert segment
        base, size = int(segment.group(1), 16), int(segment.group(2), 16)
        x.setMta(base)
        results["checksum"] = x.buildChecksum(size).checksum
        x.setMta(base)
        results["image_crc"] = zlib.crc32(x.fetch(size))
    return results


def event_number(a2l: str, name: str) -> int:
    """Channel number of a DAQ EVENT of the A2L (`/begin EVENT "name" "short" number ...`)."""
    event = re.search(rf'/begin EVENT "{re.escape(name)}" "[^"]*" (\d+) DAQ', a2l)
    assert event, name
    return int(event.group(1))


def daq_session(a2l: str) -> dict[str, object]:
    """α̂ (FLOAT32) and the mode (UBYTE) on the 25 ms event, one ODT without timestamp, set up
    command by command with pyxcp; the DTOs are read from the bus's candump (pyxcp's own DAQ
    decoding is not needed for that, and its receive thread is the part that once crashed here)."""
    alpha, mode = a2l_address(a2l, "afr.alpha_hat"), a2l_address(a2l, "afr.mode")
    with vcan_master() as x:
        x.connect()
        x.getCommModeInfo()
        x.cond_unlock("DAQ")
        x.freeDaq()
        x.allocDaq(1)
        x.allocOdt(0, 1)
        x.allocOdtEntry(0, 0, 2)
        x.setDaqPtr(0, 0, 0)
        x.writeDaq(0xFF, 4, 0, alpha)
        x.writeDaq(0xFF, 1, 0, mode)
        x.setDaqListMode(0, 0, event_number(a2l, "task_25ms"), 1, 0)
        x.startStopDaqList(2, 0)  # select list 0
        started = time.time()
        x.startStopSynch(1)  # start the selected lists
        time.sleep(4.0)
        x.startStopSynch(0)  # stop all
        stopped = time.time()
    return {"daq_start": started, "daq_stop": stopped}


MEASURED = ("afr.alpha_hat", "afr.mode", "knock_result.cycle", "knock_result.mfb75_deg")
MEASURE_S = 3.0


def measure_process(work: Path, calibration: Path, key: Path) -> dict[str, object]:
    """`ecu-runtime cal measure` for MEASURE_S, the file it wrote read back with asammdf. The
    faulthandler names where it was if it crashes (it once ended by SIGSEGV in the emulated guest)."""
    output = work / "meas.mf4"
    started = time.time()
    done = subprocess.run(
        [sys.executable, "-X", "faulthandler", "-m", "ecu_runtime.cli.main", "cal", "measure",
         "--interface", "socketcan", "--channel", CHANNEL, "--calibration", str(calibration),
         "--key-file", str(key), "--timeout", "5", "--signals", ",".join(MEASURED),
         "--duration", str(MEASURE_S), "-o", str(output), "--json"],
        check=False, cwd=ROOT, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    result: dict[str, object] = {"returncode": done.returncode, "stderr": done.stderr[-2000:]}
    result.update(started=started, stopped=time.time())
    if done.returncode != 0:
        return result
    result["summary"] = json.loads(done.stdout)
    with MDF(output) as mdf:
        result["groups"] = [g.channel_group.acq_name for g in mdf.groups]
        for name in MEASURED:
            signal = mdf.get(name, raw=True)
            result[name] = {
                "unit": signal.unit,
                "t": signal.timestamps.tolist(),
                "values": signal.samples.tolist(),
                "texts": [bytes(t).decode() for t in mdf.get(name).samples] if name == "afr.mode" else [],
            }
    return result


def read_after_restart(a2l: str) -> dict[str, object]:
    with vcan_master() as x:
        x.connect()
        return {"after_restart": read_real(x, a2l_address(a2l, LAMBDA))}


def wait_for_open_loop(timeout_s: float) -> float:
    """Wall time of the first INJECTOR_CMD in OPEN_LOOP (a restarted ECU starts in INIT, and in the
    emulated guest it takes seconds until its inputs are valid)."""
    message = DBC.get_message_by_name("INJECTOR_CMD")
    flt = [{"can_id": message.frame_id, "can_mask": 0x7FF, "extended": False}]
    deadline = time.monotonic() + timeout_s
    with can.Bus(interface="socketcan", channel=CHANNEL, can_filters=flt) as bus:
        while (left := deadline - time.monotonic()) > 0:
            msg = bus.recv(timeout=left)
            if (
                is_frame_of(msg, message.frame_id)
                and message.decode(msg.data, decode_choices=False)["Mode"] == OPEN_LOOP
            ):
                return time.time()
    raise AssertionError(f"the restarted ECU did not reach OPEN_LOOP within {timeout_s} s")


def log_tails(work: Path, lines: int = 25) -> str:
    return "".join(
        f"\n--- {log.name}:\n" + "\n".join(log.read_text(errors="replace").splitlines()[-lines:])
        for log in sorted(work.glob("*.log"))
        if not log.name.startswith("candump")
    )


def as_master(action: str, a2l_path: Path) -> dict[str, object]:
    """Run one master session in its own process (pyxcp's receive thread crashed this process
    once in the emulated guest; isolated, a crash is a failed check, not a lost suite)."""
    done = subprocess.run(
        [sys.executable, "-m", "tests.vcan.test_knock_and_xcp_processes", action, str(a2l_path)],
        check=False,
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert done.returncode == 0, f"XCP master {action} exited {done.returncode}: {done.stderr[-2000:]}"
    return json.loads(done.stdout.splitlines()[-1])


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Session]:
    work = tmp_path_factory.mktemp("knock-xcp")
    calibration = work / "diesel_biodiesel.toml"
    calibration.write_text((ROOT / "calibrations" / "diesel_biodiesel.toml").read_text())
    key = work / "xcp.key"
    key.write_text(SECRET.hex())
    a2l_path = work / "ecu.a2l"
    assert ecu_runtime_cli(["a2l", "--calibration", str(calibration), "-o", str(a2l_path)]) == 0
    session = Session()
    candump = CandumpLog(work)
    ecu = start(ecu_cmd(calibration, key, work), work / "ecu.log")
    # the scenario's own 60 s end before the XCP sessions and the restart do in the emulated guest
    # (4-5 minutes): the engine runs until it is stopped
    engine = start(
        [sys.executable, "-m", "hil_sim.cli", "--interface", "socketcan", "--channel", CHANNEL, "--fd",
         "--scenario", "diesel-blend-switch", "--duration", str(ENGINE_DURATION_S)],
        work / "engine.log",
    )  # fmt: skip
    try:
        session.marks["knock_up"] = wait_or_explain(
            DBC.get_message_by_name("ECU_KNOCK").frame_id, work / "ecu.log", work / "engine.log"
        )
        time.sleep(8.0)
        session.marks["knock_until"] = time.time()
        session.results.update(as_master("session", a2l_path))
        session.marks["write"] = float(session.results["write_at"])  # type: ignore[arg-type]
        session.marks["write_acked"] = float(session.results["write_acked"])  # type: ignore[arg-type]
        session.results.update(as_master("daq", a2l_path))
        session.results["measure"] = measure_process(work, calibration, key)
        if session.results["measure"]["returncode"] < 0:  # type: ignore[index, operator]
            # killed by a signal: pyxcp's receive thread once crashed (SIGSEGV) in the emulated
            # guest; measure again and let the test report the crash with its traceback
            crashed = session.results["measure"]
            (work / "meas.mf4").unlink(missing_ok=True)
            session.results["measure"] = {**measure_process(work, calibration, key), "crashed": crashed}
        time.sleep(2.0)
        session.marks["restart"] = time.time()
        ecu.send_signal(signal.SIGTERM)
        ecu.wait(60)
        ecu = start(ecu_cmd(calibration, key, work), work / "ecu2.log")
        session.marks["restarted"] = wait_for(
            DBC.get_message_by_name("INJECTOR_CMD").frame_id, START_TIMEOUT_S
        )
        try:
            session.marks["open_loop_again"] = wait_for_open_loop(START_TIMEOUT_S)
        except AssertionError as exc:  # say why: the guest's temporary files are gone afterwards
            raise AssertionError(f"{exc}; engine exit status {engine.poll()}{log_tails(work)}") from None
        session.results.update(as_master("after-restart", a2l_path))
        time.sleep(2.0)
        session.marks["end"] = time.time()
    finally:
        for proc in (ecu, engine):
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
                try:
                    proc.wait(30)
                except subprocess.TimeoutExpired:
                    proc.kill()
        session.frames = parse_candump(candump.stop())
    session.results["log"] = [
        json.loads(line) for line in (work / "ecu.log").read_text().splitlines() if line[:1] == "{"
    ]
    yield session


def test_every_combustion_cycle_gets_an_ecu_knock_result(run: Session, report_figure) -> None:
    since, until = run.marks["knock_up"], run.marks["knock_until"]
    # from the ECU's first answer on: cycles sent while its process was still starting have no answer
    cycles = {v["CycleCounter"] for _, v in run.of("CRANK_SYNC", since, until - 0.5)}
    results = {v["CycleCounter"]: v for _, v in run.of("ECU_KNOCK", since - 0.1, until)}
    # 12.5 cycles/s at 1500 rpm natively; the emulated guest runs the engine model slower than
    # real time (27 cycles in 8 s measured), so judge every cycle that was sent
    assert len(cycles) >= 10
    answered = [c for c in cycles if c in results]
    valid = [c for c in answered if results[c]["KnockValid"] == 1]
    report_figure(f"knock over CAN FD: {len(answered)}/{len(cycles)} cycles answered, {len(valid)} valid")
    assert len(answered) == len(cycles)
    # A window the ECU did not get whole is answered as lost, never with a result: under a loaded
    # emulated CPU its process can stall long enough for frames to go missing before it reads them
    # (all valid in six fresh-clone runs, 30-31 cycles each; 17 of 19 in one whose host load gave
    # the two-process test 93 overruns instead of 1-9).
    lost = [c for c in answered if results[c]["KnockValid"] == 0]
    assert all(results[c]["Mfb75Detected"] == 0 for c in lost)
    assert len(valid) >= MIN_VALID_KNOCK_FRACTION * len(cycles)


def test_xcp_connects_identifies_and_is_locked_until_unlocked(run: Session) -> None:
    assert str(run.results["id"]).startswith("ecu_runtime_")
    assert run.results["locked_error"] == ERR_ACCESS_LOCKED


def test_a_parameter_reads_and_a_write_changes_the_running_loop(run: Session) -> None:
    assert run.results["read"] == 2.9
    assert run.results["after_write"] == 2.5
    write = run.marks["write"]
    before = run.of("INJECTOR_CMD", write - 2.0, write)
    acked = run.marks["write_acked"]
    after = run.of("INJECTOR_CMD", acked + 1.0, acked + 3.0)
    assert before and before[-1][1]["PhiCommand"] == pytest.approx(1 / 2.9, abs=2e-4)
    assert after and {round(v["PhiCommand"], 4) for _, v in after} == {0.4}


def test_an_out_of_range_write_is_refused_and_the_value_unchanged(run: Session) -> None:
    assert run.results["out_of_range_error"] == ERR_OUT_OF_RANGE
    assert run.results["after_refused"] == 2.5


def test_build_checksum_matches_the_uploaded_image(run: Session) -> None:
    assert run.results["checksum"] == run.results["image_crc"]


def test_a_daq_list_streams_alpha_at_the_25_ms_event(run: Session, report_figure) -> None:
    start, stop = float(run.results["daq_start"]), float(run.results["daq_stop"])  # type: ignore[arg-type]
    window = [(t, d) for t, i, d in run.frames if i == XCP_RESPONSE_ID and start - 0.1 < t < stop + 0.1]
    dtos = [(t, d) for t, d in window if d[:1] == b"\0"]  # PID 0; responses start with 0xFF
    periods = sorted(b[0] - a[0] for a, b in itertools.pairwise(dtos))
    report_figure(
        f"DAQ: {len(dtos)} DTOs in {stop - start:.1f} s, median period "
        f"{1e3 * periods[len(periods) // 2]:.1f} ms"
        if periods
        else "DAQ: no DTO"
    )
    # one DTO per release the ECU ran (each sends INJECTOR_CMD, then fires the event), from the
    # start to the stop; the emulated guest skips releases now and then (overruns; a CI run on a
    # slow host saw 57 DTOs in the 4 s, median period 43 ms), so the releases, not the clock, set
    # the count
    commands = [(t, d) for t, i, d in run.frames if i == INJECTOR_CMD.frame_id]
    released = sum(1 for t, _ in commands if dtos and dtos[0][0] - 0.02 <= t <= dtos[-1][0])
    ran = f"{released} releases ran (INJECTOR_CMD) from the first DTO to the last"
    assert len(dtos) >= 20 and dtos[0][0] < start + 0.5 and dtos[-1][0] > stop - 0.5, ran
    assert abs(len(dtos) - released) <= 2, ran
    assert all(len(d) == 6 for _, d in dtos)  # PID, FLOAT32 α̂, UBYTE mode: nothing padded
    # each one's command: the last before it (the step sends INJECTOR_CMD, then the DTO, on one
    # thread, so the next release's command cannot come between them); a step that stalls past the
    # next release after its command skips that release, so the gap is no bound on the DTO's lag
    index = [bisect.bisect_left(commands, (t,)) - 1 for t, _ in dtos]
    before = [commands[i] for i in index]
    lags_ms = [1e3 * (t - c) for (t, _), (c, _) in zip(dtos, before, strict=True)]
    lag_text = f"one DTO per release after its command; lags up to {max(lags_ms):.1f} ms"
    assert index[0] >= 0 and len(set(index)) == len(index), lag_text
    # the α̂ streamed is the one ECU_STATUS reports for the same release: the DAQ event runs after
    # the status task, so the DTO that follows a status frame within half a period is its release's
    # (α̂ moves by up to 1.7 % in half a second, so a range check between releases proves nothing)
    streamed = [(t, struct.unpack_from("<f", d, 1)[0]) for t, d in dtos]
    pairs = [
        (v["AlphaHat"], next((a for u, a in streamed if t <= u < t + 0.0125), None))
        for t, v in run.of("ECU_STATUS", dtos[0][0], dtos[-1][0])
    ]
    paired = [(reported, sent) for reported, sent in pairs if sent is not None]
    assert len(paired) >= 0.9 * len(pairs) > 0
    assert all(abs(reported - sent) <= ALPHA_HAT_LSB for reported, sent in paired), paired
    # the mode streamed is the one the same release sent in INJECTOR_CMD just before its DAQ event
    sent_before = [INJECTOR_CMD.decode(d, decode_choices=False)["Mode"] for _, d in before]
    assert [d[5] for _, d in dtos] == sent_before


def test_cal_measure_records_step_and_knock_signals_on_the_ecus_clock(run: Session, report_figure) -> None:
    measured: dict = run.results["measure"]  # type: ignore[assignment]
    assert measured["returncode"] == 0, measured["stderr"]
    assert measured["groups"] == ["task_25ms", "knock_cycle"]
    alpha, mode, cycle, mfb75 = (measured[name] for name in MEASURED)
    assert (alpha["unit"], mfb75["unit"]) == ("-", "deg")
    steps_ms = [1e3 * (b - a) for a, b in itertools.pairwise(alpha["t"])]
    crashed = measured.get("crashed")
    crash = "" if crashed is None else " ".join(crashed["stderr"].split())[-500:]
    report_figure(
        f"cal measure: {len(alpha['t'])} step samples, {len(cycle['t'])} knock samples in {MEASURE_S} s;"
        f" {sum(1 for s in steps_ms if s > 37.5)} gaps on the ECU's clock"
        + ("" if crashed is None else f"; a first run was killed by signal {-crashed['returncode']}: {crash}")
    )
    # the ECU's clock: a release every 25 ms, one skipped now and then in the emulated guest
    assert len(steps_ms) >= 40 and all(s > 0 for s in steps_ms)
    assert all(abs(s - 25 * round(s / 25)) < 0.002 for s in steps_ms), steps_ms
    assert sorted(steps_ms)[len(steps_ms) // 2] == pytest.approx(25.0, abs=0.002)
    # each knock sample is the result the ECU sent in ECU_KNOCK for the same combustion cycle
    since, until = float(measured["started"]), float(measured["stopped"])
    sent = {v["CycleCounter"]: (t, v) for t, v in run.of("ECU_KNOCK", since, until)}
    assert len(cycle["values"]) >= 3 and cycle["values"] == sorted(set(cycle["values"]))
    for number, angle in zip(cycle["values"], mfb75["values"], strict=True):
        _, result = sent[number % 4096]
        if result["Mfb75Detected"]:
            assert angle == pytest.approx(result["Mfb75Angle"], abs=0.05)
    # the α̂ of the ECU_STATUS frames sent while it measured (from the first knock sample's ECU_KNOCK
    # to the last's) is the α̂ recorded
    first, last = sent[cycle["values"][0] % 4096][0], sent[cycle["values"][-1] % 4096][0]
    reported = [v["AlphaHat"] for _, v in run.of("ECU_STATUS", first, last)]
    assert reported and all(min(abs(r - a) for a in alpha["values"]) <= ALPHA_HAT_LSB for r in reported)
    # the modes as the A2L's verbal table names them, each one INJECTOR_CMD carried meanwhile (a
    # starved guest drops to LIMP and back now and then)
    names = {code: str(name) for code, name in INJECTOR_CMD.get_signal_by_name("Mode").choices.items()}
    assert mode["texts"] == [names[code] for code in mode["values"]]
    assert set(mode["values"]) <= {v["Mode"] for _, v in run.of("INJECTOR_CMD", first, last)}


def test_the_accepted_value_is_persisted_across_a_restart(run: Session) -> None:
    assert run.results["after_restart"] == 2.5
    after = run.of("INJECTOR_CMD", run.marks["open_loop_again"], run.marks["end"])
    open_loop = [v["PhiCommand"] for _, v in after if v["Mode"] == OPEN_LOOP]
    assert open_loop, f"no open-loop command after the restart: modes {sorted({v['Mode'] for _, v in after})}"
    assert open_loop == pytest.approx([0.4] * len(open_loop), abs=2e-4)


if __name__ == "__main__":  # one master session, run by `as_master` in its own process
    action, a2l_file = sys.argv[1], Path(sys.argv[2])
    text = a2l_file.read_text()
    sessions = {"session": xcp_session, "daq": daq_session, "after-restart": read_after_restart}
    print(json.dumps(sessions[action](text)))
