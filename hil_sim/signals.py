"""Every cyclic signal the virtual engine sends and where its value comes from in the model.

The node builds each message of this table from the DBC (period, layout, E2E) and fills each
signal from its source at the send tick, in the table's order; a DBC signal of a sent message
without a source here, or a source the DBC does not have, stops the engine at start. A new
sensor signal is therefore one entry below (plus its physics in ``hil_sim.model``); a new cyclic
message is one key. HIL_TRUTH is its page 0 here; page 1 is sent per diesel cycle by
``hil_sim.knock_frames``.
"""

from __future__ import annotations

from collections.abc import Callable

from hil_sim.model.engine import EngineModel

__all__ = ["MAX_LAMBDA_TRUTH", "Source", "signal_sources"]

Source = Callable[[int], float | int | str]
"""A signal's physical value (or a choice name such as "SNA") at a tick."""

MAX_LAMBDA_TRUTH = 6.0  # HIL_TRUTH.TrueLambda range


def signal_sources(model: EngineModel) -> dict[str, dict[str, Source]]:
    """Message name -> signal name -> source, in sending order."""
    sensors, lnt = model.sensors, model.lnt
    target_lambda = model.scenario.lnt.target_lambda
    return {
        "ENGINE_SPEED": {"EngineSpeed": sensors.speed_rpm},
        "MAF": {"AirMassFlow": sensors.air_mass_flow_g_per_s},
        "LAMBDA": {"Lambda": sensors.lambda_reading, "SensorState": sensors.lambda_state},
        "LNT_REGEN_REQUEST": {
            "RegenRequest": lambda tick: int(lnt.request),
            "TargetLambda": lambda tick: target_lambda,
            "NoxStorage": lambda tick: lnt.storage_percent,
        },
        "HIL_TRUTH": {
            "TrueAlpha": lambda tick: model.alpha,
            "TrueLambda": lambda tick: min(1.0 / model.phi_mix, MAX_LAMBDA_TRUTH),
            "TrueEthanol": lambda tick: model.ethanol_percent,
            "TrueRegenActive": lambda tick: int(lnt.active),
            "TrueSensorAged": lambda tick: int(model.sensor_aged),
        },
    }
