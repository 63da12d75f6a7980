"""Nonlinear MPC in CasADi (SPEC §3 ``nmpc``).

The problem of :mod:`controllers.mpc.design` with the plant's own dynamics, in multiple
shooting: decision variables ``w = (x_0 … x_N, u_0 … u_{N−1})``, parameters
``p = (x̂, d, ŵ, x_s, u_s, u_{−1})`` and::

    min_w  Σ stage_cost + terminal_cost                     (design.horizon_cost)
    s.t.   x_0 = x̂,   x_{k+1} = plant.f(x_k, u_k, d) + ŵ    (d held constant over the horizon)
           u_lo ≤ u_k ≤ u_hi,     (|u_0 − u_{−1}|, |u_k − u_{k−1}| ≤ Δu_max if du_max is set)

``[u_lo, u_hi]`` is the input range without dead zones (:func:`controllers.mpc.design.active_input_range`:
``[u_min, u_max]`` except for the heating coil's valve, whose water flow is zero below ≈ 153.6).
``plant.f`` is called on CasADi symbols (the same code the simulation runs on numpy); the NLP is
built once, in :meth:`NonlinearMPC.prepare`, as one ``nlpsol`` (``sqpmethod`` with the ``qrqp``
QP solver by default, or IPOPT) with ``expand=True`` (SX graph: cheaper evaluation).  Each step
updates only ``p`` and starts from the previous solution shifted by one step (primal ``x0`` and the
multipliers ``lam_x0``, ``lam_g0``).  The estimator (:mod:`controllers.mpc.estimation`, predicting with
``plant.f``) and the steady-state target (``SteadyStateTarget.nonlinear``) are the shared ones,
and so is the step around the solve (:class:`controllers.mpc.controller.MPCController`).

Failures: when the primary solver fails, the same problem goes to ``fallback_solver`` (IPOPT by
default) from the same warm start, counted in ``stats()["fallback_solves"]``.  A step on which both
fail is a failure: a solve whose status is not success (IPOPT: also "Solved To Acceptable Level" counts as
success), that raises, or whose first input lies outside the bounds by more than the tolerance is
counted in ``stats()["solve_failures"]`` and replaced by the stated fallback
(:class:`controllers.mpc.controller.FallbackPlan`: the shifted previous plan, else the last applied
input), clipped into the hard limits; the warm start then continues from the shifted plan.  A run
never crashes on a solver failure.  The first input of a good answer is clipped into the limits
too (IPOPT relaxes bounds by 1e-8 relative; the raw output must never violate them).

Speed: ``bench perf`` times both solvers side by side (paper/decisions.md "NMPC solver").
"""
from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np

from .config import NonlinearMPCConfig
from .controller import MPCController
from .design import MPCDesign, active_input_range
from .estimation import Predictor
from .target import SteadyStateTarget

__all__ = ["NonlinearMPC", "NonlinearMPCConfig"]

#: IPOPT return statuses accepted as a solution
_IPOPT_OK = {"Solve_Succeeded", "Solved_To_Acceptable_Level"}


class NonlinearMPC(MPCController):
    """Multiple-shooting NMPC on the plant's own ``f``; see the module docstring."""

    name = "nmpc"
    config_class = NonlinearMPCConfig
    color = "tab:purple"
    perf_variants = {"ipopt": {"solver": "ipopt"}}

    # --- set-up ----------------------------------------------------------------------------
    def _setup_solver(self, design: MPCDesign) -> dict[str, Any]:
        """Build the NLP (weights and terminal cost from the linearisation) and ``nlpsol``."""
        W, cfg, plant = design, self.config, self.plant
        N, nx, nu, nd = W.N, plant.nx, plant.nu, plant.nd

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
        self._solver = ca.nlpsol("nmpc", cfg.solver, nlp, self._solver_options(cfg.solver))
        # the counted fallback: the same NLP through a second solver, tried when the first fails
        self._fallback = (ca.nlpsol("nmpc_fallback", cfg.fallback_solver, nlp,
                                    self._solver_options(cfg.fallback_solver))
                          if cfg.fallback_solver not in (None, cfg.solver) else None)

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

        return {"formulation": f"multiple shooting, {cfg.solver}"
                + (f"/{cfg.qpsol}" if cfg.solver == "sqpmethod" else "")
                + (f", {cfg.fallback_solver} fallback" if self._fallback is not None else ""),
                "n_variables": self._nw, "n_constraints": self._ng, "casadi_version": ca.__version__,
                "active_input_range": [self._u_lo.tolist(), self._u_hi.tolist()]}

    def _solver_options(self, solver: str) -> dict[str, Any]:
        cfg = self.config
        opts: dict[str, Any] = {"expand": True, "print_time": False, "error_on_fail": False}
        if solver == "ipopt":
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
            elif cfg.qpsol == "qpoases":
                qp_opts.update({"printLevel": "none"})
            opts.update({
                "qpsol": cfg.qpsol, "qpsol_options": qp_opts, "max_iter": int(cfg.max_iter),
                "tol_pr": cfg.tol, "tol_du": cfg.tol, "print_header": False, "print_iteration": False,
                "print_status": False,
            })
        if solver == cfg.solver:
            opts.update(cfg.solver_options)
        return opts

    def _predictor(self, design: MPCDesign) -> Predictor:
        """The plant's own ``f`` (numpy)."""
        plant_f = self.plant.f

        def predict(x: np.ndarray, u: np.ndarray, d_: np.ndarray, d_next: np.ndarray) -> np.ndarray:
            return np.asarray(plant_f(x, u, d_, d_next), dtype=float)

        return predict

    def _steady_state_target(self, design: MPCDesign) -> SteadyStateTarget:
        return SteadyStateTarget.nonlinear(self.plant, design.model, design.Q)

    def _reset_solver_state(self) -> None:
        self._w_prev: np.ndarray | None = None      # last successful solution (primal)
        self._lam_x: np.ndarray | None = None
        self._lam_g: np.ndarray | None = None
        self._answer: tuple[np.ndarray, dict[str, Any]] | None = None   # the last solve's (primal, result)

    def _reset_counters(self) -> None:
        super()._reset_counters()
        self._fallback_solves = 0

    def stats(self) -> dict[str, float]:
        """The shared counters plus ``fallback_solves``: steps the primary solver failed and the
        fallback solver's answer was used (with no fallback solver: always 0)."""
        return {**super().stats(), "fallback_solves": float(self._fallback_solves)}

    # --- the solve -------------------------------------------------------------------------
    def _solve(self, x: np.ndarray, d: np.ndarray, w: np.ndarray, x_s: np.ndarray,
               u_s: np.ndarray) -> np.ndarray | None:
        """One ``nlpsol`` call from the shifted previous solution (cold: the target held along the
        horizon).  Returns the plan in absolute inputs ``(N, nu)``, or ``None`` when the solver
        reports no success, raises, or returns non-finite numbers."""
        N, nx, nu = self._N, self._nx, self._nu
        self._answer = None
        u_prev = u_s if self._u_last is None else self._u_last
        p = np.concatenate([x, d, w, x_s, u_s, u_prev])
        if self._w_prev is None:   # cold start: hold the target along the horizon
            w0 = np.concatenate([np.tile(x_s, N + 1), np.tile(np.clip(u_s, self.design.u_min, self.design.u_max), N)])
            lam_x0, lam_g0 = np.zeros(self._nw), np.zeros(self._ng)
        else:
            w0 = self._w_prev[self._shift_w]
            lam_x0, lam_g0 = self._lam_x[self._shift_w], self._lam_g[self._shift_g]
        w0[:nx] = x
        lbg, ubg = (self._lbg, self._ubg) if self._u_last is not None else (self._lbg0, self._ubg0)
        args = {"x0": w0, "p": p, "lbx": self._lbx, "ubx": self._ubx, "lbg": lbg, "ubg": ubg,
                "lam_x0": lam_x0, "lam_g0": lam_g0}
        sol = self._try(self._solver, args)
        if sol is None and self._fallback is not None:
            sol = self._try(self._fallback, args)
            if sol is not None:
                self._fallback_solves += 1
        return None if sol is None else sol[self._iu:].reshape(N, nu)

    def _try(self, solver: Any, args: dict[str, Any]) -> np.ndarray | None:
        """One ``nlpsol`` call; the primal solution, or ``None`` when the solver reports no success,
        raises, or returns non-finite numbers.  Keeps ``(primal, result)`` for the warm start."""
        try:
            res = solver(**args)
            st = solver.stats()
            ok = bool(st.get("success")) or st.get("return_status") in _IPOPT_OK
        except Exception:   # CasADi raises on evaluation errors (NaN in f, …): a failed solve, not a crash
            return None
        if not ok or any(res.get(k) is None for k in ("x", "lam_x", "lam_g")):
            return None     # (a Ctrl-C inside a CasADi solve returns no outputs: the runner then stops)
        sol = res["x"].full().ravel()
        if not np.all(np.isfinite(sol)):
            return None
        self._answer = (sol, res)
        return sol

    def _keep_warm_start(self, accepted: bool) -> None:
        if accepted:
            sol, res = self._answer
            self._w_prev = sol
            self._lam_x = res["lam_x"].full().ravel()
            self._lam_g = res["lam_g"].full().ravel()
        elif self._w_prev is not None:   # keep the warm start consistent with the plan being held
            self._w_prev = self._w_prev[self._shift_w]
            self._lam_x, self._lam_g = self._lam_x[self._shift_w], self._lam_g[self._shift_g]
