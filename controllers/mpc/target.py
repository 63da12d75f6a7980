"""The steady-state target ``(x_s, u_s)`` of the MPCs: the model steady state, with the
disturbance estimate ŵ, whose output is the setpoint (closed form for the linear model, a damped
reduced Newton iteration for the nonlinear plant; the closest reachable steady state when the
setpoint is out of reach)."""
from __future__ import annotations

import casadi as ca
import numpy as np
import scipy.optimize

from plants.base import Plant
from plants.linear import LinearModel, static_gains

__all__ = ["SteadyStateTarget", "within"]


def within(v: list[float], lo: list[float], hi: list[float]) -> bool:
    """``lo ≤ v ≤ hi`` element-wise on plain floats (``False`` for NaN): the test of
    ``(v >= lo).all() and (v <= hi).all()`` on arrays, without numpy's per-call overhead at these
    sizes (1–2 inputs: ≈ 0.3 µs instead of ≈ 2 µs)."""
    for a, l, h in zip(v, lo, hi):
        if not l <= a <= h:
            return False
    return True


class SteadyStateTarget:
    """The steady state ``(x_s, u_s)`` of the prediction model with the disturbance estimate::

        x_s = F(x_s, u_s, d) + ŵ,    C x_s = r                                    (target)

    a square system (``nu = ny``).  A linear model (:meth:`linear`) has it in closed form (the
    inverse of ``[[A − I, B], [C, 0]]``, computed once).  For the nonlinear plant
    (:meth:`nonlinear`) ``x_s(u)`` is eliminated and a damped Newton iteration runs on the output
    error ``e(u) = C x_s(u) − r`` over ``u`` alone, with the steady-state gain ``C (I − A)⁻¹ B`` as
    its Jacobian, the step halved until ``‖e‖`` decreases (the heating coil's valve curve is
    strongly curved and flat at its clamp), warm-started at the previous target.

    Unreachable setpoint (``u_s`` outside the input bounds; e.g. while the disturbance estimate is
    large in a transient): the target is the reachable steady state closest to the setpoint,
    ``min ‖e(u)‖²_Q`` over the bounded ``u`` (bounded least squares — exact for the linear model,
    Gauss–Newton steps for the nonlinear one), with Q the MPC's output weight; ``solve`` then
    reports ``ok = False``.  (Clipping u_s component-wise instead would be far off on the
    ill-conditioned column, where it moves the outputs along the strong direction.)"""

    def __init__(self, nx: int, nu: int, C: np.ndarray, u_min: np.ndarray, u_max: np.ndarray, z0: np.ndarray,
                 Q: np.ndarray | None = None, tol: float = 1e-8, max_iter: int = 20) -> None:
        if C.shape[0] != nu:
            raise ValueError(f"the steady-state target needs as many inputs as outputs, got nu={nu}, ny={C.shape[0]}")
        self.nx, self.nu, self.C = nx, nu, np.asarray(C, dtype=float)
        self.u_min, self.u_max = np.asarray(u_min, dtype=float), np.asarray(u_max, dtype=float)
        self._u_min_l, self._u_max_l = self.u_min.tolist(), self.u_max.tolist()
        self.Wq = np.eye(nu) if Q is None else np.linalg.cholesky(np.asarray(Q, dtype=float)).T
        self._z0 = np.asarray(z0, dtype=float).copy()
        self.z = self._z0.copy()
        self.tol, self.max_iter = tol, max_iter
        self.iterations = 0
        self._lin: tuple[np.ndarray, ...] | None = None
        self._bdc0: np.ndarray | None = None
        self._step: ca.Function | None = None

    @classmethod
    def linear(cls, model: LinearModel, u_min: np.ndarray, u_max: np.ndarray,
               Q: np.ndarray | None = None) -> "SteadyStateTarget":
        """Target of the affine model ``F = x_op + f_op + A δx + B δu + Bd δd``."""
        nx, nu = model.B.shape
        A, B, Bd, C = model.A, model.B, model.Bd, model.C
        c = model.x_op + model.f_op - A @ model.x_op - B @ model.u_op - Bd @ model.d_op
        J_inv = np.linalg.inv(np.block([[A - np.eye(nx), B], [C, np.zeros((C.shape[0], nu))]]))
        t = cls(nx, nu, C, u_min, u_max, np.concatenate([model.x_op, model.u_op]), Q)
        Ix_inv = np.linalg.inv(np.eye(nx) - A)
        # the last entry is the steady-state gain G = C (I − A)⁻¹ B (written once, in plants.linear)
        t._lin = (J_inv[:, :nx].copy(), J_inv[:, nx:].copy(), Ix_inv, B, Bd, c, static_gains(model)[0])
        if Bd.shape[1] == 0:   # no measured disturbance: ``Bd @ d + c`` does not change
            t._bdc0 = Bd.dot(np.zeros(0)) + c
        return t

    @classmethod
    def nonlinear(cls, plant: Plant, model: LinearModel, Q: np.ndarray | None = None) -> "SteadyStateTarget":
        """Target of the plant's own ``f`` (constant disturbance).  One CasADi call per Newton
        trial: a Newton step in x for the given u (exact for the plants here, affine in x), the
        output error there, the steady-state gain and the remaining state residual."""
        nx, nu, ny, nd = plant.nx, plant.nu, plant.ny, plant.nd
        x, u = ca.SX.sym("x", nx), ca.SX.sym("u", nu)
        d, w, r = ca.SX.sym("d", nd), ca.SX.sym("w", nx), ca.SX.sym("r", ny)
        g = plant.f(x, u, d) + w - x
        x1 = x - ca.solve(ca.jacobian(g, x), g)
        g1 = ca.substitute(g, x, x1)
        gain = -ca.mtimes(ca.jacobian(plant.h(x), x), ca.solve(ca.jacobian(g, x), ca.jacobian(g, u)))
        t = cls(nx, nu, model.C, plant.u_min, plant.u_max, np.concatenate([model.x_op, model.u_op]), Q)
        t._step = ca.Function("ss_step", [x, u, r, d, w],
                              [x1, ca.substitute(plant.h(x), x, x1) - r, ca.substitute(gain, x, x1), g1])
        return t

    def reset(self) -> None:
        self.z = self._z0.copy()

    def solve(self, r: np.ndarray, d: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
        """``(x_s, u_s, ok)`` for setpoint ``r``, disturbance ``d`` and estimate ``w``."""
        nx = self.nx
        if self._lin is not None:
            Jx, Jr, Ix_inv, B, Bd, c, G = self._lin
            # ``M.dot(v)`` is ``M @ v`` (the same BLAS call, the same bits) with less call overhead
            # no measured disturbance: Bd d + c is the same zero-plus-c vector every step
            k = -((self._bdc0 if self._bdc0 is not None and not len(d) else Bd.dot(d) + c) + w)
            z = Jx.dot(k) + Jr.dot(r)
            u = z[nx:]
            if within(u.tolist(), self._u_min_l, self._u_max_l):   # u_min ≤ u ≤ u_max
                self.z = z
                return z[:nx], u, True
            # closest reachable: min ‖W(G u + y0 − r)‖ over the box, y0 = C (I − A)⁻¹ (−k)
            y0 = self.C @ Ix_inv @ (-k)
            u = self._bounded_lstsq(G, r - y0, self.u_min, self.u_max)
            x = Ix_inv @ (B @ u - k)
            self.z = np.concatenate([x, u])
            return x, u, False
        x, u, ok = self._reduced_newton(self.z[:nx], self.z[nx:], r, d, w)
        self.z = np.concatenate([x, u])
        return x, u, ok

    def _bounded_lstsq(self, G: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """``argmin ‖W(G s − b)‖`` over ``lo ≤ s ≤ hi`` (bounded-variable least squares)."""
        if self.nu == 1:   # scalar: the clipped unconstrained minimiser is the minimiser
            return np.clip(np.linalg.lstsq(self.Wq @ G, self.Wq @ b, rcond=None)[0], lo, hi)
        return scipy.optimize.lsq_linear(self.Wq @ G, self.Wq @ b, bounds=(lo, hi), method="bvls").x

    def _at(self, x: np.ndarray, u: np.ndarray, r: np.ndarray, d: np.ndarray,
            w: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``x_s(u)`` (Newton in x from ``x``), the output error and the steady-state gain there."""
        for _ in range(self.max_iter):
            x1, e, gain, res = self._step(x, u, r, d, w)
            x = np.asarray(x1).ravel()
            if np.max(np.abs(np.asarray(res))) < self.tol:
                break
        return x, np.asarray(e).ravel(), np.asarray(gain)

    def _reduced_newton(self, x: np.ndarray, u: np.ndarray, r: np.ndarray, d: np.ndarray,
                        w: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
        lo, hi = self.u_min, self.u_max
        u = np.clip(u, lo, hi)
        x, e, gain = self._at(x, u, r, d, w)
        merit = float(np.linalg.norm(self.Wq @ e))
        for it in range(self.max_iter):
            self.iterations = it + 1
            if np.max(np.abs(e)) < self.tol:
                return x, u, True
            try:
                step = np.linalg.solve(gain, e)
                if not ((u - step >= lo).all() and (u - step <= hi).all()):
                    step = self._bounded_lstsq(gain, e, u - hi, u - lo)   # Gauss–Newton inside the box
            except np.linalg.LinAlgError:
                break
            if np.max(np.abs(step)) <= 1e-12 * np.max(hi - lo):
                break                                  # stationary on a bound: closest reachable
            lam = 1.0
            for _ in range(30):
                u_new = np.clip(u - lam * step, lo, hi)
                x_new, e_new, gain_new = self._at(x, u_new, r, d, w)
                merit_new = float(np.linalg.norm(self.Wq @ e_new))
                if merit_new < merit:
                    break
                lam *= 0.5
            else:
                break
            x, u, e, gain, merit = x_new, u_new, e_new, gain_new, merit_new
        return x, u, False
