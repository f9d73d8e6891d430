"""Two processes on vcan0 in real time: `hil-sim` (the engine) against `ecu-runtime run`.

One run serves every check (the processes take tens of seconds to start under emulation). The
observer here is a black box: it uses python-can, cantools, crccheck and the DBC only, never the
runtime's internals, and judges the ECU by what is on the bus and in its log:

1. ECU started, then (once it sends) the engine with a 60 s scenario (fuel switch at 8 s,
   regenerations at ≈ 2-7 s and ≈ 35-41 s in lockstep); at 50 s the observer injects a burst of bad-checksum
   LAMBDA frames and, with `cansend`, a short LAMBDA and a bad-checksum one.
2. The engine process is killed: the ECU must go LIMP and keep sending; a new engine process is
   started and the ECU must recover.
3. `ip link set vcan0 down`, then up: the ECU must survive and resume.
4. SIGTERM: exit 0, a summary with the counters, a safe last command.
A `candump -l` of the whole run must decode with `cantools decode` and our DBC, and the run
recorded by the observer must replay offline like the live ECU.
"""

from __future__ import annotations

import itertools
import json
import math
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import can
import cantools
import numpy as np
import pytest
from crccheck.crc import Crc8SaeJ1850

from ecu_runtime.cli.main import main as replay_tool  # the user's replay command, not internals
from tests.vcan.conftest import CHANNEL, is_frame_of
from tests.vcan.test_vcan_can_utils import CandumpLog

ROOT = Path(__file__).resolve().parents[2]
DBC = cantools.database.load_file(ROOT / "dbc" / "engine.dbc")
SCENARIO = Path(__file__).resolve().parent / "scenarios" / "hil-vcan-60s.toml"
SHIPPED_CALIBRATION = ROOT / "calibrations" / "lean_burn_e85.toml"
START_TIMEOUT_S = 240.0  # a Python start under TCG emulation takes 15-35 s
MSG = {name: DBC.get_message_by_name(name) for name in ("INJECTOR_CMD", "ECU_STATUS", "HIL_TRUTH", "LAMBDA")}
SENSOR_MATCHED_V = 0.05
"""The Kalman measurement weight for the virtual engine's 5 % λ sensor (W/V = 20). The shipped
calibration keeps the paper's Table 3-2 (W/V = 2000, Kf = [4.05, 3.23, 0.65]), which trusts this
sensor so much that the closed loop passes ≈ 3× its noise into the command: the mean of λ = 1/Φ
then sits lean of the target (Jensen), by more than 0.03 in 11 of 40 regenerations of this
scenario in lockstep (seeds 1-20, max 0.057). With V = 0.05 (Kf = [0.27, 0.35, 0.19]) the same 40
are within 0.011. A deployment sets V for its sensor; this run does, through the calibration file."""
REGEN_LAMBDA_TOLERANCE = 0.03
"""|mean true λ − TargetLambda| over a regeneration after its first second: the required tracking."""
MIN_LAMBDA_ESTIMATE = 1.0
"""During the bad-checksum burst (see its test)."""
BURST_AFTER_S = 50.0
"""After the engine came up: the end of the phase with the two regenerations (the second ends at
38.9-40.9 s of the scenario in lockstep, seeds 1-5 and 21; one VM run of 46 s saw only one), and
before the 60 s scenario ends with the kill 6 s later."""
ALPHA_HAT_REPLAY_TOLERANCE = 0.02
"""|α̂ replay − α̂ live| at every paired ECU_STATUS of the replayed recording: 2 % of α, a
quarter of the 5 % the convergence check allows, 5× the worst seen on a starved host (0.0041
with a busy loop on one of its cores beside the guest, 302 live overruns)."""
MIN_JUDGED_REPLAY_S = 10.0
"""Shortest replayed phase before a late frame that the bounds are judged on (ECU_STATUS at 10 Hz)."""


def sensor_matched_calibration(directory: Path) -> Path:
    """The shipped calibration with `SENSOR_MATCHED_V`, written to `directory`."""
    text = SHIPPED_CALIBRATION.read_text()
    assert "V = 0.0005" in text
    path = directory / "lean_burn_e85_sensor_matched.toml"
    path.write_text(text.replace("V = 0.0005", f"V = {SENSOR_MATCHED_V}", 1))
    return path


def checksum_ok(frame_id: int, data: bytes) -> bool:
    return data[0] == Crc8SaeJ1850.calc(bytes(data[1:]) + bytes([frame_id & 0xFF]))


@dataclass
class Observed:
    frames: list[tuple[float, int, bytes]] = field(default_factory=list)
    marks: dict[str, float] = field(default_factory=dict)
    ecu_log: list[dict] = field(default_factory=list)
    ecu_returncode: int | None = None
    candump: Path | None = None
    recording: Path | None = None
    calibration: Path | None = None

    def of(self, name: str, since: float = -math.inf, until: float = math.inf) -> list[tuple[float, dict]]:
        message = DBC.get_message_by_name(name)
        return [
            (t, message.decode(d, decode_choices=False))
            for t, i, d in self.frames
            if i == message.frame_id and since <= t < until and len(d) == message.length
        ]

    def event(self, name: str) -> dict:
        return next(line for line in self.ecu_log if line.get("event") == name)


def parse_candump(text: str) -> list[tuple[float, int, bytes]]:
    """`candump -l` lines `(time) vcan0 ID#DATA` / `ID##FDATA` as (kernel time, id, payload)."""
    frames = []
    for line in text.splitlines():
        stamp, _, frame = line.split()
        frame_id, _, data = frame.partition("#")
        if data.startswith("#"):  # CAN FD: one flags digit after ##
            data = data[2:]
        frames.append((float(stamp.strip("()")), int(frame_id, 16), bytes.fromhex(data)))
    return frames


def start(args: list[str], log: Path) -> subprocess.Popen:
    with log.open("w") as stderr:  # the child keeps its own copy of the descriptor
        return subprocess.Popen(args, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=stderr)


def wait_for(frame_id: int, timeout_s: float = START_TIMEOUT_S) -> float:
    """Wall time at which the next frame of `frame_id` arrives (a kernel-filtered socket, each
    frame checked: `is_frame_of`)."""
    flt = [{"can_id": frame_id, "can_mask": 0x7FF, "extended": False}]
    deadline = time.monotonic() + timeout_s
    with can.Bus(interface="socketcan", channel=CHANNEL, can_filters=flt) as bus:
        while (left := deadline - time.monotonic()) > 0:
            if is_frame_of(bus.recv(timeout=left), frame_id):
                return time.time()
    raise AssertionError(f"no frame 0x{frame_id:03X} within {timeout_s} s")


def wait_or_explain(frame_id: int, *logs: Path) -> float:
    """`wait_for`, failing with the tail of each process's log (the guest's /tmp is gone after)."""
    try:
        return wait_for(frame_id)
    except AssertionError as exc:
        tails = "".join(
            f"\n--- {log.name}:\n" + "\n".join(log.read_text().splitlines()[-15:])
            for log in logs
            if log.exists()
        )
        raise AssertionError(f"{exc}{tails}") from None


def engine_cmd(scenario: Path) -> list[str]:
    return [
        sys.executable,
        "-m",
        "hil_sim.cli",
        "--interface",
        "socketcan",
        "--channel",
        CHANNEL,
        "--scenario",
        str(scenario),
    ]


def bad_lambda_burst(count: int) -> None:
    """Plausible-looking LAMBDA frames (λ 0.7, counters running) with a wrong checksum."""
    message = MSG["LAMBDA"]
    with can.Bus(interface="socketcan", channel=CHANNEL) as bus:
        for k in range(count):
            data = bytearray(
                message.encode({"Checksum": 0, "Counter": k % 16, "SensorState": 0, "Lambda": 0.7})
            )
            data[0] = Crc8SaeJ1850.calc(bytes(data[1:]) + b"\xc2") ^ 0x55
            bus.send(can.Message(arbitration_id=message.frame_id, data=data, is_extended_id=False))
            time.sleep(0.002)


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Observed]:
    """The whole timeline; `candump -l` records the bus with kernel timestamps (a Python listener
    on every frame would itself load the emulated CPU and disturb the processes under test)."""
    work = tmp_path_factory.mktemp("hil")
    (work / "after-link").mkdir()
    observed = Observed(calibration=sensor_matched_calibration(work))
    candump = CandumpLog(work)
    first_log = ""
    ecu_log = work / "ecu.log"
    ecu = start(
        [
            sys.executable,
            "-m",
            "ecu_runtime.cli.main",
            "run",
            "--interface",
            "socketcan",
            "--channel",
            CHANNEL,
            "--calibration",
            str(observed.calibration),
        ],
        ecu_log,
    )
    engine = None
    try:
        # The engine starts once the ECU runs: its scenario clock starts with the process, and a
        # slow ECU start under emulation would otherwise miss the first regeneration (≈ 4 s in).
        observed.marks["ecu_up"] = wait_or_explain(MSG["INJECTOR_CMD"].frame_id, ecu_log)
        engine = start(engine_cmd(SCENARIO), work / "engine.log")
        observed.marks["engine_up"] = wait_or_explain(MSG["HIL_TRUTH"].frame_id, work / "engine.log")
        time.sleep(BURST_AFTER_S)
        observed.marks["burst"] = time.time()
        bad_lambda_burst(50)
        subprocess.run(["cansend", CHANNEL, "0C2#0102"], check=True)  # wrong length
        subprocess.run(["cansend", CHANNEL, "0C2#0000000000000000"], check=True)  # bad checksum
        time.sleep(6.0)
        observed.marks["engine_killed"] = time.time()
        engine.send_signal(signal.SIGKILL)
        engine.wait(10)
        time.sleep(3.0)
        observed.marks["engine_restart"] = time.time()
        engine = start(engine_cmd(SCENARIO), work / "engine2.log")
        observed.marks["engine_back"] = wait_or_explain(MSG["HIL_TRUTH"].frame_id, work / "engine2.log")
        time.sleep(10.0)
        observed.marks["link_down"] = time.time()
        subprocess.run(["ip", "link", "set", CHANNEL, "down"], check=True)
        time.sleep(2.0)
        subprocess.run(["ip", "link", "set", CHANNEL, "up"], check=True)
        observed.marks["link_up"] = time.time()
        first_log = candump.stop()  # candump exits when the interface goes down: a second one
        candump = CandumpLog(work / "after-link")
        time.sleep(4.0)
        observed.marks["sigterm"] = time.time()
        ecu.send_signal(signal.SIGTERM)
        observed.ecu_returncode = ecu.wait(60)
        time.sleep(0.5)
    finally:
        for proc in (ecu, engine):
            if proc is not None and proc.poll() is None:
                proc.kill()
        log_text = first_log + candump.stop()
    keep_records(observed, work, log_text, ecu_log)
    yield observed


def keep_records(observed: Observed, work: Path, log_text: str, ecu_log: Path) -> None:
    """The bus log, the ECU's JSON log lines, and the first phase as a rig log (candump format)."""
    observed.candump = work / "run.log"
    observed.candump.write_text(log_text)
    observed.frames = parse_candump(log_text)
    observed.ecu_log = [json.loads(line) for line in ecu_log.read_text().splitlines() if line.startswith("{")]
    observed.recording = work / "phase1.log"
    observed.recording.write_text(
        "".join(
            line + "\n"
            for line in log_text.splitlines()
            if float(line.split()[0].strip("()")) < observed.marks["burst"]
        )
    )


def phase1(run: Observed) -> tuple[float, float]:
    return run.marks["engine_up"], run.marks["burst"]


def test_injector_cmd_comes_every_25_ms_with_valid_checksums(run: Observed, report_figure) -> None:
    since, until = run.marks["ecu_up"], run.marks["link_down"]
    frames = [(t, d) for t, i, d in run.frames if i == MSG["INJECTOR_CMD"].frame_id and since <= t < until]
    assert all(checksum_ok(MSG["INJECTOR_CMD"].frame_id, d) for _, d in frames)
    gaps_ms = np.diff([t for t, _ in frames]) * 1e3
    p50, p99 = np.percentile(gaps_ms, [50, 99])
    timing = run.event("summary")["timing"]
    report_figure(
        f"two processes: INJECTOR_CMD interval p50 {p50:.2f} ms, p99 {p99:.2f} ms (n={gaps_ms.size}); "
        f"ECU lateness p50 {timing['lateness_p50_ms']:.2f} ms, p99 {timing['lateness_p99_ms']:.2f} ms, "
        f"overruns {timing['overruns']}"
    )
    coverage = len(frames) / ((until - since) / 0.025)
    report_figure(f"two processes: {100 * coverage:.1f} % of the 25 ms releases sent a command")
    assert abs(p50 - 25.0) < 1.0
    # one command per release; under TCG emulation (≈ 10-20x slower than the host) the guest
    # stalls now and then and an overrun skips to the next aligned release (measured: ≈ 91 %)
    assert coverage >= 0.85


def test_alpha_hat_converges_to_the_engines_fuel_within_5_percent_in_20_s_of_open_loop(run: Observed) -> None:
    truth = [(t, v) for t, v in run.of("HIL_TRUTH", *phase1(run)) if v["TruthPage"] == 0]
    switch = next(t for t, v in truth if v["TrueAlpha"] < 0.9)
    status = run.of("ECU_STATUS", switch + 20.0, switch + 26.0)
    true_alpha = truth[-1][1]["TrueAlpha"]
    assert status, "no ECU_STATUS 20 s after the fuel switch"
    for _, s in status:
        assert abs(s["AlphaHat"] - true_alpha) / true_alpha <= 0.05


def regeneration_runs(times: list[float], gap_s: float = 0.2) -> list[tuple[float, float]]:
    """Contiguous stretches of commands in REGEN, as (first, last) times."""
    runs: list[tuple[float, float]] = []
    for t in times:
        if runs and t - runs[-1][1] <= gap_s:
            runs[-1] = (runs[-1][0], t)
        else:
            runs.append((t, t))
    return runs


def miss_times(status: list[tuple[float, dict]]) -> list[float]:
    """Times of the ECU_STATUS frames whose DeadlineMisses counter moved (100 ms resolution)."""
    return [t for (_, a), (t, b) in itertools.pairwise(status) if b["DeadlineMisses"] != a["DeadlineMisses"]]


WATCHED = {
    "INJECTOR_CMD": ("Mode",),
    "ECU_STATUS": ("LambdaValid", "MafValid", "SpeedValid", "AdaptationActive"),
    "LNT_REGEN_REQUEST": ("RegenRequest",),
}


def timeline(run: Observed, since: float, until: float, zero: float) -> str:
    """Where the watched signals change, and each message's first frame and gaps over 0.5 s, as
    lines `time after zero: what` (what a failed check needs, the guest's files being gone)."""
    lines, last, seen = [], {}, {}
    for t, frame_id, _ in run.frames:
        if not since <= t < until:
            continue
        if frame_id not in seen:
            lines.append((t, f"first 0x{frame_id:03X}"))
        elif t - seen[frame_id] > 0.5:
            lines.append((t, f"0x{frame_id:03X} after a gap of {t - seen[frame_id]:.2f} s"))
        seen[frame_id] = t
    for name, signals in WATCHED.items():
        for t, values in run.of(name, since, until):
            for key in signals:
                if last.get((name, key)) != values[key]:
                    last[(name, key)] = values[key]
                    lines.append((t, f"{name}.{key} = {values[key]}"))
    return "\n".join(f"{t - zero:8.3f} {what}" for t, what in sorted(lines))


LOOP_OPENED_SHADOW_S = 1.1
"""Truth samples this long after a command that left REGEN within a regeneration are left out. On
the emulated CPU the engine process now and then stalls past LAMBDA's 30 ms timeout (alone, or
with the whole guest: its frames of the stall are then stamped after the ECU's next grid point),
so for a step λ is invalid and the loop opens, as the mode table says: one lean open-loop
command, the integrator cleared, then a bumpless restart from that command. In lockstep such a
step moves true λ by up to 0.26 (rms over seeds 1-8) from 0.1 to 1.0 s after it, and a
regeneration's mean lean by 0.012-0.044 (one such step in each of 8). A deadline miss alone (a
skipped release, the sensor frames all there) moves the mean by 0.0006 median, 0.009 at most
(three 50 ms skips in each of 20 regenerations), so misses are reported, not left out."""
MIN_JUDGED_SAMPLES = 60
"""1.5 s of 25 ms HIL_TRUTH frames: over a shorter stretch the mean of true λ is noise-bound (the
worst 1 s window of 40 regenerations in lockstep is 0.038 off the target, the worst 1.5 s one
0.028, the whole regenerations 0.011)."""


def loop_opened_times(commands: list[tuple[float, dict]], runs: list[tuple[float, float]]) -> list[float]:
    """Times of the commands in another mode than REGEN between a regeneration's first and last."""
    return [t for t, v in commands if v["Mode"] != 2 and any(first < t < last for first, last in runs)]


def test_during_a_regeneration_request_the_engines_lambda_tracks_target_lambda(
    run: Observed, report_figure
) -> None:
    """Mean true λ (HIL_TRUTH) over each regeneration after its first second (the 1.3 → 1 transition),
    leaving out the samples in the shadow of a step that opened the loop (see `LOOP_OPENED_SHADOW_S`)."""
    since, until = phase1(run)
    commands = run.of("INJECTOR_CMD", since, until)
    runs = regeneration_runs([t for t, v in commands if v["Mode"] == 2])
    assert len(runs) >= 2, (
        f"expected two regenerations, got {[(round(a - since, 1), round(b - since, 1)) for a, b in runs]}"
        f" (s after the engine came up); the bus:\n{timeline(run, run.marks['ecu_up'] - 1.0, until, since)}"
        f"\nECU: {run.event('summary')['rx']}"
    )
    target = run.of("LNT_REGEN_REQUEST", since, until)[-1][1]["TargetLambda"]
    truth = [(t, v["TrueLambda"]) for t, v in run.of("HIL_TRUTH", since, until) if v["TruthPage"] == 0]
    opened = loop_opened_times(commands, runs)
    misses = miss_times(run.of("ECU_STATUS", since, until))
    means, details = [], []
    for first, last in runs:
        settled = [(t, lam) for t, lam in truth if first + 1.0 <= t <= last]
        judged = [lam for t, lam in settled if not any(o <= t <= o + LOOP_OPENED_SHADOW_S for o in opened)]
        mean = float(np.mean(judged)) if judged else math.nan
        if len(judged) >= MIN_JUDGED_SAMPLES:
            means.append(mean)
        details.append(
            f"{first - since:.1f}-{last - since:.1f} s: {len(judged)}/{len(settled)} samples judged, "
            f"mean {mean:.3f}, loop opened {sum(first < o < last for o in opened)}x, "
            f"deadline misses {sum(first <= m <= last for m in misses)}"
        )
    report_figure(
        f"regenerations: {len(runs)}, judged {len(means)}, mean true λ {[round(m, 3) for m in means]} "
        f"(target {target:.3f}; {'; '.join(details)})"
    )
    assert means, f"no regeneration with 1.5 s of samples clear of an opened loop: {details}"
    for mean in means:
        assert abs(mean - target) <= REGEN_LAMBDA_TOLERANCE, details


def test_a_burst_of_bad_checksum_lambda_frames_and_malformed_frames_change_nothing(run: Observed) -> None:
    """The burst claims λ 0.7 (rich) for 100 ms while the engine runs lean at 1.3. Taken, it would
    pull the ECU's λ estimate (x̂3, Kf3 = 0.19 per step) to ≈ 0.9 within the burst's four steps; in
    steady open loop the estimate stays above 1.12 (seeds 1-4 and 21 of this scenario in lockstep,
    a minute each), and relaxes back over about twenty steps, so the dip would show in the status
    frames of the second after the burst (a second, not half: an emulated CPU on a loaded host has
    stalled the guest for half a second). α̂ is no witness here: it wanders by up to 1.7 % in half
    a second."""
    burst = run.marks["burst"]
    during = run.of("ECU_STATUS", burst, burst + 1.0)
    assert during and min(v["LambdaEstimate"] for _, v in during) > MIN_LAMBDA_ESTIMATE
    assert all(v["Mode"] != 2 for _, v in run.of("INJECTOR_CMD", burst, burst + 1.0))
    rx = run.event("summary")["rx"]["LAMBDA"]
    assert rx["checksum_errors"] >= 51 and rx["malformed"] >= 1


def test_the_kernel_receive_filter_is_in_use(run: Observed) -> None:
    starting = next(line for line in run.ecu_log if line.get("event") == "start")
    assert set(starting["receive_ids"]) == {"0x0C0", "0x0C1", "0x0C2", "0x0C3", "0x7E0"}  # + XCP CMD
    assert run.event("summary")["dispatch"]["unknown_id"] == 0  # HIL_TRUTH, ECU frames never reached it


def test_the_ecu_goes_limp_when_the_engine_dies_and_recovers_when_it_is_back(run: Observed) -> None:
    killed, back = run.marks["engine_killed"], run.marks["engine_back"]
    after_kill = run.of("INJECTOR_CMD", killed + 1.0, run.marks["engine_restart"])
    assert after_kill and {v["Mode"] for _, v in after_kill} == {3}  # LIMP, and still sending
    recovered = run.of("INJECTOR_CMD", back + 2.0, run.marks["link_down"])  # λ warm-up, debounce
    assert recovered and recovered[-1][1]["Mode"] == 1, [v["Mode"] for _, v in recovered[-40:]]


def test_the_ecu_survives_the_interface_going_down_and_resumes(run: Observed) -> None:
    resumed = run.of("INJECTOR_CMD", run.marks["link_up"] + 1.0, run.marks["sigterm"])
    assert len(resumed) > 40  # ≈ 3 s of 25 ms commands after the link came back
    assert run.event("summary")["bus"]["send_errors"] > 0


def test_sigterm_ends_cleanly_with_a_summary_and_a_safe_last_command(run: Observed) -> None:
    assert run.ecu_returncode == 0
    safe = run.event("safe_command")
    assert safe["sent"] and safe["mode"] in ("LIMP", "OPEN_LOOP") and safe["pulse_ms"] > 0
    last = run.of("INJECTOR_CMD", run.marks["sigterm"])[-1][1]
    assert last["PhiCommand"] == pytest.approx(safe["phi_command"], abs=1e-3)


def test_a_candump_log_of_the_run_decodes_with_cantools_and_our_dbc(run: Observed) -> None:
    assert run.candump is not None
    decoded = subprocess.run(
        [sys.executable, "-m", "cantools", "decode", str(ROOT / "dbc" / "engine.dbc")],
        input=run.candump.read_text(),
        capture_output=True,
        text=True,
        check=True,
        timeout=600,
    ).stdout
    for name in ("INJECTOR_CMD(", "ECU_STATUS(", "LAMBDA(", "HIL_TRUTH("):
        assert name in decoded


def replayed_until(run: Observed, until_s: float, capsys: pytest.CaptureFixture[str]) -> dict:
    """`ecu-runtime replay --json` of the recording's frames stamped before `until_s`."""
    assert run.recording is not None
    lines = run.recording.read_text().splitlines()
    head = run.recording.with_name("phase1-head.log")
    head.write_text("".join(f"{line}\n" for line in lines if float(line.split()[0].strip("()")) < until_s))
    assert replay_tool(["replay", str(head), "--calibration", str(run.calibration), "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def _after(first_difference_s: float | None, origin_s: float, run: Observed) -> str:
    if first_difference_s is None:
        return "none"
    return f"{origin_s + first_difference_s - run.marks['ecu_up']:.2f} s after the ECU's first command"


def test_the_recorded_run_replays_offline_like_the_live_ecu(run: Observed, capsys, report_figure) -> None:
    assert run.event("running")["input_latch"] == "bus-clock grid", "on SocketCAN the ECU latches"
    assert replay_tool(["replay", str(run.recording), "--calibration", str(run.calibration), "--json"]) == 0
    replayed = json.loads(capsys.readouterr().out)
    live = replayed["live"]
    assert live["alpha_hat_compared"] > 0, "no ECU_STATUS of the replay paired with a live one"
    latch, timing = run.event("summary")["input_latch"], run.event("summary")["timing"]
    report_figure(
        f"live ECU (input guard {run.event('running')['input_guard_ms']} ms): {latch['late_frames']} frames "
        f"handed over after their release had drained (oldest {latch['late_age_max_ms']} ms), "
        f"{timing['overruns']} overruns, {timing['late_wakeups']} wake-ups a period late"
    )
    report_figure(
        f"replay of the recorded phase: same mode sequence {live['same_mode_sequence']}, commands with the "
        f"same mode {100 * live['mode_agreement']:.1f} %, equal {100 * live['command_agreement']:.1f} %, "
        f"|Δα̂| max {live['alpha_hat_max_abs_diff']:.4f} "
        f"mean {live['alpha_hat_mean_abs_diff']:.4f} over {live['alpha_hat_compared']} status frames, "
        f"final α̂ live {live['alpha_hat_final_live']:.4f} replay {live['alpha_hat_final_replay']:.4f}, "
        f"first command not equal {_after(live['first_difference_s'], replayed['origin_s'], run)}"
    )
    # The live ECU latches its inputs at releases on the grid of the kernel's timestamps and the
    # replay takes the same frames at the same grid points, so it repeats the live steps however
    # late the emulated CPU woke the ECU; where a command after a skipped release could be a
    # stalled step's, the replay tries both readings and keeps the one that gives the live
    # command. Left to chance: a frame the kernel hands over later than the guard, and in the
    # candump log a frame within 0.12 µs of a microsecond's edge (the float stamp's rounding) at a
    # grid point. Before the latch, with frames that arrived during a live step taken one release
    # early: |Δα̂| mean 0.008-0.049, max 0.021-0.097
    # in five VM runs. With it: 100 % of the commands equal and |Δα̂| max 0.0001 / 0.0000 in two
    # runs (2 and 9 live overruns); with the 2 ms input guard, 80.7 % equal and |Δα̂| max 0.0007
    # (13 overruns), 100 % and 0.0000 (2 overruns); with the stalls read and a busy loop on a host
    # core beside the guest (302 overruns, 7 frames handed over late), 60.2 % equal and |Δα̂| max
    # 0.0041. α̂ is therefore bounded, and the commands' equality reported.
    # A frame the live latch counted late was used a release or more after the one its stamp names,
    # which the log cannot show (seen on a starved host: 2 such frames, one 27 ms late, beside 595
    # overruns; the replay then ended 0.075 off in α̂ with another mode sequence): with one in the
    # recorded phase, the bounds hold the replay of the phase up to it, and the rest is reported.
    first_late = latch["first_late_stamp_s"]
    if first_late is not None and first_late < replayed["origin_s"] + replayed["replayed_s"]:
        if first_late < replayed["origin_s"] + MIN_JUDGED_REPLAY_S:
            late_s = first_late - replayed["origin_s"]
            pytest.skip(f"a frame was handed over late {late_s:.1f} s into the phase: too early to judge")
        live = replayed_until(run, first_late - 0.025, capsys)["live"]
        report_figure(
            f"replay up to the first late frame: same mode sequence {live['same_mode_sequence']}, "
            f"equal {100 * live['command_agreement']:.1f} %, |Δα̂| max {live['alpha_hat_max_abs_diff']:.4f}"
        )
    assert live["same_mode_sequence"], (live["live_mode_sequence"], live["replay_mode_sequence"])
    assert live["alpha_hat_max_abs_diff"] <= ALPHA_HAT_REPLAY_TOLERANCE
    assert live["mode_agreement"] >= 0.95
