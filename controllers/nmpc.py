"""Nonlinear MPC in CasADi (SPEC §3 ``nmpc``).

The problem of :mod:`controllers.mpc_common` with the plant's own dynamics, in multiple
shooting: decision variables ``w = (x_0 … x_N, u_0 … u_{N−1})``, parameters
``p = (x̂, d, ŵ, x_s, u_s, u_{−1})`` and::

    min_w  Σ stage_cost + terminal_cost                     (mpc_common.horizon_cost)
    s.t.   x_0 = x̂,   x_{k+1} = plant.f(x_k, u_k, d) + ŵ    (d held constant over the horizon)
           u_lo ≤ u_k ≤ u_hi,     (|u_0 − u_{−1}|, |u_k − u_{k−1}| ≤ Δu_max if du_max is set)

``[u_lo, u_hi]`` is the input range without dead zones (:func:`mpc_common.active_input_range`:
``[u_min, u_max]`` except for the heating coil's valve, whose water flow is zero below ≈ 153.6).
``plant.f`` is called on CasADi symbols (the same code the simulation runs on numpy); the NLP is
built once, in :meth:`NonlinearMPC.prepare`, as one ``nlpsol`` (IPOPT by default, or
``sqpmethod`` with a QP solver) with ``expand=True`` (SX graph: cheaper evaluation).  Each step
updates only ``p`` and starts from the previous solution shifted by one step (primal ``x0`` and the
multipliers ``lam_x0``, ``lam_g0``).  The estimator (:mod:`controllers.estimation`, predicting with
``plant.f``) and the steady-state target (``SteadyStateTarget.nonlinear``) are the shared ones.

Failures: a solve whose status is not success (IPOPT: also "Solved To Acceptable Level" counts as
success), that raises, or whose first input lies outside the bounds by more than the tolerance is
counted in ``stats()["solve_failures"]`` and replaced by the stated fallback
(:class:`controllers.mpc_common.FallbackPlan`: the shifted previous plan, else the last applied
input), clipped into the hard limits; the warm start then continues from the shifted plan.  A run
never crashes on a solver failure.  The first input of a good answer is clipped into the limits
too (IPOPT relaxes bounds by 1e-8 relative; the raw output must never violate them).

Speed (hvac, N = 20, this 2-core machine): IPOPT ≈ 1.8 ms median per step (3–4 warm-started
iterations), ``sqpmethod`` with ``qrqp`` ≈ 0.6 ms; both within the 5 ms target.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from .base import Measurement, check_measurement
from .estimation import DisturbanceEstimator
from .mpc_common import (FallbackPlan, MPCController, MeasuredState, MPCConfig, SteadyStateTarget, active_input_range,
                         clip_into_bounds, design_mpc)

__all__ = ["NonlinearMPC", "NonlinearMPCConfig"]

#: IPOPT return statuses accepted as a solution
_IPOPT_OK = {"Solve_Succeeded", "Solved_To_Acceptable_Level"}


@dataclass
class NonlinearMPCConfig(MPCConfig):
    """:class:`controllers.mpc_common.MPCConfig` plus the NLP solver settings.

    solver          "ipopt" (interior point, default) or "sqpmethod" (CasADi's SQP with ``qpsol``)
    qpsol           QP solver of sqpmethod: "qrqp" (CasADi's active-set, default) or "osqp", "qpoases"
    tol             convergence tolerance (IPOPT ``tol``; sqpmethod ``tol_pr`` and ``tol_du``).
                    1e-8: IPOPT's default, and tight enough for lmpc/nmpc agreement on the
                    ill-conditioned column
    max_iter        iteration limit per step (IPOPT 100; an unconverged step is a counted failure)
    mu_init         IPOPT's initial barrier parameter on a warm start (1e-4: the previous solution is
                    close, so the default 0.1 would throw away most of the warm start)
    solver_options  extra options passed to ``nlpsol`` verbatim (e.g. {"ipopt.linear_solver": "ma27"})
    """

    solver: str = "ipopt"
    qpsol: str = "qrqp"
    tol: float = 1e-8
    max_iter: int = 100
    mu_init: float = 1e-4
    solver_options: dict[str, Any] = field(default_factory=dict)

    def validate(self, plant: Any) -> None:
        super().validate(plant)
        if self.solver not in ("ipopt", "sqpmethod"):
            raise ValueError(f"nmpc solver must be 'ipopt' or 'sqpmethod', got {self.solver!r}")
        if self.qpsol not in ("qrqp", "osqp", "qpoases"):
            raise ValueError(f"nmpc qpsol must be 'qrqp', 'osqp' or 'qpoases', got {self.qpsol!r}")
        if not 0 < self.tol < 1:
            raise ValueError(f"nmpc tol must lie in (0, 1), got {self.tol!r}")
        if isinstance(self.max_iter, bool) or not isinstance(self.max_iter, (int, np.integer)) or self.max_iter < 0:
            raise ValueError(f"nmpc max_iter must be an integer ≥ 0, got {self.max_iter!r}")
        if not 0 < self.mu_init < 1:
            raise ValueError(f"nmpc mu_init must lie in (0, 1), got {self.mu_init!r}")


class NonlinearMPC(MPCController):
    """Multiple-shooting NMPC on the plant's own ``f``; see the module docstring."""

    name = "nmpc"
    config_class = NonlinearMPCConfig

    def __init__(self, case: Any, config: NonlinearMPCConfig | None = None) -> None:
        super().__init__(case, config or NonlinearMPCConfig())
        self._solver: ca.Function | None = None

    # --- set-up ----------------------------------------------------------------------------
    def prepare(self, progress: bool = False) -> dict[str, Any]:
        """Design (weights, terminal cost from the linearisation), build the NLP and ``nlpsol``."""
        t0 = time.perf_counter()
        cfg, plant = self.config, self.plant
        W = design_mpc(self.case, cfg)
        self.design = W
        N, nx, nu, nd = W.N, plant.nx, plant.nu, plant.nd
        self._N, self._nx, self._nu = N, nx, nu

        X = [ca.SX.sym(f"x{k}", nx) for k in range(N + 1)]
        U = [ca.SX.sym(f"u{k}", nu) for k in range(N)]
        x_hat, d, w_hat = ca.SX.sym("x_hat", nx), ca.SX.sym("d", nd), ca.SX.sym("w_hat", nx)
        x_s, u_s, u_prev = ca.SX.sym("x_s", nx), ca.SX.sym("u_s", nu), ca.SX.sym("u_prev", nu)
        g = [X[0] - x_hat]
        for k in range(N):
            g.append(X[k + 1] - (plant.f(X[k], U[k], d) + w_hat))   # the plant's own f
        self._rate = W.du_max is not None
        if self._rate:
            g.append(U[0] - u_prev)
            g.extend(U[k] - U[k - 1] for k in range(1, N))
        J = W.cost(X, U, x_s, u_s, u_prev)
        nlp = {"x": ca.vertcat(*X, *U), "p": ca.vertcat(x_hat, d, w_hat, x_s, u_s, u_prev),
               "f": J, "g": ca.vertcat(*g)}
        self._nw, self._ng = nlp["x"].numel(), nlp["g"].numel()
        self._solver = ca.nlpsol("nmpc", cfg.solver, nlp, self._solver_options())

        # bounds (constant): states free, inputs boxed; dynamics equalities, rate rows boxed
        inf = np.inf
        self._u_lo, self._u_hi = active_input_range(plant, W.model)
        self._lbx = np.concatenate([np.full((N + 1) * nx, -inf), np.tile(self._u_lo, N)])
        self._ubx = np.concatenate([np.full((N + 1) * nx, inf), np.tile(self._u_hi, N)])
        ndyn = (N + 1) * nx
        self._lbg, self._ubg = np.zeros(self._ng), np.zeros(self._ng)
        if self._rate:
            self._lbg[ndyn:] = -np.tile(W.du_max, N)
            self._ubg[ndyn:] = np.tile(W.du_max, N)
        # first step of a run: no input applied yet, the first move is not rate-bounded
        self._lbg0, self._ubg0 = self._lbg.copy(), self._ubg.copy()
        self._lbg0[ndyn:ndyn + nu], self._ubg0[ndyn:ndyn + nu] = -inf, inf
        self._iu = ndyn  # index of u_0 in w

        # shift maps for the warm start: state block k ← k+1, input block k ← k+1 (last repeated)
        xs_idx = (np.minimum(np.arange(N + 1) + 1, N)[:, None] * nx + np.arange(nx)).ravel()
        us_idx = ndyn + (np.minimum(np.arange(N) + 1, N - 1)[:, None] * nu + np.arange(nu)).ravel()
        self._shift_w = np.concatenate([xs_idx, us_idx])
        gdyn = (np.minimum(np.arange(N + 1) + 1, N)[:, None] * nx + np.arange(nx)).ravel()
        grate = (ndyn + (np.minimum(np.arange(N) + 1, N - 1)[:, None] * nu + np.arange(nu)).ravel()
                 if self._rate else np.zeros(0, dtype=int))
        self._shift_g = np.concatenate([gdyn, grate]).astype(int)

        plant_f = plant.f

        def predict(x: np.ndarray, u: np.ndarray, d_: np.ndarray, d_next: np.ndarray) -> np.ndarray:
            return np.asarray(plant_f(x, u, d_, d_next), dtype=float)

        self._estimator = DisturbanceEstimator(predict, W.Phi)
        self._target = SteadyStateTarget.nonlinear(plant, W.model, W.Q)
        self._measure = MeasuredState(plant, W.model.C)
        self._plan = FallbackPlan(N, nu)
        self._tol = cfg.bound_tol * (W.u_max - W.u_min)
        self.reset()
        self.setup_s = time.perf_counter() - t0
        return {"setup_s": self.setup_s, "horizon": N, "formulation": f"multiple shooting, {cfg.solver}"
                + (f"/{cfg.qpsol}" if cfg.solver == "sqpmethod" else ""),
                "n_variables": self._nw, "n_constraints": self._ng, "casadi_version": ca.__version__,
                "active_input_range": [self._u_lo.tolist(), self._u_hi.tolist()],
                **W.describe()}

    def _solver_options(self) -> dict[str, Any]:
        cfg = self.config
        opts: dict[str, Any] = {"expand": True, "print_time": False, "error_on_fail": False}
        if cfg.solver == "ipopt":
            opts.update({
                "ipopt.print_level": 0, "ipopt.sb": "yes", "ipopt.tol": cfg.tol,
                "ipopt.max_iter": int(cfg.max_iter),
                # warm start from the shifted previous primal-dual solution
                "ipopt.warm_start_init_point": "yes", "ipopt.mu_init": cfg.mu_init,
                "ipopt.warm_start_bound_push": 1e-8, "ipopt.warm_start_bound_frac": 1e-8,
                "ipopt.warm_start_slack_bound_push": 1e-8, "ipopt.warm_start_slack_bound_frac": 1e-8,
                "ipopt.warm_start_mult_bound_push": 1e-8,
            })
        else:
            qp_opts: dict[str, Any] = {"error_on_fail": False}
            if cfg.qpsol == "qrqp":
                qp_opts.update({"print_iter": False, "print_header": False, "print_info": False})
            elif cfg.qpsol == "osqp":
                qp_opts.update({"osqp": {"verbose": False, "eps_abs": cfg.tol, "eps_rel": cfg.tol}})
            elif cfg.qpsol == "qpoases":
                qp_opts.update({"printLevel": "none"})
            opts.update({
                "qpsol": cfg.qpsol, "qpsol_options": qp_opts, "max_iter": int(cfg.max_iter),
                "tol_pr": cfg.tol, "tol_du": cfg.tol, "print_header": False, "print_iteration": False,
                "print_status": False,
            })
        opts.update(cfg.solver_options)
        return opts

    def reset(self) -> None:
        self._reset_counters()
        if self._solver is None:
            return
        self._estimator.reset()
        self._target.reset()
        self._plan.reset()
        self._u_last: np.ndarray | None = None
        self._w_prev: np.ndarray | None = None      # last successful solution (primal)
        self._lam_x: np.ndarray | None = None
        self._lam_g: np.ndarray | None = None

    # --- the step --------------------------------------------------------------------------
    def act(self, m: Measurement) -> np.ndarray:
        check_measurement(m, self._ny)
        if self._solver is None:
            self.prepare()
        N, nx, nu = self._N, self._nx, self._nu
        x = self._measure(m)
        d = np.asarray(m.d, dtype=float)
        w = self._estimator.update(x, d)
        x_s, u_s, reachable = self._target.solve(np.asarray(m.y_sp, dtype=float), d, w)
        if not reachable:
            self._unreachable += 1
        u_prev = u_s if self._u_last is None else self._u_last
        p = np.concatenate([x, d, w, x_s, u_s, u_prev])
        if self._w_prev is None:   # cold start: hold the target along the horizon
            w0 = np.concatenate([np.tile(x_s, N + 1), np.tile(np.clip(u_s, self.design.u_min, self.design.u_max), N)])
            lam_x0, lam_g0 = np.zeros(self._nw), np.zeros(self._ng)
        else:
            w0 = self._w_prev[self._shift_w]
            lam_x0, lam_g0 = self._lam_x[self._shift_w], self._lam_g[self._shift_g]
        w0[:nx] = x
        self._solves += 1
        ok = False
        try:
            lbg, ubg = (self._lbg, self._ubg) if self._u_last is not None else (self._lbg0, self._ubg0)
            res = self._solver(x0=w0, p=p, lbx=self._lbx, ubx=self._ubx, lbg=lbg, ubg=ubg,
                               lam_x0=lam_x0, lam_g0=lam_g0)
            st = self._solver.stats()
            ok = bool(st.get("success")) or st.get("return_status") in _IPOPT_OK
        except Exception:   # CasADi raises on evaluation errors (NaN in f, …): a failed solve, not a crash
            res = None
        if ok:
            sol = res["x"].full().ravel()
            ok = bool(np.all(np.isfinite(sol)))
        if ok:
            u0, ok = clip_into_bounds(sol[self._iu:self._iu + nu], *self.design.input_limits(self._u_last), self._tol)
        if ok:
            self._w_prev = sol
            self._lam_x = res["lam_x"].full().ravel()
            self._lam_g = res["lam_g"].full().ravel()
            self._plan.store(sol[self._iu:].reshape(N, nu))
        else:
            self._failures += 1
            lo, hi = self.design.input_limits(self._u_last)
            u0 = np.minimum(np.maximum(self._plan.fallback(self._u_last, u_s), lo), hi)
            if self._w_prev is not None:   # keep the warm start consistent with the plan being held
                self._w_prev = self._w_prev[self._shift_w]
                self._lam_x, self._lam_g = self._lam_x[self._shift_w], self._lam_g[self._shift_g]
        self._u_last = u0
        self._estimator.record(u0)
        return u0

