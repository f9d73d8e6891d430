"""LQ-integral tracker (3.31) of the Φ reference during LNT regeneration.

    u(k) = −Kx x̂(k) − Ke e(k) + Kr r(k),     e(k+1) = e(k) + y(k) − r(k)        (3.21), (3.31)

Outside closed loop the integrator does not run (it would integrate the lean-operation error of a
loop that is open) and is re-initialised at engagement so that the first closed-loop command
equals the last open-loop one: bumpless to floating-point precision. While u is saturated the
integrator is frozen whenever integrating would push u further into the limit (conditional
integration anti-windup).
"""

from __future__ import annotations

from ecu_runtime.control.plant import Vector3


def _dot3(a: Vector3, b: Vector3) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


class LqIntegralTracker:
    """Integral state e and the saturation bookkeeping between steps."""

    __slots__ = ("e", "engaged", "saturated", "u_max", "u_min")

    def __init__(self, u_min: float, u_max: float) -> None:
        if not 0.0 < u_min < u_max:
            raise ValueError(f"need 0 < u_min < u_max, got u_min={u_min}, u_max={u_max}")
        self.u_min = u_min
        self.u_max = u_max
        self.e = 0.0
        self.engaged = False
        self.saturated = False

    def engage(self, x_hat: Vector3, r: float, u_prev: float, Kx: Vector3, Ke: float, Kr: float) -> None:
        """Choose e so that −Kx x̂ − Ke e + Kr r equals the command applied just before."""
        self.e = (Kr * r - _dot3(Kx, x_hat) - u_prev) / Ke
        self.engaged = True

    def adopt(self, old: LqIntegralTracker) -> None:
        """Continue ``old``'s integration (same gains): its integral state and saturation."""
        self.e = old.e
        self.engaged = old.engaged
        self.saturated = old.saturated

    def state(self) -> tuple[float, bool, bool]:
        """The integral state and the saturation bookkeeping, for `restore` (a replay's checkpoint)."""
        return self.e, self.engaged, self.saturated

    def restore(self, state: tuple[float, bool, bool]) -> None:
        self.e, self.engaged, self.saturated = state

    def disengage(self) -> None:
        """Back to open loop: the integrator is cleared and not integrated until the next engage."""
        self.e = 0.0
        self.engaged = False
        self.saturated = False

    def step(self, x_hat: Vector3, y: float, r: float, Kx: Vector3, Ke: float, Kr: float) -> float:
        """The saturated Φ command for this sample, then e(k+1) with anti-windup."""
        u_free = Kr * r - _dot3(Kx, x_hat) - Ke * self.e
        u = min(max(u_free, self.u_min), self.u_max)
        self.saturated = u != u_free
        error = y - r
        # e grows with a positive error, which lowers u by Ke·error: freeze if that deepens the limit.
        pushes_up = Ke * error < 0.0
        if not self.saturated or (u_free > self.u_max) != pushes_up:
            self.e += error
        return u
