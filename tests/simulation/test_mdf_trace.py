"""`sim --out`'s trace.mf4 read back with asammdf: every channel of the ECU's step group and of the
engine's truth equals the run's trace, with its unit, and the mode and scheme read as their texts;
the 100 ms group holds each ECU_STATUS the runtime sent, and the bus logging decodes to the run's
frames with the DBC."""

from __future__ import annotations

from pathlib import Path

import can
import numpy as np
from asammdf import MDF

import hil_sim
from ecu_runtime.calibration import Calibration, load_calibration
from ecu_runtime.can.contract import DEFAULT_DBC, load_contract
from ecu_runtime.cli.main import main
from ecu_runtime.cli.sim_cmd import DEFAULT_DIESEL_CALIBRATION
from ecu_runtime.runtime.status_task import SCHEME_CODES
from ecu_runtime.simulation.lockstep import run_scenario
from ecu_runtime.simulation.mdf_trace import (
    KNOCK_COLUMNS,
    STATUS_GROUP,
    STEP_COLUMNS,
    STEP_GROUP,
    TRUTH_COLUMNS,
    TRUTH_GROUP,
    Column,
    status_channel,
    write_trace_mdf,
)
from ecu_runtime.simulation.recorder import Trace

SCENARIO = Path(__file__).parents[1] / "replay" / "scenarios" / "switch-and-regen-20s.toml"


def group_names(mdf: MDF) -> list[str]:
    return [group.channel_group.acq_name for group in mdf.groups]


def assert_columns(mdf: MDF, record: object, columns: tuple[Column, ...], t: np.ndarray) -> None:
    start = mdf.header.start_time.timestamp()
    for column in columns:
        channel = mdf.get(column.name)
        np.testing.assert_array_equal(channel.samples, getattr(record, column.field), err_msg=column.name)
        np.testing.assert_allclose(channel.timestamps + start, t, rtol=0, atol=1e-9)
        assert channel.unit == column.unit and channel.comment == column.comment


def assert_trace_read_back(path: Path, trace: Trace, scheme: str) -> None:
    """trace.mf4 at `path` holds `trace`: each step channel, the truth if the run has one, the
    mode's and the scheme's texts."""
    with MDF(path) as mdf:
        assert STEP_GROUP in group_names(mdf)
        assert_columns(mdf, trace, STEP_COLUMNS, trace.t)
        if np.isfinite(trace.alpha_true).any():
            assert_columns(mdf, trace, TRUTH_COLUMNS, trace.t)
        else:
            assert TRUTH_GROUP not in group_names(mdf)
        np.testing.assert_array_equal(mdf.get("mode", raw=True).samples, trace.mode)
        modes = mdf.get("mode", raw=False).samples.tolist()
        assert modes == [
            {0: b"INIT", 1: b"OPEN_LOOP", 2: b"REGEN", 3: b"LIMP"}[m] for m in trace.mode.tolist()
        ]
        assert set(mdf.get("adaptation_scheme", raw=False).samples.tolist()) == {scheme.encode()}


def assert_status_read_back(path: Path, sent: list[can.Message]) -> None:
    """The 100 ms group of trace.mf4 at `path` holds every ECU_STATUS of `sent` (the runtime's own
    frames), each signal as cantools decodes it, with the DBC's unit, Mode and Scheme as texts."""
    message = load_contract().get_message_by_name("ECU_STATUS")
    frames = [m for m in sent if m.arbitration_id == message.frame_id]
    assert len(frames) > 10
    stamps = np.array([m.timestamp for m in frames])
    np.testing.assert_allclose(np.diff(stamps), 0.1, atol=1e-5)  # the status task's raster
    with MDF(path) as mdf:
        assert STATUS_GROUP in group_names(mdf)
        start = mdf.header.start_time.timestamp()
        for signal in message.signals[2:]:  # after the E2E fields
            channel = mdf.get(status_channel(signal.name), raw=True)
            expected = [message.decode(m.data, decode_choices=False)[signal.name] for m in frames]
            np.testing.assert_allclose(channel.samples, expected, rtol=0, atol=1e-9, err_msg=signal.name)
            np.testing.assert_allclose(channel.timestamps + start, stamps, rtol=0, atol=1e-9)
            assert channel.unit == ("" if signal.unit in (None, "-") else signal.unit)
        modes = mdf.get("status_mode", raw=False).samples.tolist()
        assert modes == [message.decode(m.data)["Mode"].name.encode() for m in frames]
        assert {s.decode() for s in mdf.get("status_scheme", raw=False).samples.tolist()} <= set(
            SCHEME_CODES.values()
        )


def assert_bus_decodes_as(mf4: Path, frames: list[can.Message]) -> None:
    """asammdf decodes the bus logging in `mf4` with its attached DBC to the signals of `frames`."""
    with MDF(mf4) as mdf:
        (attachment,) = mdf.attachments
        assert attachment.file_name.endswith("engine.dbc")
        decoded = mdf.extract_bus_logging({"CAN": [(str(DEFAULT_DBC), 0)]})
    db = load_contract()
    checked = 0
    for message in db.messages:
        payloads = [m.data for m in frames if m.arbitration_id == message.frame_id]
        if not payloads:
            continue
        signal = message.signals[-1]
        expected = np.array([message.decode(p, decode_choices=False)[signal.name] for p in payloads], float)
        if signal.minimum is not None and signal.maximum is not None:  # asammdf: NaN out of the range
            expected[(expected < signal.minimum) | (expected > signal.maximum)] = np.nan
        channel = decoded.get(f"{message.name}.{signal.name}")
        np.testing.assert_allclose(channel.samples.astype(float), expected)
        checked += 1
    assert checked >= 3


def test_sim_out_writes_the_runs_trace_to_mdf4(calibration: Calibration, tmp_path: Path):
    assert main(["sim", "--scenario", str(SCENARIO), "--out", str(tmp_path)]) == 0
    result = run_scenario(calibration, hil_sim.load_scenario(str(SCENARIO)), frames=True)
    assert len(result.trace.t) == 800 and len(set(result.trace.mode.tolist())) >= 3
    assert result.frames is not None
    assert_trace_read_back(tmp_path / "trace.mf4", result.trace, result.scheme)
    assert_status_read_back(tmp_path / "trace.mf4", result.frames.messages())
    assert_bus_decodes_as(tmp_path / "trace.mf4", result.frames.messages())
    with MDF(tmp_path / "trace.mf4") as mdf:
        assert TRUTH_GROUP in group_names(mdf)


def test_the_bus_of_a_sim_is_its_frames_in_time_order(calibration: Calibration):
    """The sensor frames at their send times, each command stamped with the release that sent it."""
    result = run_scenario(calibration, hil_sim.load_scenario(str(SCENARIO)), frames=True)
    assert result.frames is not None
    t = result.frames.timestamp
    assert np.all(np.diff(t) >= 0)
    db = load_contract()
    commands = result.frames.take(
        result.frames.arbitration_id == db.get_message_by_name("INJECTOR_CMD").frame_id
    )
    np.testing.assert_allclose(commands.timestamp, result.trace.t[: len(commands)], rtol=0, atol=1e-6)
    assert len(commands) == len(result.trace.t)
    plain = run_scenario(calibration, hil_sim.load_scenario(str(SCENARIO)))
    np.testing.assert_array_equal(plain.trace.phi_command, result.trace.phi_command)  # the tap only listens


def test_a_diesel_sims_trace_has_the_knock_results_of_every_cycle(tmp_path: Path):
    scenario = hil_sim.load_scenario("diesel-blend-switch")
    short = scenario.model_copy(update={"duration_s": 4.0})
    result = run_scenario(load_calibration(DEFAULT_DIESEL_CALIBRATION), short)
    assert result.knock is not None and len(result.knock.t_s) > 20
    write_trace_mdf(tmp_path / "trace.mf4", result.trace, result.scheme, knock=result.knock)
    with MDF(tmp_path / "trace.mf4") as mdf:
        assert_columns(mdf, result.knock, KNOCK_COLUMNS, result.knock.t_s)
