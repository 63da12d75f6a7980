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

__all__ = ["LinearModel", "static_gains", "steady_state_for_output", "is_affine"]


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


def is_affine(plant: "Plant", d_rows: np.ndarray | None = None, rng_seed: int = 0, tol: float = 1e-9) -> bool:
    """Whether ``f`` and ``h`` are affine in ``(x, u)``: the linearisation at ``x0`` and the mid
    input compared with ``f``/``h`` at six random states (``x0 ± 10·(1 + |x0|)``), inputs within the
    bounds and disturbance rows of ``d_rows`` (default the nominal disturbance), to ``tol``
    relative.  The linear plants pass (their linearisation is exact anywhere); a plant with any
    nonlinearity in the sampled region does not."""
    nx, nu = plant.nx, plant.nu
    rng = np.random.default_rng(rng_seed)
    rows = (np.zeros((0, 0)) if plant.nd == 0 else
            np.asarray(plant.d_nominal if d_rows is None else d_rows, dtype=float).reshape(-1, plant.nd))
    u_lo, u_hi = np.asarray(plant.u_min, dtype=float), np.asarray(plant.u_max, dtype=float)
    x_ref = np.asarray(plant.x0, dtype=float)
    scale = 1.0 + np.abs(x_ref)
    d0 = rows[0] if len(rows) else np.zeros(plant.nd)
    lm = plant.linearize(x_ref, 0.5 * (u_lo + u_hi), d0)

    def f(x, u, d, dn):
        return np.asarray(plant.f(x, u, d, dn), dtype=float).reshape(nx)
    h0 = plant.output(np.zeros(nx))
    for _ in range(6):
        x = x_ref + scale * rng.uniform(-10.0, 10.0, nx)
        u = rng.uniform(u_lo, u_hi)
        k = int(rng.integers(0, max(1, len(rows) - 1)))
        d, dn = (rows[k], rows[min(k + 1, len(rows) - 1)]) if len(rows) else (np.zeros(0), np.zeros(0))
        got = f(x, u, d, dn)
        want = lm.A @ x + lm.B @ u + f(np.zeros(nx), np.zeros(nu), d, dn)
        if np.any(np.abs(got - want) > tol * (1.0 + np.abs(got))):
            return False
        y = plant.output(x)
        if np.any(np.abs(y - (lm.C @ x + h0)) > tol * (1.0 + np.abs(y))):
            return False
    return True

