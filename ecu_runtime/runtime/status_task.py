"""The 100 ms status task: ECU_STATUS from the AFR task's last status and the deadline monitor."""

from __future__ import annotations

from ecu_runtime.can.bus import Transmit
from ecu_runtime.can.codec import TxMessage
from ecu_runtime.control.adaptation import Scheme
from ecu_runtime.runtime.afr_task import AfrTask
from ecu_runtime.runtime.timing import DeadlineMonitor

SCHEME_CODES = {
    Scheme.REGULAR: "REGULAR",
    Scheme.SEMI_ACTIVE: "SEMI_ACTIVE",
    Scheme.DUAL_GAIN: "DUAL_GAIN",
    Scheme.SCHEDULED: "SCHEDULED",
}
DEADLINE_MISSES_MAX = 255


class StatusTask:
    period_steps = 4

    def __init__(
        self,
        afr: AfrTask,
        deadlines: DeadlineMonitor,
        ecu_status: TxMessage,
        send: Transmit,
    ) -> None:
        self.afr = afr
        self.deadlines = deadlines
        self.ecu_status = ecu_status
        self.send = send

    def state(self) -> int:
        """ECU_STATUS's E2E counter, for `restore` (a replay's checkpoint)."""
        return self.ecu_status.counter

    def restore(self, counter: int) -> None:
        self.ecu_status.counter = counter

    def on_step(self, now_s: float) -> None:
        s = self.afr.status
        if s is None:
            return
        self.ecu_status.send(
            self.send,
            {
                "Mode": int(s.mode),
                "AlphaHat": s.alpha_hat,
                "Scheme": SCHEME_CODES[self.afr.controller.adaptation_gains.scheme],
                "EthanolContent": min(max(s.ethanol_percent, 0.0), 100.0),
                "LambdaEstimate": min(max(s.lambda_estimate, 0.0), 4.0),
                "LambdaValid": int(s.lambda_valid),
                "MafValid": int(s.maf_valid),
                "SpeedValid": int(s.speed_valid),
                "AdaptationActive": int(s.adaptation_active),
                "DeadlineMisses": min(self.deadlines.overruns, DEADLINE_MISSES_MAX),
            },
        )
