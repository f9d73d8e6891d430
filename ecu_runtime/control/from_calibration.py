"""Builds the control objects from a validated calibration: the one place that reads its sections."""

from __future__ import annotations

import numpy as np

from ecu_runtime.calibration import Calibration
from ecu_runtime.control.adaptation import AdaptationGains, FuelGainAdapter, Scheme
from ecu_runtime.control.afr_controller import AfrController
from ecu_runtime.control.estimator import StateEstimator
from ecu_runtime.control.fueling import InjectorModel
from ecu_runtime.control.gain_table import GainTable, SpeedDesignParameters
from ecu_runtime.control.plant import DiscretePlant, discretise, scale_with_speed
from ecu_runtime.control.tracker import LqIntegralTracker


def speed_design_parameters(cal: Calibration) -> SpeedDesignParameters:
    p, w = cal.plant, cal.lqg
    return SpeedDesignParameters(
        tau1_s=p.tau1_s,
        tau2_s=p.tau2_s,
        tau3_s=p.tau3_s,
        reference_speed_rpm=p.reference_speed_rpm,
        sample_time_s=p.sample_time_s,
        speed_min_rpm=p.speed_min_rpm,
        speed_max_rpm=p.speed_max_rpm,
        speed_step_rpm=p.speed_table_step_rpm,
        Q=np.array(w.Q, dtype=float),
        R=w.R,
        W=w.W,
        V=w.V,
    )


def plant_at(cal: Calibration, speed_rpm: float) -> DiscretePlant:
    """The discretised plant of eq (3.10) at one engine speed."""
    p = cal.plant
    taus = scale_with_speed(p.tau1_s, p.tau2_s, p.tau3_s, speed_rpm, p.reference_speed_rpm)
    return discretise(taus, p.sample_time_s)


def adaptation_gains(cal: Calibration) -> AdaptationGains:
    a = cal.adaptation
    return AdaptationGains(
        scheme=Scheme(a.scheme),
        gain_regular=a.gain_regular,
        gain_open_loop=a.gain_open_loop,
        gain_regen=a.gain_regen,
        schedule_lambda_error=tuple(a.schedule_lambda_error),
        schedule_gain=tuple(a.schedule_gain),
    )


def restarted_alpha(old: Calibration, new: Calibration) -> float | None:
    """The α̂ a change from ``old`` to ``new`` restarts the estimate from: a new alpha_initial asks
    for a fresh start from it; None when it is unchanged and the learned estimate carries on."""
    alpha = new.adaptation.alpha_initial
    return alpha if alpha != old.adaptation.alpha_initial else None


def build_controller(cal: Calibration, table: GainTable | None = None) -> AfrController:
    """A fresh AFR controller; pass `table` to reuse a gain table designed for the same calibration."""
    p, a, inj = cal.plant, cal.adaptation, cal.injector
    adapter = FuelGainAdapter(
        alpha_initial=a.alpha_initial,
        alpha_min=a.alpha_min,
        alpha_max=a.alpha_max,
        normalisation=a.normalisation,
        sigma_base=p.stoich_afr_base,
        inhibit_after_transition_s=a.inhibit_after_transition_s,
        sample_time_s=p.sample_time_s,
    )
    injector = InjectorModel(
        static_flow_g_per_s=inj.static_flow_g_per_s,
        dead_time_ms=inj.dead_time_ms,
        min_pulse_ms=inj.min_pulse_ms,
        max_pulse_ms=inj.max_pulse_ms,
        cylinders=p.cylinders,
    )
    return AfrController(
        table=table if table is not None else GainTable(speed_design_parameters(cal)),
        estimator=StateEstimator(),
        tracker=LqIntegralTracker(cal.lqg.u_min, cal.lqg.u_max),
        adapter=adapter,
        gains=adaptation_gains(cal),
        injector=injector,
        Kr=cal.lqg.Kr,
        alpha_blend=p.stoich_afr_blend / p.stoich_afr_base,
        blend_ethanol_percent=p.blend_ethanol_percent,
    )
