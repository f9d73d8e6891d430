"""Window assembly from CRANK_SYNC / KNOCK_SAMPLES: complete, lost, reordered, duplicated, jumps."""

from __future__ import annotations

import numpy as np
import pytest

from ecu_runtime.knock.window import KnockWindow, WindowAssembler

PER_FRAME = 28
N_SAMPLES = 100  # 4 frames: 28, 28, 28, 16
SCALE = 0.001


def _raw(cycle: int) -> np.ndarray:
    return ((np.arange(N_SAMPLES) * 37 + cycle * 11) % 2001 - 1000).astype(np.int16)


def _frames(cycle: int) -> list[tuple[int, int, np.ndarray, float]]:
    raw = _raw(cycle)
    return [(cycle, k, raw[k * PER_FRAME : (k + 1) * PER_FRAME], SCALE) for k in range(4)]


def _play(
    assembler: WindowAssembler, cycle: int, order: list[int] | None = None, n_samples: int = N_SAMPLES
) -> list[KnockWindow]:
    out = list(assembler.on_sync(cycle, -15.0, 1500.0, 60_000.0, n_samples))
    frames = _frames(cycle)
    for index in range(4) if order is None else order:
        window = assembler.on_samples(*frames[index])
        if window is not None:
            out.append(window)
    return out


@pytest.fixture
def assembler() -> WindowAssembler:
    return WindowAssembler(PER_FRAME, max_samples=400)


def test_in_order_frames_complete_the_window_with_scaled_samples(assembler: WindowAssembler) -> None:
    (window,) = _play(assembler, 7)
    assert window.valid
    assert (window.cycle, window.start_deg, window.speed_rpm, window.fs_hz) == (7, -15.0, 1500.0, 60_000.0)
    np.testing.assert_allclose(window.samples, _raw(7) * SCALE)
    assert assembler.counters.completed == 1


def test_window_completes_exactly_at_its_last_frame(assembler: WindowAssembler) -> None:
    assembler.on_sync(1, -15.0, 1500.0, 60_000.0, N_SAMPLES)
    frames = _frames(1)
    assert [assembler.on_samples(*frames[k]) for k in range(3)] == [None, None, None]
    assert assembler.on_samples(*frames[3]) is not None


def test_last_frame_may_carry_padding(assembler: WindowAssembler) -> None:
    assembler.on_sync(1, -15.0, 1500.0, 60_000.0, N_SAMPLES)
    frames = _frames(1)
    for k in range(3):
        assembler.on_samples(*frames[k])
    padded = np.concatenate([frames[3][2], np.zeros(12, dtype=np.int16)])
    window = assembler.on_samples(1, 3, padded, SCALE)
    assert window is not None and window.valid
    assert window.samples.size == N_SAMPLES


def test_tuple_of_ints_is_accepted(assembler: WindowAssembler) -> None:
    assembler.on_sync(1, 0.0, 1500.0, 60_000.0, 3)
    window = assembler.on_samples(1, 0, (1, -2, 3), 0.5)
    assert window is not None
    np.testing.assert_array_equal(window.samples, [0.5, -1.0, 1.5])


def test_missing_middle_frame_invalidates_the_cycle_at_its_last_frame(assembler: WindowAssembler) -> None:
    (window,) = _play(assembler, 3, order=[0, 2, 3])
    assert (window.cycle, window.reason) == (3, "missing_frame")
    assert window.samples.size == 0


def test_missing_last_frame_is_declared_lost_by_the_next_header(assembler: WindowAssembler) -> None:
    assert _play(assembler, 3, order=[0, 1, 2]) == []
    lost, completed = _play(assembler, 4)
    assert (lost.cycle, lost.reason) == (3, "lost")
    assert (completed.cycle, completed.valid) == (4, True)
    assert assembler.invalid_cycles["lost"] == 1


def test_abandon_declares_the_open_window_lost_once(assembler: WindowAssembler) -> None:
    _play(assembler, 3, order=[0])
    assert assembler.open_cycle == 3
    window = assembler.abandon()
    assert window is not None and window.reason == "lost"
    assert assembler.abandon() is None
    assert assembler.open_cycle is None


def test_reordered_frames_invalidate_the_cycle_when_the_late_frame_arrives(
    assembler: WindowAssembler,
) -> None:
    windows = _play(assembler, 5, order=[0, 2, 1, 3])
    assert [(w.cycle, w.reason) for w in windows] == [(5, "out_of_order")]
    assert assembler.counters.ignored_frames == 1  # frame 3 after the decision


def test_frame_arriving_after_the_last_one_counts_as_missing(assembler: WindowAssembler) -> None:
    windows = _play(assembler, 5, order=[0, 1, 3, 2])
    assert [w.reason for w in windows] == ["missing_frame"]


def test_duplicated_frame_invalidates_the_cycle(assembler: WindowAssembler) -> None:
    windows = _play(assembler, 5, order=[0, 1, 1, 2, 3])
    assert [w.reason for w in windows] == ["duplicate_frame"]
    assert assembler.invalid_cycles["duplicate_frame"] == 1


def test_cycle_counter_jump_counts_skipped_cycles_and_keeps_the_new_one(assembler: WindowAssembler) -> None:
    _play(assembler, 10)
    (window,) = _play(assembler, 13)
    assert window.valid and window.cycle == 13
    assert assembler.counters.cycle_jump == 2


def test_cycle_counter_wraps_without_a_jump(assembler: WindowAssembler) -> None:
    _play(assembler, 255)
    (window,) = _play(assembler, 0)
    assert window.valid
    assert assembler.counters.cycle_jump == 0


def test_frames_of_another_cycle_are_stray_and_do_not_disturb_the_window(assembler: WindowAssembler) -> None:
    assembler.on_sync(8, -15.0, 1500.0, 60_000.0, N_SAMPLES)
    frames = _frames(8)
    assembler.on_samples(*frames[0])
    assert assembler.on_samples(*_frames(7)[3]) is None
    for k in (1, 2):
        assembler.on_samples(*frames[k])
    window = assembler.on_samples(*frames[3])
    assert window is not None and window.valid
    assert assembler.counters.stray_frames == 1


def test_frames_before_any_header_are_stray(assembler: WindowAssembler) -> None:
    assert assembler.on_samples(*_frames(1)[0]) is None
    assert assembler.counters.stray_frames == 1


def test_repeated_header_of_an_open_window_invalidates_it(assembler: WindowAssembler) -> None:
    _play(assembler, 4, order=[0])
    (window,) = assembler.on_sync(4, -15.0, 1500.0, 60_000.0, N_SAMPLES)
    assert window.reason == "duplicate_sync"


def test_repeated_header_of_a_finished_window_is_ignored(assembler: WindowAssembler) -> None:
    _play(assembler, 4)
    assert assembler.on_sync(4, -15.0, 1500.0, 60_000.0, N_SAMPLES) == ()
    assert assembler.counters.ignored_syncs == 1
    assert assembler.counters.completed == 1


@pytest.mark.parametrize(
    "header",
    [
        (1, -15.0, 1500.0, 60_000.0, 401),
        (1, -15.0, 1500.0, 60_000.0, 0),
        (1, -15.0, 0.0, 60_000.0, 100),
        (1, -15.0, 1500.0, float("nan"), 100),
        (1, float("inf"), 1500.0, 60_000.0, 100),
        (1, -15.0, 1500.0, 60_000.0, 100.0),
        (256, -15.0, 1500.0, 60_000.0, 100),
        (1, "x", 1500.0, 60_000.0, 100),
    ],
    ids=["too-long", "empty", "zero-speed", "nan-rate", "inf-angle", "float-count", "counter-range", "text"],
)
def test_bad_header_gives_an_invalid_window_at_once(assembler: WindowAssembler, header: tuple) -> None:
    (window,) = assembler.on_sync(*header)
    assert window.reason == "bad_header"
    assert assembler.on_samples(1, 0, _raw(1)[:PER_FRAME], SCALE) is None


def test_bad_header_after_an_open_window_ends_both(assembler: WindowAssembler) -> None:
    _play(assembler, 1, order=[0])
    windows = assembler.on_sync(2, -15.0, 1500.0, 60_000.0, 10_000)
    assert [(w.cycle, w.reason) for w in windows] == [(1, "lost"), (2, "bad_header")]


@pytest.mark.parametrize(
    ("index", "samples", "scale"),
    [
        (4, np.zeros(PER_FRAME, dtype=np.int16), SCALE),
        (-1, np.zeros(PER_FRAME, dtype=np.int16), SCALE),
        (0, np.zeros(PER_FRAME - 1, dtype=np.int16), SCALE),
        (0, np.zeros(PER_FRAME, dtype=np.int16), float("nan")),
        (0, np.zeros(PER_FRAME, dtype=np.int16), 0.0),
        (0, None, SCALE),
        (0, ["a"] * PER_FRAME, SCALE),
    ],
    ids=["index-beyond", "negative-index", "short", "nan-scale", "zero-scale", "no-samples", "text-samples"],
)
def test_bad_frame_invalidates_the_cycle_without_raising(
    assembler: WindowAssembler, index: int, samples: object, scale: float
) -> None:
    assembler.on_sync(1, -15.0, 1500.0, 60_000.0, N_SAMPLES)
    window = assembler.on_samples(1, index, samples, scale)  # type: ignore[arg-type]
    assert window is not None and window.reason == "bad_frame"


def test_completed_window_survives_the_next_window_and_is_read_only(assembler: WindowAssembler) -> None:
    (first,) = _play(assembler, 1)
    kept = first.samples.copy()
    _play(assembler, 2)
    np.testing.assert_array_equal(first.samples, kept)
    with pytest.raises(ValueError):
        first.samples[0] = 1.0


def test_memory_is_fixed_over_many_cycles_with_faults(assembler: WindowAssembler) -> None:
    buffers = [id(b) for b in assembler._buffers]
    rng = np.random.default_rng(0)
    for cycle in range(2000):
        order = [k for k in range(4) if rng.random() > 0.05]
        _play(assembler, cycle % 256, order=order)
    assert [id(b) for b in assembler._buffers] == buffers
    counted = assembler.counters.completed + sum(assembler.invalid_cycles.values())
    assert counted in (1999, 2000)  # the last window may still be open
    assert assembler.invalid_cycles["missing_frame"] + assembler.invalid_cycles["lost"] > 0
