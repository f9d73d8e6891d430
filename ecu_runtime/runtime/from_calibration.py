"""The runtime's settings from a validated calibration: the one place in `runtime` that reads its
sections (control reads its own in `control.from_calibration`)."""

from __future__ import annotations

from ecu_runtime.calibration import Calibration
from ecu_runtime.runtime.modes import ModeSettings


def mode_settings(cal: Calibration) -> ModeSettings:
    return ModeSettings(
        open_loop_lambda=cal.references.open_loop_lambda,
        regen_lambda=cal.references.regen_lambda,
        lambda_warmup_timeout_s=cal.modes.lambda_warmup_timeout_s,
        nominal_air_g_per_s_per_krpm=cal.modes.nominal_air_g_per_s_per_krpm,
        air_ratio_time_constant_s=cal.modes.air_ratio_time_constant_s,
        sample_time_s=cal.plant.sample_time_s,
    )
