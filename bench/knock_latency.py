"""The knock task in real time: how soon ECU_KNOCK follows a window's last frame, and what the
knock traffic costs the 25 ms release. Prints figures, never gates.

A lockstep run of `diesel-blend-switch` is recorded first (every frame the engine sends: the AFR
sensors, CRANK_SYNC and the CAN FD KNOCK_SAMPLES of each combustion cycle), then played in real
time (`replay.playback.play`, the `replay --realtime` path) from a thread onto python-can's
virtual bus, against the runtime on a RealTimeClock in the main thread. Both sides' sends are
stamped with the monotonic clock right after `send` returns, so the answer latency is
t(ECU_KNOCK of cycle c) − t(last KNOCK_SAMPLES of cycle c), without a receiving thread's delay.
A cycle's knock frames are played at the spacing a CAN FD bus gives them. The same playback without
the knock frames gives the release lateness and step time the AFR task alone has, for comparison
in the same run. The player is a second thread of this process: its sends take the GIL from the
runtime now and then, so the figures are an upper bound for a runtime fed by another process.

Run: python bench/knock_latency.py [--seconds S] [--rounds R]
"""

from __future__ import annotations

import argparse
import tempfile
import threading
import time
import uuid
from pathlib import Path

import can
import numpy as np

import hil_sim
from ecu_runtime import limit_blas_threads
from ecu_runtime.calibration import load_calibration
from ecu_runtime.can.bus import BusConfig, open_bus
from ecu_runtime.can.contract import load_contract
from ecu_runtime.cli.sim_cmd import DEFAULT_DIESEL_CALIBRATION
from ecu_runtime.replay.log_reader import read_log
from ecu_runtime.replay.playback import play, playable
from ecu_runtime.runtime.app import build_runtime, receive_ids
from ecu_runtime.runtime.clock import RealTimeClock
from ecu_runtime.runtime.timing import TimingSummary
from ecu_runtime.simulation.capture import capture_scenario

DB = load_contract()
KNOCK_IDS = {DB.get_message_by_name(n).frame_id for n in ("CRANK_SYNC", "KNOCK_SAMPLES")}
SAMPLES = DB.get_message_by_name("KNOCK_SAMPLES")
RESULT = DB.get_message_by_name("ECU_KNOCK")
FD_FRAME_S = 0.36e-3
"""A 64-byte CAN FD frame at 500 kbit/s arbitration and 2 Mbit/s data: ≈ 30 bits at the nominal
rate, ≈ 600 (data, CRC, stuff bits) at the data rate."""


def recorded_frames(seconds: float) -> list[can.Message]:
    """The engine's frames of the first `seconds` of a lockstep diesel-blend-switch run, each
    cycle's knock frames spaced by their time on a real CAN FD bus (the engine model hands them
    over at one instant; a bus delivers one after the other, and the ECU takes each as it comes)."""
    cal = load_calibration(DEFAULT_DIESEL_CALIBRATION)
    scenario = hil_sim.load_scenario("diesel-blend-switch").model_copy(update={"duration_s": seconds})
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "diesel.blf"
        capture_scenario(cal, scenario, path)
        frames = playable(read_log(path).frames, DB)
    burst_start, in_burst = -1.0, 0
    for msg in frames:
        if msg.arbitration_id in KNOCK_IDS:
            if msg.timestamp != burst_start:
                burst_start, in_burst = msg.timestamp, 0
            msg.timestamp = burst_start + in_burst * FD_FRAME_S
            in_burst += 1
    return sorted(frames, key=lambda m: m.timestamp)


def stamp_sends(bus: can.BusABC, frame_id: int, into: list[tuple[float, can.Message]]) -> None:
    """Keep (time.monotonic() right after the send, frame) of every `frame_id` frame `bus` sends."""
    send = bus.send

    def stamped(msg: can.Message, timeout: float | None = None) -> None:
        send(msg, timeout)
        if msg.arbitration_id == frame_id:
            into.append((time.monotonic(), msg))

    bus.send = stamped  # type: ignore[method-assign]


def run_once(frames: list[can.Message], seconds: float) -> tuple[TimingSummary, list[float], int]:
    """Play `frames` against a real-time runtime; its timing, the answer latencies (s), answers."""
    cal = load_calibration(DEFAULT_DIESEL_CALIBRATION)
    channel = f"knock-latency-{uuid.uuid4().hex}"
    player = can.Bus(interface="virtual", channel=channel, fd=True)
    ecu_bus = open_bus(
        BusConfig(interface="virtual", channel=channel, receive_ids=receive_ids(DB, cal), fd=True)
    )
    samples: list[tuple[float, can.Message]] = []
    answers: list[tuple[float, can.Message]] = []
    stamp_sends(player, SAMPLES.frame_id, samples)
    stamp_sends(ecu_bus, RESULT.frame_id, answers)
    stop = threading.Event()
    try:
        runtime = build_runtime(cal, ecu_bus, RealTimeClock(), DB)
        # the player sleeps to each frame (no spin): a spinning thread would hold the GIL for up
        # to the interpreter's switch interval, 5 ms, and delay the runtime by that
        thread = threading.Thread(
            target=play, args=(frames, player, stop.is_set, None, RealTimeClock(spin_s=0.0)), daemon=True
        )
        thread.start()
        timing = runtime.executive.run(duration_s=seconds)
        stop.set()
        thread.join(timeout=5)
    finally:
        for bus in (player, ecu_bus):
            bus.shutdown()
    last_sample = {SAMPLES.decode(m.data)["CycleCounter"]: t for t, m in samples}
    answered: dict[int, float] = {}
    for t, m in answers:
        answered.setdefault(RESULT.decode(m.data)["CycleCounter"], t)
    latencies = [answered[c] - t for c, t in last_sample.items() if c in answered]
    return timing, latencies, len(answered)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0, help="real-time seconds per run (20)")
    parser.add_argument("--rounds", type=int, default=2, help="runs with and without knock frames (2)")
    args = parser.parse_args()
    frames = recorded_frames(args.seconds + 2.0)
    without_knock = [m for m in frames if m.arbitration_id not in KNOCK_IDS]
    print(f"recorded {len(frames)} engine frames ({len(frames) - len(without_knock)} knock frames)")
    for round_ in range(args.rounds):
        for label, feed in (("AFR frames only", without_knock), ("with knock frames", frames)):
            timing, latencies, answers = run_once(feed, args.seconds)
            line = (
                f"[{round_ + 1}] {label:<18} release lateness p50 {timing.lateness_p50_ms:5.2f} ms"
                f" p99 {timing.lateness_p99_ms:5.2f} ms; step p50 {timing.execution_p50_us:6.0f} µs"
                f" p99 {timing.execution_p99_us:6.0f} µs; overruns {timing.overruns}"
            )
            if latencies:
                ms = np.asarray(latencies) * 1e3
                p50, p99 = np.percentile(ms, [50, 99])
                line += (
                    f"\n    ECU_KNOCK after the window's last frame: p50 {p50:.2f} ms, p99 {p99:.2f} ms,"
                    f" max {ms.max():.2f} ms, within 2 ms {np.mean(ms <= 2.0):.1%} ({answers} answers)"
                )
            print(line)
    print("budget: answer within 2 ms of the window's last frame")


if __name__ == "__main__":
    limit_blas_threads()  # as the commands that design gains do
    main()
