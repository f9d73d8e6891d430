"""Lean-NOx trap: ~4 s of regeneration every ~60 s at steady λ 1.3, a persistent request, limits."""

from __future__ import annotations

import numpy as np
import pytest

from hil_sim.model.lnt import LeanNoxTrap
from hil_sim.scenario import LntSection
from tests.hil_sim.conftest import DB, Rig, steady

REGEN = DB.get_message_by_name("LNT_REGEN_REQUEST")
MAF = DB.get_message_by_name("MAF")


def request_edges(times: np.ndarray, request: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Start times of the requests and their durations."""
    rises = times[1:][np.diff(request) > 0]
    falls = times[1:][np.diff(request) < 0]
    return rises, falls[: len(rises)] - rises[: len(falls)]


def test_regeneration_of_about_4_s_every_60_s_at_steady_lean_lambda_1_3(make_rig) -> None:
    """Closed loop with a feed-forward ECU stand-in: λ 1.3, or the trap's target while it asks."""
    rig: Rig = make_rig(steady())
    air, request, log = rig.engine.truth.air_g_per_s, 0, []
    for k in range(1, 8001):  # 200 s in 25 ms periods
        for frame in rig.run_to(k * 0.025, keep=False):
            if frame.arbitration_id == MAF.frame_id:
                air = MAF.decode(frame.data)["AirMassFlow"]
            elif frame.arbitration_id == REGEN.frame_id:
                request = REGEN.decode(frame.data, decode_choices=False)["RegenRequest"]
                log.append((frame.timestamp, request))
        fuel_mg = 1000.0 * air * 120.0 / 1500.0 / (14.6 * (1.0 if request else 1.3))
        rig.command(0.3 + fuel_mg / 12.0)
    times, requests = np.array(log).T
    starts, durations = request_edges(times, requests)
    assert len(starts) == 3
    assert np.diff(starts) == pytest.approx([60.0, 60.0], abs=4.0)
    assert durations == pytest.approx([4.0] * 3, abs=1.5)  # ± the injector and MAF noise around λ 1.0
    assert durations.mean() == pytest.approx(4.0, abs=0.7)


def test_the_request_persists_while_the_ecu_keeps_running_lean() -> None:
    trap = LeanNoxTrap(LntSection(initial_storage_percent=79.0))
    for _ in range(30_000):  # 300 s at λ 1.3
        trap.step(0.01, 1.3, 2.9)
        assert trap.storage_percent <= 100.0
    assert trap.request
    assert trap.storage_percent > 99.0


def test_a_regeneration_ends_after_max_regen_s_and_is_retried_later() -> None:
    config = LntSection(
        initial_storage_percent=85.0, max_regen_s=2.0, retry_after_s=5.0, regen_rate_per_s=0.01
    )
    trap = LeanNoxTrap(config)
    history = []
    for _ in range(1000):  # 10 s at λ 1.0, too weak a regeneration to empty the trap
        trap.step(0.01, 1.0, 2.9)
        history.append(trap.request)
    assert history[0] and not history[250]  # ended after 2 s of active regeneration
    assert history.index(True, 250) == pytest.approx(200 + 500, abs=2)  # asked again after the hold-off


def test_storage_fills_faster_with_more_air_flow() -> None:
    low, high = LeanNoxTrap(LntSection()), LeanNoxTrap(LntSection())
    low.step(0.01, 1.3, 2.9)
    high.step(0.01, 1.3, 5.8)
    assert high.storage_percent - 10.0 == pytest.approx(2.0 * (low.storage_percent - 10.0))


def test_the_trap_reports_regeneration_active_only_when_rich_enough() -> None:
    trap = LeanNoxTrap(LntSection())
    trap.step(0.01, 1.0, 2.9)
    assert trap.active
    trap.step(0.01, 1.05, 2.9)
    assert not trap.active
