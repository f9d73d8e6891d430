"""``hil-sim``: the virtual engine in real time on a CAN interface.

An absolute-deadline loop at 1 ms of wall time: sleep until just before the slot, spin to it, then
``advance_to`` the simulated time of that slot (wall time since start × time scale). A slot that
is missed is skipped, not caught up: the next advance simply covers more simulated time, and the
lateness is counted. SIGINT/SIGTERM end the run cleanly; a short summary is printed.
"""

from __future__ import annotations

import argparse
import signal
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from types import FrameType

import can
import cantools

from hil_sim.codec import default_dbc_path, load_dbc
from hil_sim.node import INJECTOR_CMD, VirtualEngine
from hil_sim.scenario import ScenarioError, load_scenario

__all__ = ["main"]

SLOT_S = 0.001
SPIN_S = 0.0002  # sleep until this long before a slot, then spin: sleep overshoots by ~0.1 ms
EXIT_USAGE = 2


@dataclass
class RunSummary:
    simulated_s: float
    wall_s: float
    slots: int
    late_slots: int  # slots whose advance started more than one slot late (then skipped)
    worst_lateness_s: float
    interrupted: bool


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="hil-sim", description="Virtual engine on a CAN bus, in real time.")
    parser.add_argument("--interface", required=True, help="python-can interface, e.g. socketcan, virtual")
    parser.add_argument("--channel", required=True, help="CAN channel, e.g. vcan0")
    parser.add_argument("--scenario", required=True, help="shipped scenario name or path to a .toml file")
    parser.add_argument("--seed", type=int, default=None, help="noise seed (default: the scenario's)")
    parser.add_argument(
        "--time-scale", type=float, default=1.0, help="simulated seconds per wall second (default 1)"
    )
    parser.add_argument(
        "--duration", type=float, default=None, help="simulated seconds (default: the scenario's)"
    )
    parser.add_argument("--fd", action="store_true", help="open the bus for CAN FD and send FD frames")
    parser.add_argument("--dbc", default=None, help="DBC file (default: dbc/engine.dbc of the checkout)")
    return parser


class _StopFlag:
    """Set by SIGINT/SIGTERM; the loop checks it every slot."""

    def __init__(self) -> None:
        self.stop = False

    def __call__(self, signum: int, frame: FrameType | None) -> None:
        self.stop = True


def run(engine: VirtualEngine, duration_s: float, time_scale: float, stop: _StopFlag) -> RunSummary:
    """Drive ``engine`` against the wall clock until ``duration_s`` of simulated time or a stop."""
    clock, sleep = time.monotonic, time.sleep
    start = clock()
    slot = slots = late = 0
    worst = 0.0
    end_slot = round(duration_s / time_scale / SLOT_S)
    while slot < end_slot and not stop.stop:
        slot += 1
        deadline = start + slot * SLOT_S
        remaining = deadline - clock()
        if remaining > SPIN_S:
            sleep(remaining - SPIN_S)
        while clock() < deadline:
            pass
        lateness = clock() - deadline
        if lateness > SLOT_S:  # missed slots: skip to the current one
            late += 1
            worst = max(worst, lateness)
            slot = min(int((clock() - start) / SLOT_S), end_slot)
        engine.advance_to(slot * SLOT_S * time_scale)
        slots += 1
    return RunSummary(engine.now_s, clock() - start, slots, late, worst, stop.stop)


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.time_scale <= 0 or (args.duration is not None and args.duration <= 0):
        print("hil-sim: --time-scale and --duration must be > 0", file=sys.stderr)
        return EXIT_USAGE
    try:
        scenario = load_scenario(args.scenario)
    except ScenarioError as exc:
        print(f"hil-sim: {exc}", file=sys.stderr)
        return EXIT_USAGE
    try:
        command_id = load_dbc(args.dbc).get_message_by_name(INJECTOR_CMD).frame_id
    except (OSError, cantools.database.Error, KeyError) as exc:
        detail = f"no message {INJECTOR_CMD}" if isinstance(exc, KeyError) else str(exc).splitlines()[0]
        print(f"hil-sim: DBC {args.dbc or default_dbc_path()}: {detail}", file=sys.stderr)
        return EXIT_USAGE
    options: dict[str, object] = {"fd": args.fd}
    if args.interface == "virtual":
        options["preserve_timestamps"] = True  # receivers see the simulated send times
    bus = can.Bus(
        interface=args.interface,
        channel=args.channel,
        can_filters=[{"can_id": command_id, "can_mask": 0x7FF, "extended": False}],
        **options,
    )
    stop = _StopFlag()
    previous = {sig: signal.signal(sig, stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        engine = VirtualEngine(bus, scenario, seed=args.seed, dbc_path=args.dbc, fd=args.fd)
        summary = run(engine, args.duration or scenario.duration_s, args.time_scale, stop)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        bus.shutdown()
    stats = engine.stats
    print(
        f"hil-sim {scenario.name}: {summary.simulated_s:.3f} s simulated in {summary.wall_s:.3f} s wall"
        f"{' (interrupted)' if summary.interrupted else ''}; {sum(stats.frames_sent.values())} frames sent, "
        f"{stats.commands_applied} commands applied, {stats.commands_rejected_checksum} rejected (checksum), "
        f"{stats.commands_rejected_counter} rejected (counter); {summary.late_slots} late slots "
        f"(worst {summary.worst_lateness_s * 1000:.2f} ms)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
