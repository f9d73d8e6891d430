"""Cost of the CAN layer per frame: what the closed loop pays ~10 times per 25 ms step.

Prints µs per call (median, p99, max) for TX encode+protect, checksum checks (the E2E table CRC
over the payload, compiled when built, and, in the same run, fastcrc's CRC over the bytes it
covers, made by slicing and concatenating as a library call needs them, and crccheck's pure-Python
CRC for comparison), the full RX validity path
(`on_frame`), dispatch, and a virtual-bus send+drain. Informative only, never gating.
Run: python bench/can_codec.py
"""

from __future__ import annotations

import argparse
import itertools

import can
from bench_timing import report, time_calls
from crccheck.crc import Crc8SaeJ1850
from fastcrc import crc8

from ecu_runtime.can.bus import BusConfig, drain, open_bus, send
from ecu_runtime.can.codec import TxMessage
from ecu_runtime.can.contract import load_contract
from ecu_runtime.can.e2e import checksum_ok
from ecu_runtime.can.validity import RxDispatcher, RxMessageMonitor, ValidityConfig

INJECTOR = {"Mode": "OPEN_LOOP", "InjectorPulse": 3.2, "FuelMass": 12.5, "PhiCommand": 1.02}
STATUS = {
    "Mode": 1,
    "AlphaHat": 0.8,
    "Scheme": "REGULAR",
    "EthanolContent": 50.0,
    "LambdaEstimate": 1.2,
    "LambdaValid": 1,
    "MafValid": 1,
    "SpeedValid": 1,
    "AdaptationActive": 0,
    "DeadlineMisses": 0,
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=20_000)
    args = parser.parse_args()
    n = args.calls
    db = load_contract()

    injector = TxMessage(db.get_message_by_name("INJECTOR_CMD"))
    status = TxMessage(db.get_message_by_name("ECU_STATUS"))
    report("encode+protect INJECTOR_CMD (4 signals)", time_calls(lambda k: injector.encode(INJECTOR), n))
    report("encode+protect ECU_STATUS (10 signals)", time_calls(lambda k: status.encode(STATUS), n))
    report("frame() INJECTOR_CMD (encode + can.Message)", time_calls(lambda k: injector.frame(INJECTOR), n))

    data = injector.encode(INJECTOR)
    body = data[1:] + b"\x00"
    report("checksum_ok (E2E table CRC)", time_calls(lambda k: checksum_ok(0x100, data), n))
    report("  fastcrc, slicing, concatenating", time_calls(lambda k: crc8.sae_j1850(data[1:] + b"\x00"), n))
    report("  CRC-8 of 8 bytes, crccheck (pure Python)", time_calls(lambda k: Crc8SaeJ1850.calc(body), n))

    config = ValidityConfig()
    for name, values, state in (
        ("ENGINE_SPEED", {"EngineSpeed": 2000.0}, None),
        ("LAMBDA", {"SensorState": "OK", "Lambda": 1.3}, "SensorState"),
        ("LNT_REGEN_REQUEST", {"RegenRequest": 0, "TargetLambda": 1.0, "NoxStorage": 20.0}, None),
    ):
        message = db.get_message_by_name(name)
        tx = TxMessage(message)
        frames = [tx.encode(values) for _ in range(16)]
        monitor = RxMessageMonitor(message, config, state_signal=state)
        cycle = itertools.cycle(frames)
        report(
            f"on_frame {name} (E2E + decode + validity)",
            time_calls(lambda k, m=monitor, c=cycle: m.on_frame(next(c), k * 0.01), n),
        )

    speed = TxMessage(db.get_message_by_name("ENGINE_SPEED"))
    dispatcher = RxDispatcher(
        {
            m.frame_id: RxMessageMonitor(m, config)
            for m in (db.get_message_by_name(x) for x in ("ENGINE_SPEED", "MAF"))
        }
    )
    msgs = [speed.frame({"EngineSpeed": 2000.0}) for _ in range(16)]
    cycle = itertools.cycle(msgs)
    report("RxDispatcher.on_message", time_calls(lambda k: dispatcher.on_message(next(cycle), k * 0.01), n))
    monitor = dispatcher.monitors[0x0C0]
    report("RxMessageMonitor.signal() snapshot", time_calls(lambda k: monitor.signal("EngineSpeed"), n))
    report("RxDispatcher.poll (2 monitors)", time_calls(lambda k: dispatcher.poll(k * 0.01), n))

    ecu = open_bus(BusConfig("virtual", "bench", receive_ids=(0x0C0, 0x0C1)))
    engine = open_bus(BusConfig("virtual", "bench"))
    try:
        msg = can.Message(arbitration_id=0x0C0, data=msgs[0].data, is_extended_id=False)
        report("virtual bus send (python-can deepcopy)", time_calls(lambda k: send(engine, msg), n))
        drain(ecu, dispatcher, 0.0)

        def send_and_drain(k: int) -> None:
            send(engine, next(cycle))
            drain(ecu, dispatcher, k * 0.01)

        report("virtual bus send + drain + on_frame", time_calls(send_and_drain, n))
        report("drain of an empty virtual bus", time_calls(lambda k: drain(ecu, dispatcher, 0.0), n))
    finally:
        ecu.shutdown()
        engine.shutdown()


if __name__ == "__main__":
    main()
