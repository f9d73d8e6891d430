"""The soak, a few seconds of it: every figure of the report is there and sane, none timed."""

from __future__ import annotations

import math

import pytest

from campaigns.soak import OPERATING_POINTS, RSS_LIMIT_MB_PER_H, report_lines, run_soak, soak_scenario

SECONDS = 3.0


@pytest.fixture(scope="module")
def report():
    return run_soak(SECONDS / 60)


def test_the_short_soak_reports_memory_exceptions_and_releases(report) -> None:
    assert report.rss_start_mb > 50 and report.rss_end_mb > 50  # the interpreter, numpy, scipy at least
    assert report.rss_samples >= 10 and math.isfinite(report.rss_growth_mb_per_h)
    assert report.rss_fit_after_s == pytest.approx(report.wall_s / 2)  # no first minute to leave out
    assert report.exceptions == 0 and report.logged_warnings == 0 and report.log_lines == []
    assert report.steps + report.deadline_misses == pytest.approx(SECONDS / 0.025, abs=3)
    for figures in (report.lateness_ms, report.lateness_first_tenth_ms, report.lateness_last_tenth_ms):
        assert 0.0 <= figures["p50"] <= figures["p99"]
    assert report.lateness_ms["p99"] <= report.lateness_ms["max"]
    assert report.mode_share["OPEN_LOOP"] > 0.3  # past the 1 s λ warm-up, the engine's inputs taken
    assert sum(report.mode_share.values()) == pytest.approx(1.0)
    assert report.summary["bus"]["send_errors"] == 0 and report.summary["rx"]["LAMBDA"]["accepted"] > 50
    lines = report_lines(report)
    assert lines[1].startswith("RSS: start ") and "MB/h" in lines[1]
    assert lines[-1].endswith(": met" if report.met else ": NOT met")
    assert report.met == (report.rss_growth_mb_per_h <= RSS_LIMIT_MB_PER_H)


def test_the_scenario_of_a_half_hour_changes_operating_point_and_fuel_and_outlasts_the_run() -> None:
    scenario = soak_scenario(30)
    assert scenario.duration_s > 30 * 60
    held = {(p.speed_rpm, p.load) for p in scenario.profile}
    assert held == set(OPERATING_POINTS)
    assert [(s.start_s, s.to_ethanol_percent) for s in scenario.fuel.segments] == [
        (600.0, 85.0),
        (1200.0, 0.0),
        (1800.0, 85.0),
    ]
    assert scenario.lnt.initial_storage_percent > scenario.lnt.low_percent  # a regeneration early on
