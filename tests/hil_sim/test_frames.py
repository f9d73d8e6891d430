"""Every frame the engine sends honours the DBC: decodes, E2E-protected, on its cycle time."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from hil_sim import load_scenario
from hil_sim.codec import SignalPacker, SignalReader
from tests.hil_sim.conftest import DB, Rig, reference_checksum

SENT = ("ENGINE_SPEED", "MAF", "LAMBDA", "LNT_REGEN_REQUEST", "HIL_TRUTH")


@pytest.fixture(scope="module")
def rig() -> Rig:
    """3 s of steady-gasoline, advanced in uneven steps like a real-time loop would."""
    rig = Rig(load_scenario("steady-gasoline"))
    t = 0.0
    for step in np.tile([0.0007, 0.0013, 0.025, 0.0101], 90):
        t += step
        rig.run_to(t)
    yield rig
    rig.close()


def test_only_the_engine_lnt_and_hil_messages_are_sent(rig: Rig) -> None:
    assert {DB.get_message_by_frame_id(f.arbitration_id).name for f in rig.frames} == set(SENT)


def test_every_frame_decodes_with_cantools_within_its_signal_ranges(rig: Rig) -> None:
    for frame in rig.frames:
        message = DB.get_message_by_frame_id(frame.arbitration_id)
        assert len(frame.data) == message.length == 8
        assert not frame.is_extended_id
        raw = message.decode(frame.data, decode_choices=False, scaling=False)
        physical = message.decode(frame.data, decode_choices=False)
        for signal in message.signals:
            if signal.name not in raw:  # a signal of another multiplexer page
                continue
            sna = [value for value, name in (signal.choices or {}).items() if str(name) == "SNA"]
            if raw[signal.name] not in sna:
                assert signal.minimum <= physical[signal.name] <= signal.maximum, (message.name, signal.name)


def test_every_frame_carries_a_correct_checksum(rig: Rig) -> None:
    for frame in rig.frames:
        assert frame.data[0] == reference_checksum(frame.data, frame.arbitration_id)


@pytest.mark.parametrize("name", SENT)
def test_counter_increments_by_one_modulo_16_per_message(rig: Rig, name: str) -> None:
    counters = [frame.data[1] & 0x0F for frame in rig.of(name)]
    assert counters[0] == 0
    assert all(b == (a + 1) % 16 for a, b in itertools.pairwise(counters))


@pytest.mark.parametrize("name", SENT)
def test_cycle_time_matches_the_dbc(rig: Rig, name: str) -> None:
    times = np.array([frame.timestamp for frame in rig.of(name)])
    assert times[0] == 0.0
    np.testing.assert_allclose(np.diff(times), DB.get_message_by_name(name).cycle_time / 1000.0, atol=1e-9)


def test_advance_sends_exactly_the_frames_due_by_then() -> None:
    rig = Rig(load_scenario("steady-gasoline"))
    try:
        assert [f.timestamp for f in rig.run_to(0.0)] == [0.0] * 5
        sent = rig.run_to(0.0349)
        assert sorted({f.timestamp for f in sent}) == [0.01, 0.02, 0.025, 0.03]
        assert rig.run_to(0.0349) == []
        assert rig.engine.now_s == pytest.approx(0.034)
    finally:
        rig.close()


def test_fd_option_marks_frames_as_can_fd() -> None:
    rig = Rig(load_scenario("steady-gasoline"), fd=True)
    try:
        assert all(frame.is_fd for frame in rig.run_to(0.05))
    finally:
        rig.close()


PAGES = [(name, None) for name in SENT if name != "HIL_TRUTH"] + [("HIL_TRUTH", 0), ("HIL_TRUTH", 1)]


@pytest.mark.parametrize(("name", "page"), PAGES)
def test_signal_packer_encodes_like_cantools(name: str, page: int | None) -> None:
    message = DB.get_message_by_name(name)
    packer = SignalPacker(message, page)
    rng = np.random.default_rng(7)
    for _ in range(300):
        values = {
            s.name: (
                int(rng.integers(s.minimum, s.maximum + 1))
                if s.scale == 1
                else float(rng.uniform(s.minimum, s.maximum))
            )
            for s in message.signals
            if s.multiplexer_ids is None or page in s.multiplexer_ids
        }
        values["Checksum"] = values["Counter"] = 0
        if page is not None:
            values["TruthPage"] = page
        assert packer.pack(values) == int.from_bytes(message.encode(values, strict=False), "little")


def test_signal_reader_decodes_the_injector_pulse_like_cantools() -> None:
    message = DB.get_message_by_name("INJECTOR_CMD")
    read = SignalReader(message, "InjectorPulse")
    pulse = message.get_signal_by_name("InjectorPulse")
    rng = np.random.default_rng(3)
    for raw in [0, 1, *rng.integers(0, 1 << pulse.length, 300), (1 << pulse.length) - 1]:
        data = bytes(rng.integers(0, 256, 8, dtype=np.uint8))
        word = int.from_bytes(data, "little") & ~(((1 << pulse.length) - 1) << pulse.start)
        data = (word | int(raw) << pulse.start).to_bytes(8, "little")
        assert read(data) == message.decode(data, decode_choices=False, scaling=True)["InjectorPulse"]


def test_multiplexed_message_needs_a_page_and_a_plain_one_refuses_it() -> None:
    with pytest.raises(ValueError, match="page is needed"):
        SignalPacker(DB.get_message_by_name("HIL_TRUTH"))
    with pytest.raises(ValueError, match="page is needed"):
        SignalPacker(DB.get_message_by_name("MAF"), 0)


def test_hil_truth_is_sent_as_the_afr_page(rig: Rig) -> None:
    truth = DB.get_message_by_name("HIL_TRUTH")
    pages = {truth.decode(f.data)["TruthPage"] for f in rig.frames if f.arbitration_id == truth.frame_id}
    assert pages == {0}
