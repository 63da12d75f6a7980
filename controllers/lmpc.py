"""Linear MPC on OSQP (SPEC §3 ``lmpc``).

Model: the case's nominal plant linearised at the operating point (exact for the linear paper
machine and distillation column; for the heating coil the linearisation at the initial steady
state, with the measured disturbances as inputs held constant over the horizon), plus the
offset-free state disturbance ŵ of :mod:`controllers.estimation`.  The problem is the one of
:mod:`controllers.mpc_common`, condensed in deviations from the steady-state target::

    δu = U − 1⊗u_s,   δx_0 = x̂ − x_s,   δx_{k+1} = A δx_k + B δu_k
    min_δu  ½ δuᵀ H δu + (G_x δx_0 + G_u (u_{−1} − u_s))ᵀ δu
    s.t.    u_min − u_s ≤ δu_k ≤ u_max − u_s            (hard input bounds)
            |δu_k − δu_{k−1}| ≤ Δu_max, |δu_0 − (u_{−1} − u_s)| ≤ Δu_max   (if du_max is set)

(at the first step of a run, before any input was applied, ``u_{−1} = u_s`` and the first move is
not rate-bounded).  ``H``, ``G_x``, ``G_u`` are the exact Hessian and gradient Jacobians of
:func:`controllers.mpc_common.horizon_cost` (:func:`controllers.mpc_common.condensed_qp`), so lmpc
and nmpc minimise the same function; they are computed and handed to one OSQP solver object
once, in :meth:`LinearMPC.prepare` (the condensed QP has N·nu variables and only the input
constraints, which suits OSQP's factorisation better than the sparse form at these sizes).  Each
step only ``q``, ``l`` and ``u`` are updated and the solver is warm-started from the shifted
previous plan (primal and dual).  A failed solve (status other than solved / solved-inaccurate,
or an answer outside the bounds by more than ``bound_tol``) is counted in
``stats()["solve_failures"]`` and replaced by :class:`controllers.mpc_common.FallbackPlan`.  The
first input of a good answer is clipped into the hard limits (bounds, and the rate bound if set):
ADMM satisfies constraints only to its tolerance, and the raw output must never violate them.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import osqp
import scipy.sparse as sp

from .base import Measurement, check_measurement
from .estimation import DisturbanceEstimator
from .mpc_common import (FallbackPlan, MPCController, MeasuredState, MPCConfig, SteadyStateTarget, clip_into_bounds, design_mpc,
                         qp_matrices)

__all__ = ["LinearMPC", "LinearMPCConfig"]

_OK = (osqp.SolverStatus.OSQP_SOLVED, osqp.SolverStatus.OSQP_SOLVED_INACCURATE)
#: OSQP's infinity (bounds at or beyond it are treated as absent)
_INF = float(osqp.constant("OSQP_INFTY"))


@dataclass
class LinearMPCConfig(MPCConfig):
    """:class:`controllers.mpc_common.MPCConfig` plus the OSQP settings (OSQP 1.x names).

    eps_abs, eps_rel  ADMM tolerances (1e-6: tight enough that lmpc and nmpc agree to well under 1 %
                      in IAE)
    polishing         OSQP's solution polishing (exact active-set refinement); off: not needed at
                      these tolerances, and OSQP prints a line on every solve without active set
    max_iter          ADMM iteration limit (4000, OSQP's default); reaching it counts as a failure
    check_termination test convergence every this many ADMM iterations (OSQP's default 25; 5
                      because a warm-started step typically converges in 1–5 iterations, and the
                      test is cheap at this size)

    The tolerances matter on the ill-conditioned column: at 1e-5 a warm-started solve may stop
    early in the plant's weak direction (measured: mimo IAE 74–132 instead of 72.25).
    """

    eps_abs: float = 1e-6
    eps_rel: float = 1e-6
    polishing: bool = False
    max_iter: int = 4000
    check_termination: int = 5

    def validate(self, plant: Any) -> None:
        super().validate(plant)
        for name in ("eps_abs", "eps_rel"):
            v = getattr(self, name)
            if not 0 < v < 1:
                raise ValueError(f"lmpc {name} must lie in (0, 1), got {v!r}")
        if isinstance(self.max_iter, bool) or not isinstance(self.max_iter, (int, np.integer)) or self.max_iter < 1:
            raise ValueError(f"lmpc max_iter must be an integer ≥ 1, got {self.max_iter!r}")
        if (isinstance(self.check_termination, bool) or not isinstance(self.check_termination, (int, np.integer))
                or self.check_termination < 0):
            raise ValueError("lmpc check_termination must be an integer ≥ 0 (0: never), "
                             f"got {self.check_termination!r}")


class LinearMPC(MPCController):
    """Condensed linear MPC; see the module docstring."""

    name = "lmpc"
    config_class = LinearMPCConfig

    def __init__(self, case: Any, config: LinearMPCConfig | None = None) -> None:
        super().__init__(case, config or LinearMPCConfig())
        self._solver: osqp.OSQP | None = None

    # --- set-up ----------------------------------------------------------------------------
    def prepare(self, progress: bool = False) -> dict[str, Any]:
        """Design (model, weights, terminal cost), condense the QP and set up the OSQP solver."""
        t0 = time.perf_counter()
        cfg = self.config
        W = design_mpc(self.case, cfg)
        self.design = W
        lm = W.model
        N, nx, nu = W.N, lm.A.shape[0], lm.B.shape[1]
        self._N, self._nx, self._nu = N, nx, nu

        # condensed cost: exact derivatives of the shared cost (mpc_common.condensed_qp)
        Hn, Gx, Gu = qp_matrices(W.qp, W.Q, W.R, W.S, W.P)
        self._Gx, self._Gu = Gx, Gu

        # constraints: box on δu, optional rate rows
        rows = [sp.identity(N * nu, format="csc")]
        self._lb0 = np.tile(W.u_min, N)
        self._ub0 = np.tile(W.u_max, N)
        self._rate = W.du_max is not None
        if self._rate:
            D = sp.identity(N * nu, format="csc") - sp.eye(N * nu, k=-nu, format="csc")
            rows.append(D)
            self._du = np.tile(W.du_max, N)
        A = sp.vstack(rows, format="csc")
        self._m = A.shape[0]
        self._n = N * nu
        self._tile = np.tile(np.eye(nu), (N, 1))
        self._l = np.empty(self._m)
        self._u = np.empty(self._m)
        if self._rate:   # rate rows k ≥ 1 are constant; row 0 is updated each step
            self._l[N * nu:] = -self._du
            self._u[N * nu:] = self._du

        self._solver = osqp.OSQP()
        self._solver.setup(sp.triu(sp.csc_matrix(Hn), format="csc"), np.zeros(N * nu), A,
                           -np.ones(self._m), np.ones(self._m), verbose=False, eps_abs=cfg.eps_abs,
                           eps_rel=cfg.eps_rel, polishing=cfg.polishing, warm_starting=True,
                           max_iter=int(cfg.max_iter), check_termination=int(cfg.check_termination))
        self._fast = getattr(self._solver, "_solver", None)
        if not all(hasattr(self._fast, k) for k in ("update_data_vec", "warm_start", "solve", "info", "solution")):
            self._fast = None

        # model, estimator, target, state read-out
        A_, B_, Bd_ = lm.A, lm.B, lm.Bd
        c_ = lm.x_op + lm.f_op - A_ @ lm.x_op - B_ @ lm.u_op - Bd_ @ lm.d_op

        def predict(x: np.ndarray, u: np.ndarray, d: np.ndarray, d_next: np.ndarray) -> np.ndarray:
            return A_ @ x + B_ @ u + Bd_ @ d + c_

        self._estimator = DisturbanceEstimator(predict, W.Phi)
        self._target = SteadyStateTarget.linear(lm, W.u_min, W.u_max, W.Q)
        self._measure = MeasuredState(self.plant, lm.C)
        self._plan = FallbackPlan(N, nu)
        self._tol = cfg.bound_tol * (W.u_max - W.u_min)
        # shift maps for the warm start: block k takes block min(k+1, N−1)
        blocks = np.minimum(np.arange(N) + 1, N - 1)
        self._shift = (blocks[:, None] * nu + np.arange(nu)).ravel()
        self._shift_y = np.concatenate([self._shift + i * N * nu for i in range(self._m // (N * nu))])
        self.reset()
        self.setup_s = time.perf_counter() - t0
        return {"setup_s": self.setup_s, "horizon": N, "formulation": "condensed QP, OSQP",
                "n_variables": N * nu, "n_constraints": self._m, "osqp_version": osqp.__version__,
                **W.describe()}

    def reset(self) -> None:
        self._reset_counters()
        if self._solver is None:
            return
        self._estimator.reset()
        self._target.reset()
        self._plan.reset()
        self._u_last: np.ndarray | None = None
        self._z_prev: np.ndarray | None = None   # last plan, absolute inputs (N·nu)
        self._y_prev: np.ndarray | None = None   # its duals

    # --- the step --------------------------------------------------------------------------
    def act(self, m: Measurement) -> np.ndarray:
        check_measurement(m, self._ny)
        if self._solver is None:
            self.prepare()
        x = self._measure(m)
        d = np.asarray(m.d, dtype=float)
        w = self._estimator.update(x, d)
        x_s, u_s, reachable = self._target.solve(np.asarray(m.y_sp, dtype=float), d, w)
        if not reachable:
            self._unreachable += 1
        dup = u_s * 0.0 if self._u_last is None else self._u_last - u_s
        us_t = self._tile @ u_s
        q = self._Gx @ (x - x_s) + self._Gu @ dup
        l, u, n = self._l, self._u, self._n
        np.subtract(self._lb0, us_t, out=l[:n])
        np.subtract(self._ub0, us_t, out=u[:n])
        if self._rate:   # the first move is rate-bounded only once an input has been applied
            nu = self._nu
            first = self._du[:nu] if self._u_last is not None else _INF
            l[n:n + nu] = dup - first
            u[n:n + nu] = dup + first
        ok, z = self._solve(q, l, u, us_t)
        self._solves += 1
        if ok:
            u0, ok = clip_into_bounds(z[:self._nu], *self.design.input_limits(self._u_last), self._tol)
        if ok:
            self._plan.store(z.reshape(self._N, self._nu))
        else:
            self._failures += 1
            self._z_prev = None
            lo, hi = self.design.input_limits(self._u_last)
            u0 = np.minimum(np.maximum(self._plan.fallback(self._u_last, u_s), lo), hi)
        self._u_last = u0
        self._estimator.record(u0)
        return u0

    def _solve(self, q: np.ndarray, l: np.ndarray, u: np.ndarray, us_t: np.ndarray) -> tuple[bool, np.ndarray]:
        """Update the vectors, warm-start from the shifted previous plan (primal and dual), solve.
        Returns ``(solved, plan in absolute inputs)``.  OSQP 1.x's Python wrapper adds ~30 µs per
        step of conveniences (enum look-ups, an info namespace); the bound solver object behind it
        (``OSQP._solver``: ``update_data_vec``, ``warm_start``, ``solve``, ``info``, ``solution``)
        is called directly when present — the same library calls, the public API otherwise."""
        fast = self._fast
        if fast is not None:
            fast.update_data_vec(q, l, u)
            if self._z_prev is not None:
                fast.warm_start(self._z_prev[self._shift] - us_t, self._y_prev[self._shift_y])
            fast.solve()
            ok = fast.info.status_val in _OK
            if ok:
                self._z_prev = fast.solution.x + us_t
                self._y_prev = fast.solution.y
        else:
            solver = self._solver
            solver.update(q=q, l=l, u=u)
            if self._z_prev is not None:
                solver.warm_start(x=self._z_prev[self._shift] - us_t, y=self._y_prev[self._shift_y])
            res = solver.solve(raise_error=False)
            ok = res.info.status_val in _OK
            if ok:
                self._z_prev = np.array(res.x) + us_t
                self._y_prev = np.array(res.y)
        return ok, self._z_prev

