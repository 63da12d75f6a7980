"""Linear models of the plants: the linearisation record, its steady-state gain, the steady
operating point for an output target, and python-control LTI objects — written once, used by every
controller family (PID tuning, both MPCs, DDPG's action basis)."""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import scipy.optimize

if TYPE_CHECKING:  # pragma: no cover
    from .base import Plant

__all__ = ["LinearModel", "static_gains", "steady_state_for_output"]


@dataclass(frozen=True)
class LinearModel:
    """Discrete-time linearisation ``δx+ = A δx + B δu + Bd δd``, ``δy = C δx`` around
    ``(x_op, u_op, d_op)``; ``f_op = f(x_op, u_op, d_op) - x_op`` is the residual (zero at a
    steady state), so ``x+ ≈ x_op + f_op + A δx + B δu + Bd δd``."""

    A: np.ndarray
    B: np.ndarray
    Bd: np.ndarray
    C: np.ndarray
    x_op: np.ndarray
    u_op: np.ndarray
    d_op: np.ndarray
    f_op: np.ndarray
    dt: float

    def static_gains(self) -> tuple[np.ndarray, np.ndarray]:
        """See :func:`static_gains`."""
        return static_gains(self)

    def to_lti(self, inputs: str = "u") -> Any:
        """A python-control ``StateSpace`` (sample time ``dt``) from ``u`` (``inputs="u"``), the
        measured disturbances (``"d"``) or both (``"ud"``, columns ``[u, d]``) to ``δy``."""
        import control
        B = {"u": self.B, "d": self.Bd, "ud": np.hstack([self.B, self.Bd])}[inputs]
        return control.ss(self.A, B, self.C, np.zeros((self.C.shape[0], B.shape[1])), self.dt)


def static_gains(lm: LinearModel) -> tuple[np.ndarray, np.ndarray]:
    """Steady-state gains ``G0 = C(I − A)⁻¹B`` (inputs) and ``Gd0 = C(I − A)⁻¹Bd`` (measured
    disturbances; shape ``(ny, 0)`` for plants without) of a linear model."""
    eye = np.eye(lm.A.shape[0])
    G0 = lm.C @ np.linalg.solve(eye - lm.A, lm.B)
    Gd0 = lm.C @ np.linalg.solve(eye - lm.A, lm.Bd) if lm.Bd.size else np.zeros((lm.C.shape[0], 0))
    return G0, Gd0


def steady_state_for_output(plant: "Plant", y_target: np.ndarray,
                            d: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Steady state ``(x, u)`` whose output is ``y_target`` at constant disturbance ``d``.

    One input: bracketing root search on ``[u_min, u_max]`` (the nearer bound if the target is
    out of reach).  Several inputs: Newton's method on the steady-state gain (exact in one step for
    the linear plants; the input is not clipped, so the point may lie outside the bounds)."""
    y_target = np.asarray(y_target, dtype=float).reshape(plant.ny)
    dd = None if d is None else np.asarray(d, dtype=float)
    if plant.nu == 1 and plant.ny == 1:
        lo, hi = float(plant.u_min[0]), float(plant.u_max[0])

        def gap(u: float) -> float:
            return float(plant.output(plant.steady_state(np.array([u]), dd))[0] - y_target[0])

        g_lo, g_hi = gap(lo), gap(hi)
        if g_lo * g_hi > 0.0:
            u = lo if abs(g_lo) < abs(g_hi) else hi
        else:
            u = float(scipy.optimize.brentq(gap, lo, hi, xtol=1e-10))
        u_op = np.array([u])
        return plant.steady_state(u_op, dd), u_op
    u_op = 0.5 * (np.asarray(plant.u_min, dtype=float) + np.asarray(plant.u_max, dtype=float))
    for _ in range(20):
        x = plant.steady_state(u_op, dd)
        r = y_target - plant.output(x)
        if np.max(np.abs(r)) < 1e-10:
            break
        G0, _ = static_gains(plant.linearize(x, u_op, dd))
        u_op = u_op + np.linalg.solve(G0, r)
    return plant.steady_state(u_op, dd), u_op
