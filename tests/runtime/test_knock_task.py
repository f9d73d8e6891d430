"""The knock task on frames: E2E gate, window assembly over CAN, one ECU_KNOCK per cycle."""

from __future__ import annotations

import math

import can
import numpy as np
import pytest

from ecu_runtime.can.codec import TxMessage, decode
from ecu_runtime.can.contract import load_contract
from ecu_runtime.can.e2e import checksum_ok
from ecu_runtime.runtime.knock_task import KnockTask
from tests.knock.synthetic import knock_window, processing

DB = load_contract()
SAMPLES_PER_FRAME = 28
SCALE_UV = 150.0
SPEED_RPM = 1500.0


class Sender:
    """The engine side: CRANK_SYNC then the KNOCK_SAMPLES of a window, encoded with the contract."""

    def __init__(self) -> None:
        self.sync = TxMessage(DB.get_message_by_name("CRANK_SYNC"))
        self.samples = TxMessage(DB.get_message_by_name("KNOCK_SAMPLES"))

    def frames(self, cycle: int, volts: np.ndarray, start_deg: float) -> list[can.Message]:
        counts = np.round(volts / (SCALE_UV * 1e-6)).astype(int)
        out = [
            self.sync.frame(
                {
                    "CycleCounter": cycle,
                    "WindowStart": round(start_deg),
                    "EngineSpeed": SPEED_RPM,
                    "SampleRate": 60_000.0,
                    "SampleCount": counts.size,
                }
            )
        ]
        for index in range(-(-counts.size // SAMPLES_PER_FRAME)):
            chunk = counts[index * SAMPLES_PER_FRAME : (index + 1) * SAMPLES_PER_FRAME]
            values = {
                f"Sample{i:02d}": int(chunk[i]) if i < chunk.size else 0 for i in range(SAMPLES_PER_FRAME)
            }
            values |= {"CycleCounter": cycle, "FrameIndex": index, "SamplesInFrame": chunk.size}
            out.append(self.samples.frame(values | {"SampleScale": SCALE_UV}))
        return out


@pytest.fixture
def window() -> tuple[np.ndarray, float]:
    return knock_window(SPEED_RPM, onset_deg=9.0, start_deg=-16.0)


def run(frames: list[can.Message]) -> tuple[KnockTask, list[dict]]:
    sent: list[tuple[int, bytes, bool]] = []
    task = KnockTask(processing(), DB, lambda *frame: sent.append(frame) or True)
    for k, frame in enumerate(frames):
        task.on_frame(frame, 0.001 * k)
    message = DB.get_message_by_name("ECU_KNOCK")
    assert all(frame_id == message.frame_id and is_fd == message.is_fd for frame_id, _, is_fd in sent)
    assert all(checksum_ok(message.frame_id, data) for _, data, _ in sent)
    return task, [decode(message, data) for _, data, _ in sent]


def test_a_complete_window_gives_one_valid_result_with_mfb75_near_the_burst(window) -> None:
    task, results = run(Sender().frames(7, *window))
    assert len(results) == 1
    r = results[0]
    assert r["CycleCounter"] == 7 and r["KnockValid"] == 1 and r["Mfb75Detected"] == 1
    assert abs(r["Mfb75Angle"] - 9.0) <= 1.0
    assert r["KnockIntegral"] > 0
    assert task.processing.count == 1


def test_a_frame_with_a_bad_checksum_is_dropped_and_the_cycle_reported_invalid(window) -> None:
    frames = Sender().frames(3, *window)
    frames[2].data[5] ^= 0x40  # corrupt one sample frame in flight
    task, results = run(frames)
    assert task.counters.checksum_errors == 1
    assert [(r["CycleCounter"], r["KnockValid"]) for r in results] == [(3, 0)]


def test_reordered_frames_make_the_cycle_invalid_and_the_next_one_is_fine(window) -> None:
    sender = Sender()
    first = sender.frames(1, *window)
    first[2], first[3] = first[3], first[2]
    task, results = run(first + sender.frames(2, *window))
    assert [(r["CycleCounter"], r["KnockValid"]) for r in results] == [(1, 0), (2, 1)]
    assert task.assembler.invalid_cycles["out_of_order"] == 1


def test_a_window_whose_last_frame_is_lost_is_answered_at_the_next_sync(window) -> None:
    sender = Sender()
    first = sender.frames(10, *window)[:-1]
    _, results = run(first + sender.frames(11, *window))
    assert [(r["CycleCounter"], r["KnockValid"]) for r in results] == [(10, 0), (11, 1)]


def test_cycles_whose_sync_never_arrived_are_reported_invalid(window) -> None:
    sender = Sender()
    frames = sender.frames(4094, *window) + sender.frames(2, *window)  # 4095, 0, 1 missing (wrap)
    task, results = run(frames)
    assert [(r["CycleCounter"], r["KnockValid"]) for r in results] == [
        (4094, 1),
        (4095, 0),
        (0, 0),
        (1, 0),
        (2, 1),
    ]
    assert task.counters.skipped_cycles == 3


def test_wrong_length_and_repeated_counter_frames_are_dropped(window) -> None:
    frames = Sender().frames(5, *window)
    short = can.Message(arbitration_id=frames[1].arbitration_id, data=frames[1].data[:8], is_fd=True)
    task, results = run([frames[0], short, frames[1], frames[1], *frames[2:]])
    assert task.counters.malformed == 1 and task.counters.stale == 1
    assert results[-1]["KnockValid"] == 1


def test_not_detected_mfb75_and_missing_blend_go_out_as_sna() -> None:
    quiet = np.zeros(420)
    _, results = run(Sender().frames(9, quiet, -16.0))
    r = results[0]
    assert r["KnockValid"] == 1 and r["Mfb75Detected"] == 0
    assert (
        str(r["Mfb75Angle"]) == "SNA" and str(r["BlendEstimate"]) == "SNA" and str(r["BlendClass"]) == "SNA"
    )
    assert not math.isnan(r["KnockIntegral"])
