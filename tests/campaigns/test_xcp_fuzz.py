"""The XCP fuzzing campaign, short and seeded: the slave holds every invariant, the judge catches
slaves that do not, saved violating inputs replay as regression tests, the 25 ms loop keeps
running under a flood, and the seed/key back-off holds against a brute force."""

from __future__ import annotations

import re
from pathlib import Path
from unittest import mock

import pytest

from campaigns.xcp.actions import Complete, Event, Send, Unlock, Wait, from_json, load_trace, to_json
from campaigns.xcp.brute_force import real_time_brute_force, simulated_brute_force
from campaigns.xcp.episodes import EPISODES
from campaigns.xcp.fuzz import minimise, replay, run_campaign
from campaigns.xcp.lateness import lateness_campaign
from ecu_runtime.xcp import daq, persistence, protocol
from ecu_runtime.xcp.constants import Resource

TRACES = sorted((Path(__file__).parent / "traces").glob("xcp-*.jsonl"))

# Gain designs for the absurd values the campaign writes make SciPy warn; the service refuses them.
pytestmark = pytest.mark.filterwarnings("ignore::RuntimeWarning", "ignore::scipy.linalg.LinAlgWarning")


def test_a_seeded_campaign_holds_every_invariant(calibration, tmp_path):
    report = run_campaign(
        calibration, 6000, seed=11, directory=tmp_path, trace_path=tmp_path / "violation.jsonl"
    )
    assert report.violations == {}, report.violations.examples
    assert report.ctos >= 6000
    assert set(report.episodes) == {episode.__name__.removesuffix("_episode") for episode, _ in EPISODES}
    for kind in ("positive", "ERR_CMD_BUSY", "ERR_CMD_SYNTAX", "ERR_SEQUENCE", "ERR_ACCESS_LOCKED",
                 "ERR_OUT_OF_RANGE", "silent: disconnected or empty", "silent: inside a block"):  # fmt: skip
        assert report.answers[kind] > 0, kind
    assert report.deferred["positive"] > 0 and report.deferred["ERR_OUT_OF_RANGE"] > 0
    assert report.accepted_changes > 0 and report.dtos > 0
    assert not (tmp_path / "violation.jsonl").exists()


def _write_into_running_lists(original):
    """WRITE_DAQ as it was before the fix: the running list is not looked at."""

    def write_entry(self, *args):
        running = self._pointer is not None and self.lists[self._pointer[0]].running
        if running:
            self.lists[self._pointer[0]].running = False
        try:
            return original(self, *args)
        finally:
            if running:
                self.lists[self._pointer[0]].running = True

    return write_entry


def _acknowledge_everything(original):
    def completions(self):
        return [bytes((0xFF,))] if original(self) else []

    return completions


BROKEN_SLAVES = {
    "locks ignored": (
        lambda: mock.patch.object(protocol.XcpSlave, "_check_unlocked", lambda self, command: None),
        {"answer", "calibration: change while locked"},
    ),
    "DTOs of 64 bytes": (lambda: mock.patch.object(daq, "MAX_DTO", 64), {"DTO"}),
    "refusals acknowledged": (
        lambda: mock.patch.object(
            protocol.XcpSlave, "completions", _acknowledge_everything(protocol.XcpSlave.completions)
        ),
        {"calibration: acknowledged write not in effect"},
    ),
    "writes not persisted": (
        lambda: mock.patch.object(persistence.CalibrationStore, "save", lambda self, cal: None),
        {"calibration: persisted file"},
    ),
}


@pytest.mark.parametrize("name", BROKEN_SLAVES)
def test_the_judge_catches_a_broken_slave(calibration, tmp_path, name):
    """Within three seeded campaigns of 3000 commands: how often a random write passes the
    calibration's rules (and so can show a broken lock) depends on how tight its bounds are."""
    patch, expected = BROKEN_SLAVES[name]
    seen: set[str] = set()
    with patch():
        for seed in (1, 2, 3):
            seen |= set(run_campaign(calibration, 3000, seed=seed, directory=tmp_path / str(seed)).violations)
            if expected <= seen:
                break
    assert expected <= seen, seen


@pytest.mark.parametrize("trace", TRACES, ids=lambda path: path.stem)
def test_a_saved_violating_input_replays_clean(calibration, trace):
    """The minimised inputs of bugs the campaign found: each is a regression test now."""
    report = replay(calibration, load_trace(trace))
    assert report.violations == {}, report.violations.examples


def test_the_saved_daq_input_still_finds_its_bug(calibration):
    """Without its fix (WRITE_DAQ refused while the list runs) the saved input fails again."""
    (trace,) = [t for t in TRACES if "daq" in t.name]
    with mock.patch.object(
        daq.DaqEngine, "write_entry", _write_into_running_lists(daq.DaqEngine.write_entry)
    ):
        report = replay(calibration, load_trace(trace))
    assert report.violations == {"DTO": 1}


def test_a_campaign_saves_its_first_violating_input_minimised(calibration, tmp_path):
    trace = tmp_path / "violation.jsonl"
    with mock.patch.object(protocol, "PACKET_LENGTHS", {}):
        report = run_campaign(calibration, 3000, seed=1, directory=tmp_path, trace_path=trace, minimise_s=20)
        assert report.trace == trace
        actions = load_trace(trace)
        assert len(actions) <= 4
        assert replay(calibration, actions).violations["answer"] >= 1


def test_trace_lines_round_trip_and_bad_lines_are_named():
    actions = [Send(b"\xff\x00"), Unlock(Resource.CAL_PAG, wrong=True), Complete(), Event(1), Wait(61.0)]
    assert [from_json(to_json(a)) for a in actions] == actions
    with pytest.raises(ValueError, match=re.escape('not a trace line: \'{"sned": "ff"}\'')):
        from_json('{"sned": "ff"}')


def test_minimise_keeps_only_what_the_failure_needs():
    actions = list(range(100))
    assert minimise(actions, lambda a: 37 in a and 64 in a, budget_s=10) == [37, 64]


def test_a_flood_leaves_the_loop_running_and_the_calibration_alone(calibration, tmp_path):
    report = lateness_campaign(calibration, seconds_per_phase=0.5, rounds=1, seed=3, directory=tmp_path)
    assert report.violations == []
    assert report.ctos > 250 and report.answers["positive"] > 0 and report.answers["ERR_CMD_SYNTAX"] > 0
    assert report.quiet.steps > 10 and report.flood.steps > 10  # 20 releases per phase on a free machine


def test_the_back_off_holds_a_brute_force_to_one_key_a_minute(calibration, tmp_path):
    with_backoff = simulated_brute_force(calibration, 10.0, True, tmp_path / "with")
    without = simulated_brute_force(calibration, 0.1, False, tmp_path / "without")
    # wrong keys at 0, 1, 3, 7, 15, 31 s, then every 32 s doubling up to the 60 s cap
    assert with_backoff.per_minute() == [6, 1, 1, 1, 1, 1, 1, 1, 1, 1]
    assert len(without.attempt_times_s) / 0.1 > 10_000  # per minute: only the bus limits a guesser
    assert with_backoff.unlocked == without.unlocked == 0


def test_the_back_off_holds_on_the_wall_clock(calibration, tmp_path):
    report = real_time_brute_force(calibration, 1.5, tmp_path, seed=1)
    # keys at 0 s and after 1 s; the next one is allowed at 3 s
    assert 1 <= len(report.attempt_times_s) <= 2
    assert report.unlocked == 0
