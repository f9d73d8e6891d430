"""`ecu-runtime analyze`: the LMI robust-stability test of Section 3.4 on a calibration's design."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

from ecu_runtime.analysis.closed_loop import FORMS
from ecu_runtime.console.commands import add_command_parser
from ecu_runtime.console.output import emit, format_vector

if TYPE_CHECKING:
    import numpy as np

    from ecu_runtime.analysis.lmi import LmiResult
    from ecu_runtime.calibration import Calibration


def register(sub: argparse._SubParsersAction) -> None:
    parser = add_command_parser(sub, "analyze")
    parser.add_argument("--calibration", required=True, help="calibration TOML file")
    bound = parser.add_mutually_exclusive_group(required=True)
    bound.add_argument("--rate-bound", type=float, metavar="B", help="test at rate bound b in [0, 1]")
    bound.add_argument("--max-rate-bound", action="store_true", help="largest feasible b by bisection")
    bound.add_argument(
        "--gate",
        action="store_true",
        help="the test calibration writes must pass: every speed breakpoint at adaptation.rate_bound",
    )
    parser.add_argument(
        "--speed-varying", action="store_true", help="τ1, τ2 over the calibrated speed range × δ (4 vertices)"
    )
    parser.add_argument(
        "--form",
        choices=FORMS,
        default="predict-update",
        help="closed loop: the runtime's estimator (default) or (3.35)-(3.36) as printed",
    )
    parser.add_argument("--air-error", type=float, default=0.0, metavar="E", help="ε_air of (3.40)")
    parser.add_argument("--json", action="store_true", help="one JSON object on stdout")
    parser.set_defaults(run=run)


def vertices_for(cal: Calibration, speed_varying: bool, form: str, air_error: float) -> list[np.ndarray]:
    """The polytope vertices A_CL of (3.41)–(3.42), or of Figure 3-5 with the speed range."""
    import numpy as np

    from ecu_runtime.analysis.robust import fuel_gain_polytope, speed_fuel_polytope
    from ecu_runtime.control.design import kalman_gain, lq_integral_gain
    from ecu_runtime.control.from_calibration import plant_at

    p = cal.plant
    plant = plant_at(cal, p.reference_speed_rpm)
    kalman = kalman_gain(plant, cal.lqg.W, cal.lqg.V)
    tracker = lq_integral_gain(plant, np.array(cal.lqg.Q, dtype=float), cal.lqg.R)
    sigmas = (p.stoich_afr_base, p.stoich_afr_blend)
    if not speed_varying:
        return list(fuel_gain_polytope(plant, kalman, tracker, *sigmas, air_error=air_error, form=form))
    return list(
        speed_fuel_polytope(
            p.tau1_s,
            p.tau2_s,
            p.tau3_s,
            p.reference_speed_rpm,
            p.speed_min_rpm,
            p.speed_max_rpm,
            p.sample_time_s,
            kalman.Kf,
            tracker.Kx,
            tracker.Ke,
            *sigmas,
            air_error=air_error,
            form=form,
        )
    )


def run(args: argparse.Namespace) -> int:
    if args.rate_bound is not None and not 0.0 <= args.rate_bound <= 1.0:
        raise ValueError(f"--rate-bound must be in [0, 1], got {args.rate_bound}")
    from ecu_runtime.analysis.closed_loop import delta_range
    from ecu_runtime.analysis.lmi import check, max_rate_bound
    from ecu_runtime.analysis.robust import spectral_radii
    from ecu_runtime.calibration import load_calibration

    cal = load_calibration(args.calibration)
    if args.gate:
        return run_gate(cal, args.json)
    vertices = vertices_for(cal, args.speed_varying, args.form, args.air_error)
    summary = {
        "case": "speed-varying" if args.speed_varying else "fuel-gain",
        "form": args.form,
        "air_error": args.air_error,
        "delta_range": delta_range(cal.plant.stoich_afr_base, cal.plant.stoich_afr_blend, args.air_error),
        "vertex_spectral_radius": spectral_radii(vertices),
    }
    if args.max_rate_bound:
        search = max_rate_bound(vertices)
        result = search.result
        summary |= {
            "feasible": search.b_max is not None,
            "rate_bound": search.b_max,
            "rate_bound_refuted": search.b_infeasible,
            "evaluations": search.evaluations,
        }
    else:
        result = check(vertices, args.rate_bound)
        summary |= {"feasible": result.feasible, "rate_bound": args.rate_bound}
    summary |= result_fields(result)
    return emit(summary, args.json, as_text)


def run_gate(cal: Calibration, as_json: bool) -> int:
    """The robust-stability gate of calibration writes (analysis/gate.py) on `cal`."""
    import dataclasses

    from ecu_runtime.analysis.gate import adaptation_rate, certify, gate_parameters

    params = gate_parameters(cal)
    rate = adaptation_rate(cal)
    too_fast = rate.refusal(params.rate_bound)
    verdict = certify(params)
    summary = {
        "case": "gate",
        "delta_range": (params.delta_min, params.delta_max),
        "adaptation_rate": dataclasses.asdict(rate),
        **dataclasses.asdict(verdict),
        "passed": verdict.passed and too_fast is None,
        "reason": too_fast or verdict.reason,
    }
    return emit(summary, as_json, gate_text)


def gate_text(s: dict) -> str:
    return "\n".join(
        [
            "gate on calibration writes: the fuel-gain polytope at every speed breakpoint of the table",
            f"δ range from the α limits: [{s['delta_range'][0]:.4f}, {s['delta_range'][1]:.4f}]",
            f"the adaptation (Γ up to {s['adaptation_rate']['gain']:g}) moves δ by at most "
            f"{s['adaptation_rate']['rate']:.3g} of its range per sample; the certificate must hold at "
            f"b = {s['rate_bound']:g} and b must cover that",
            ("PASSED" if s["passed"] else "REFUSED") + f": {s['reason']}",
            f"{s['breakpoints']} breakpoints decided, {s['solves']} full LMI solves, {s['elapsed_s']:.2f} s",
            *meaning("δ"),
        ]
    )


def meaning(parameter: str) -> list[str]:
    """What b and the margin mean, in words, for a user reading the verdict."""
    from ecu_runtime.analysis.lmi import DEFAULT_MIN_MARGIN

    return [
        f"b is the largest change of the scheduling parameter ({parameter}) between two samples, as a "
        "fraction of its range, for which the certificate holds: b = 1 any variation, b = 0 frozen.",
        "The margin is the smallest eigenvalue of the LMI blocks relative to P's scale: how far the "
        f"certificate is from failing; solver noise is ~1e-8, so below {DEFAULT_MIN_MARGIN:g} it is not "
        "trusted.",
    ]


def result_fields(result: LmiResult) -> dict:
    return {
        "solver_status": result.status,
        "verified_margin": result.verified_margin,
        "n_lmis": result.n_lmis,
        "solve_time_s": result.solve_time_s,
        "P": list(result.P) if result.P is not None else None,
    }


def as_text(s: dict) -> str:
    verdict = "FEASIBLE (robustly stable)" if s["feasible"] else "INFEASIBLE (stability not proven)"
    lines = [
        f"LMI test (3.55)-(3.56), {s['case']} polytope, {s['form']} closed loop, ε_air = {s['air_error']:g}",
        f"δ range (3.40): [{s['delta_range'][0]:.4f}, {s['delta_range'][1]:.4f}]",
        f"vertex spectral radii: {format_vector(s['vertex_spectral_radius'])}",
    ]
    if "evaluations" in s:
        refuted = s["rate_bound_refuted"]
        lines.append(
            f"largest feasible rate bound b = {s['rate_bound']}"
            + (
                f" (b = {refuted:.4f} refuted)"
                if refuted is not None
                else " (b = 1: arbitrarily fast variation)"
            )
            + f", {s['evaluations']} LMI solves"
        )
    lines.append(
        f"{verdict} at b = {s['rate_bound']}; {s['n_lmis']} LMIs, "
        f"verified margin {s['verified_margin']:.2e}, solver {s['solver_status']}, {s['solve_time_s']:.2f} s"
    )
    lines += meaning("speed and δ" if s["case"] == "speed-varying" else "δ")
    return "\n".join(lines)
