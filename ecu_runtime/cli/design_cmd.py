"""`ecu-runtime design`: the gains at the reference speed and a summary of the speed table."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

from ecu_runtime.console.commands import add_command_parser
from ecu_runtime.console.output import format_matrix, format_vector, print_json

if TYPE_CHECKING:
    from ecu_runtime.control.report import DesignReport


def register(sub: argparse._SubParsersAction) -> None:
    parser = add_command_parser(sub, "design")
    parser.add_argument("--calibration", required=True, help="calibration TOML file")
    parser.add_argument("--json", action="store_true", help="one JSON object on stdout")
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from ecu_runtime.calibration import load_calibration
    from ecu_runtime.control.report import design_report, table_rows

    cal = load_calibration(args.calibration)
    report = design_report(cal)
    rows = table_rows(report.table)
    if args.json:
        print_json(as_json(report, rows, cal.plant.reference_speed_rpm))
    else:
        print(as_text(report, rows, cal.plant.reference_speed_rpm))
    return 0


def as_json(report: DesignReport, rows: list, reference_speed_rpm: float) -> dict:
    return {
        "reference_speed_rpm": reference_speed_rpm,
        "A": report.A,
        "B": report.B.ravel(),
        "C": report.C.ravel(),
        "Kf": report.Kf,
        "Kx": report.Kx,
        "Ke": report.Ke,
        "Kr": report.Kr,
        "Kr_printed_formula": report.Kr_printed_formula,
        "closed_loop_eig_abs": report.closed_loop_eig_abs,
        "estimator_eig_abs": report.estimator_eig_abs,
        "filter_riccati_residual": report.filter_riccati_residual,
        "control_riccati_residual": report.control_riccati_residual,
        "speed_table": {
            "interpolation": "linear in engine speed, clamped at the ends",
            "points": len(rows),
            "design_time_s": report.table_design_time_s,
            "max_closed_loop_radius": max(row.closed_loop_radius for row in rows),
            "max_estimator_radius": max(row.estimator_radius for row in rows),
            "rows": [
                {
                    "speed_rpm": row.speed_rpm,
                    "Kf": row.Kf,
                    "Kx": row.Kx,
                    "Ke": row.Ke,
                    "closed_loop_radius": row.closed_loop_radius,
                    "estimator_radius": row.estimator_radius,
                }
                for row in rows
            ],
        },
    }


def as_text(report: DesignReport, rows: list, reference_speed_rpm: float) -> str:
    lines = [
        f"Design at the reference speed {reference_speed_rpm:g} rpm (ZOH, eq 3.10)",
        format_matrix("A", report.A),
        format_matrix("B", report.B.T),
        "",
        f"Kf = {format_vector(report.Kf)}   (eqs 3.19-3.20, predict/update form)",
        f"Kx = {format_vector(report.Kx)}   Ke = {report.Ke:.4f}   (eqs 3.25-3.29)",
        f"Kr = {report.Kr:.4f} from the calibration; eqs 3.27-3.28 as printed give "
        f"{report.Kr_printed_formula:.4f} (see docs/control.md)",
        f"|eig(Ã - B̃K)|       = {format_vector(report.closed_loop_eig_abs)}",
        f"|eig((I - Kf C) A)| = {format_vector(report.estimator_eig_abs)}",
        f"Riccati residuals: filter {report.filter_riccati_residual:.1e}, "
        f"control {report.control_riccati_residual:.1e}",
        "",
        f"Speed table: {len(rows)} designs, {rows[0].speed_rpm:g}-{rows[-1].speed_rpm:g} rpm, "
        f"designed in {report.table_design_time_s * 1000:.0f} ms; linear interpolation in speed",
        f"{'speed_rpm':>10} {'Kx':>26} {'Ke':>8} {'Kf':>26} {'rho_loop':>9} {'rho_est':>8}",
    ]
    step = max(1, len(rows) // 8)
    shown = rows[::step] + ([rows[-1]] if (len(rows) - 1) % step else [])
    lines += [
        f"{row.speed_rpm:10.0f} {format_vector(row.Kx):>26} {row.Ke:8.4f} {format_vector(row.Kf):>26} "
        f"{row.closed_loop_radius:9.4f} {row.estimator_radius:8.4f}"
        for row in shown
    ]
    return "\n".join(lines)
