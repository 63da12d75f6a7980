"""Linear MPC on OSQP (SPEC §3 ``lmpc``).

Model: the case's nominal plant linearised at the operating point (exact for the linear paper
machine and distillation column; for the heating coil the linearisation at the initial steady
state, with the measured disturbances as inputs held constant over the horizon), plus the
offset-free state disturbance ŵ of :mod:`controllers.mpc.estimation`.  The problem is the one of
:mod:`controllers.mpc.design`, condensed in deviations from the steady-state target::

    δu = U − 1⊗u_s,   δx_0 = x̂ − x_s,   δx_{k+1} = A δx_k + B δu_k
    min_δu  ½ δuᵀ H δu + (G_x δx_0 + G_u (u_{−1} − u_s))ᵀ δu
    s.t.    u_min − u_s ≤ δu_k ≤ u_max − u_s            (hard input bounds)
            |δu_k − δu_{k−1}| ≤ Δu_max, |δu_0 − (u_{−1} − u_s)| ≤ Δu_max   (if du_max is set)

(at the first step of a run, before any input was applied, ``u_{−1} = u_s`` and the first move is
not rate-bounded).  ``H``, ``G_x``, ``G_u`` are the exact Hessian and gradient Jacobians of
:func:`controllers.mpc.design.horizon_cost` (:func:`controllers.mpc.design.condensed_qp`), so lmpc
and nmpc minimise the same function; they are computed and handed to one OSQP solver object
once, in :meth:`LinearMPC.prepare` (the condensed QP has N·nu variables and only the input
constraints, which suits OSQP's factorisation better than the sparse form at these sizes).  Each
step only ``q``, ``l`` and ``u`` are updated and the solver is warm-started from the shifted
previous plan (primal and dual), all through OSQP's public API (``osqp.OSQP.update``,
``warm_start``, ``solve``).  A failed solve (status other than solved / solved-inaccurate, or an
answer outside the bounds by more than ``bound_tol``) is counted in ``stats()["solve_failures"]``
and replaced by :class:`controllers.mpc.controller.FallbackPlan`.  The first input of a good
answer is clipped into the hard limits (bounds, and the rate bound if set): ADMM satisfies
constraints only to its tolerance, and the raw output must never violate them.  The step around
the solve (estimate, target, clipping, fallback) is :class:`controllers.mpc.controller.MPCController`'s.
"""
from __future__ import annotations

from typing import Any

import numpy as np
import osqp
import scipy.sparse as sp

from .config import LinearMPCConfig
from .controller import MPCController
from .design import MPCDesign, qp_matrices
from .estimation import Predictor
from .target import SteadyStateTarget

__all__ = ["LinearMPC", "LinearMPCConfig"]

_OK = (osqp.SolverStatus.OSQP_SOLVED, osqp.SolverStatus.OSQP_SOLVED_INACCURATE)
#: OSQP's infinity (bounds at or beyond it are treated as absent)
_INF = float(osqp.constant("OSQP_INFTY"))


class LinearMPC(MPCController):
    """Condensed linear MPC; see the module docstring."""

    name = "lmpc"
    config_class = LinearMPCConfig
    color = "tab:green"

    # --- set-up ----------------------------------------------------------------------------
    def _setup_solver(self, design: MPCDesign) -> dict[str, Any]:
        """Condense the QP and set up the OSQP solver."""
        W, cfg = design, self.config
        N, nu = W.N, self._nu

        # condensed cost: exact derivatives of the shared cost (design.condensed_qp)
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
            self._du_first = self._du[:nu]
            self._l_first, self._u_first = self._l[N * nu:N * nu + nu], self._u[N * nu:N * nu + nu]
        self._l_box, self._u_box = self._l[:N * nu], self._u[:N * nu]   # the box rows (views)

        self._solver = osqp.OSQP()
        self._solver.setup(sp.triu(sp.csc_matrix(Hn), format="csc"), np.zeros(N * nu), A,
                           -np.ones(self._m), np.ones(self._m), verbose=False, eps_abs=cfg.eps_abs,
                           eps_rel=cfg.eps_rel, polishing=cfg.polishing, warm_starting=True,
                           max_iter=int(cfg.max_iter), check_termination=int(cfg.check_termination))
        self._rho0 = float(self._solver.settings.rho)   # the step size the set-up starts from (reset())
        self._zeros_x, self._zeros_y = np.zeros(self._n), np.zeros(self._m)
        self._solver_used = False
        # shift maps for the warm start: block k takes block min(k+1, N−1)
        blocks = np.minimum(np.arange(N) + 1, N - 1)
        self._shift = (blocks[:, None] * nu + np.arange(nu)).ravel()
        self._shift_y = np.concatenate([self._shift + i * N * nu for i in range(self._m // (N * nu))])
        return {"formulation": "condensed QP, OSQP", "n_variables": N * nu, "n_constraints": self._m,
                "osqp_version": osqp.__version__}

    def _predictor(self, design: MPCDesign) -> Predictor:
        """The affine model ``F = A x + B u + Bd d + c`` (exact for the linear plants)."""
        lm = design.model
        A_, B_, Bd_ = lm.A, lm.B, lm.Bd
        c_ = lm.x_op + lm.f_op - A_ @ lm.x_op - B_ @ lm.u_op - Bd_ @ lm.d_op

        # M.dot(v) is M @ v (the same BLAS call, the same bits) with less call overhead
        def predict(x: np.ndarray, u: np.ndarray, d: np.ndarray, d_next: np.ndarray) -> np.ndarray:
            return A_.dot(x) + B_.dot(u) + Bd_.dot(d) + c_

        if Bd_.shape[1] > 0 or np.any(np.signbit(c_) & (c_ == 0.0)):
            return predict

        def predict_no_d(x: np.ndarray, u: np.ndarray, d: np.ndarray, d_next: np.ndarray) -> np.ndarray:
            # no measured disturbance (siso, mimo): Bd d is +0, and (t + 0) + c is t + c bit for
            # bit when c has no −0 entry (adding +0 only turns a −0 of t into +0, as adding c does)
            if len(d):
                return predict(x, u, d, d_next)   # a wrong d: raises as before
            return A_.dot(x) + B_.dot(u) + c_

        return predict_no_d

    def _steady_state_target(self, design: MPCDesign) -> SteadyStateTarget:
        return SteadyStateTarget.linear(design.model, design.u_min, design.u_max, design.Q)

    def _reset_solver_state(self) -> None:
        """Forget the warm start, the bounds last sent and what OSQP carries from one solve to the
        next: its step size rho (adapted during the solves, ``adaptive_rho``; the factorisation
        follows it) and its iterates (where a solve that is given no warm start begins, with
        ``warm_starting``).  No update of the QP's data clears those; kept, they made a run depend
        on what the controller had run before (plant_change/change-gain-3: iae_norm 17.27540 run
        alone, 17.27692 after the case's nominal run; mimo/setpoints-hard 13.8401681 against
        13.8401680).  After a solve, rho goes back to the value the set-up starts from (OSQP
        refactorises for it) and the iterates to zero, as a set-up leaves them: a reset controller
        then solves bit for bit as a freshly prepared one (≈ 10–20 µs per reset; a new set-up on
        the same data gives the same bits too, ≈ 0.1 ms)."""
        if self._solver_used:
            self._solver.update_settings(rho=self._rho0)
            self._solver.warm_start(x=self._zeros_x, y=self._zeros_y)
            self._solver_used = False
        self._z_prev: np.ndarray | None = None   # last plan, absolute inputs (N·nu)
        self._y_prev: np.ndarray | None = None   # its duals
        self._bounds_key: Any = None             # what the bounds l, u last sent to OSQP were made of
        self._answer: tuple[np.ndarray, np.ndarray] | None = None   # the last solve's (plan, duals)

    # --- the solve -------------------------------------------------------------------------
    def _solve(self, x: np.ndarray, d: np.ndarray, w: np.ndarray, x_s: np.ndarray,
               u_s: np.ndarray) -> np.ndarray | None:
        """Update ``q`` (and ``l``, ``u`` when they changed), warm-start from the shifted previous
        plan (primal and dual) and solve, through OSQP's public API.  Returns the plan in absolute
        inputs ``(N, nu)``, or ``None`` when OSQP's status is not solved / solved-inaccurate.

        The public wrapper adds conveniences to the same library calls (measured on this 2-core
        machine, per step: ``solve()`` builds an info namespace and copies the solution vectors,
        ≈ 8–9 µs; ``update(l=, u=)`` clips both vectors to ±OSQP_INFTY with two constant look-ups,
        ≈ 9 µs, hence l and u are sent only when they changed; ``update(q=)`` ≈ 2 µs).  The rest
        of the step pays most of that back without changing a bit of the arithmetic: ``M.dot(v)``
        instead of ``M @ v`` (the same BLAS call), bound tests on float lists, views and constants
        made once (the no-disturbance predictor, the box limits) — see ``MPCController.act``.
        Measured side by side with the private-path code (median act µs, load ≈ 1): siso 30.8 →
        32.2, mimo 39.3 → 45.7, hvac 46.9 → 60.6, plant_change 30.8 → 32.1 (public API without
        the pay-back: 41.0, 55.1, 68.8, 41.5)."""
        u_last = self._u_last
        dup = u_s * 0.0 if u_last is None else u_last - u_s
        us_t = self._tile.dot(u_s)          # M.dot(v): M @ v, the same bits, less call overhead
        q = self._Gx.dot(x - x_s) + self._Gu.dot(dup)
        solver = self._solver
        # l and u are functions of u_s (and, with rate rows, of dup and whether an input was
        # applied): sent only when these changed (the same data reaches the solver either way)
        key = (u_s.tobytes(), dup.tobytes(), u_last is None) if self._rate else u_s.tobytes()
        if key == self._bounds_key:
            solver.update(q=q)
        else:
            l, u = self._l, self._u
            np.subtract(self._lb0, us_t, out=self._l_box)
            np.subtract(self._ub0, us_t, out=self._u_box)
            if self._rate:   # the first move is rate-bounded only once an input has been applied
                first = self._du_first if u_last is not None else _INF
                self._l_first[:] = dup - first
                self._u_first[:] = dup + first
            solver.update(q=q, l=l, u=u)
            self._bounds_key = key
        z_prev = self._z_prev
        if z_prev is not None:
            solver.warm_start(x=z_prev[self._shift] - us_t, y=self._y_prev[self._shift_y])
        self._solver_used = True
        res = solver.solve(raise_error=False)
        if res.info.status_val not in _OK:
            self._answer = None
            return None
        z = res.x + us_t
        self._answer = (z, res.y)
        return z.reshape(self._N, self._nu)

    def _keep_warm_start(self, accepted: bool) -> None:
        self._z_prev, self._y_prev = self._answer if accepted else (None, None)
