"""`sim --out`'s trace.mf4 read back with asammdf: every channel of the ECU's step group and of the
engine's truth equals the run's trace, with its unit, and the mode and scheme read as their texts."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from asammdf import MDF

import hil_sim
from ecu_runtime.calibration import Calibration, load_calibration
from ecu_runtime.cli.main import main
from ecu_runtime.cli.sim_cmd import DEFAULT_DIESEL_CALIBRATION
from ecu_runtime.simulation.lockstep import run_scenario
from ecu_runtime.simulation.mdf_trace import (
    KNOCK_COLUMNS,
    STEP_COLUMNS,
    STEP_GROUP,
    TRUTH_COLUMNS,
    TRUTH_GROUP,
    Column,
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


def test_sim_out_writes_the_runs_trace_to_mdf4(calibration: Calibration, tmp_path: Path):
    assert main(["sim", "--scenario", str(SCENARIO), "--out", str(tmp_path)]) == 0
    result = run_scenario(calibration, hil_sim.load_scenario(str(SCENARIO)))
    assert len(result.trace.t) == 800 and len(set(result.trace.mode.tolist())) >= 3
    assert_trace_read_back(tmp_path / "trace.mf4", result.trace, result.scheme)
    with MDF(tmp_path / "trace.mf4") as mdf:
        assert TRUTH_GROUP in group_names(mdf)


def test_a_diesel_sims_trace_has_the_knock_results_of_every_cycle(tmp_path: Path):
    scenario = hil_sim.load_scenario("diesel-blend-switch")
    short = scenario.model_copy(update={"duration_s": 4.0})
    result = run_scenario(load_calibration(DEFAULT_DIESEL_CALIBRATION), short)
    assert result.knock is not None and len(result.knock.t_s) > 20
    write_trace_mdf(tmp_path / "trace.mf4", result.trace, result.scheme, knock=result.knock)
    with MDF(tmp_path / "trace.mf4") as mdf:
        assert_columns(mdf, result.knock, KNOCK_COLUMNS, result.knock.t_s)
