"""What lmpc and nmpc share around their solvers: :class:`MPCController` (the verbs, the set-up
and the offset-free step, written once), the state read-out :class:`MeasuredState`, the stated
fallback :class:`FallbackPlan` and :func:`clip_into_bounds`.

The step (:meth:`MPCController.act`), the same for both::

    x̂ = the measured state,  ŵ = the disturbance estimate (controllers.mpc.estimation),
    (x_s, u_s) = the steady-state target for the setpoint with ŵ (controllers.mpc.target),
    plan = the solver's answer (lmpc: OSQP on the condensed QP; nmpc: nlpsol on the NLP),
    u = its first input clipped into the step's hard limits, or — when the solve failed or the
    answer lies outside the bounds by more than ``bound_tol`` — the fallback plan's input,
    clipped likewise; u is recorded for the next estimate.

The step runs every sample (tens of µs), so the code around the solvers avoids numpy's per-call
overhead where that changes no result: the limits of a step without a rate bound are made once
(``_InputLimits``), the bound tests run on float lists (:func:`controllers.mpc.target.within`),
a state that is the output vector is copied in one call.
"""
from __future__ import annotations

import time
from typing import Any

import numpy as np

from plants.base import Plant

from ..base import Controller, Measurement, check_measurement
from .config import MPCConfig
from .design import MPCDesign, design_mpc
from .estimation import DisturbanceEstimator, Predictor
from .target import SteadyStateTarget, within

__all__ = ["MPCController", "MeasuredState", "FallbackPlan", "clip_into_bounds"]


# --- measured state --------------------------------------------------------------------------

class MeasuredState:
    """The state the MPCs start from: states that are outputs are read from ``m.y`` (siso, mimo:
    the state *is* the output), the others from ``m.x`` (hvac: ``T_wo``, SPEC §1.3)."""

    def __init__(self, plant: Plant, C: np.ndarray) -> None:
        self.nx = plant.nx
        idx = []
        for row in np.asarray(C):
            nz = np.flatnonzero(row)
            if nz.size != 1 or row[nz[0]] != 1.0:
                raise ValueError(f"{plant.name}: MPC needs outputs that are states (h selects states), got C row {row}")
            idx.append(int(nz[0]))
        self.out_idx = np.array(idx, dtype=int)
        self.all_outputs = len(set(idx)) == self.nx
        # the outputs are the states in order (siso, mimo): the state is a copy of y
        self._y_is_x = idx == list(range(self.nx))
        # where y goes in x: a slice when the outputs are consecutive states (hvac), else the index
        lo = idx[0] if idx else 0
        self._at: slice | np.ndarray = (slice(lo, lo + len(idx)) if idx == list(range(lo, lo + len(idx)))
                                        else self.out_idx)

    def __call__(self, m: Measurement) -> np.ndarray:
        if self._y_is_x:
            x = np.array(m.y, dtype=float)
            if x.shape != (self.nx,):
                raise ValueError(f"measurement y must have shape ({self.nx},), got {x.shape}")
            return x
        if self.all_outputs:
            x = np.empty(self.nx)
        else:
            x = np.array(m.x, dtype=float)
            if x.shape != (self.nx,):
                raise ValueError(f"measurement x must have shape ({self.nx},), got {x.shape}")
        x[self._at] = m.y
        return x


# --- fallback plan and bounds ----------------------------------------------------------------

class FallbackPlan:
    """The stated fallback after a failed solve: the shifted previous plan (the input the last
    successful solution planned for this step), and once that runs out the last applied input
    (at the very first step, before any input was applied, the steady-state target input).  The
    caller clips the result into the step's hard limits."""

    def __init__(self, N: int, nu: int) -> None:
        self.N, self.nu = N, nu
        self.plan: np.ndarray | None = None   # (N, nu) last successful plan
        self.age = 0                          # steps since that plan was computed

    def reset(self) -> None:
        self.plan, self.age = None, 0

    def store(self, plan: np.ndarray) -> None:
        self.plan, self.age = plan, 0

    def fallback(self, u_last: np.ndarray | None, u_target: np.ndarray) -> np.ndarray:
        self.age += 1
        if self.plan is not None and self.age < self.N:
            return self.plan[self.age].copy()
        return np.array(u_target if u_last is None else u_last, dtype=float)


def clip_into_bounds(u: np.ndarray, u_min: np.ndarray, u_max: np.ndarray, tol: np.ndarray) -> tuple[np.ndarray, bool]:
    """Clip a solver's answer into the bounds; ``False`` when it was outside by more than ``tol``
    (then the answer is not trusted: the solve counts as failed)."""
    ok = bool((u >= u_min - tol).all() and (u <= u_max + tol).all())
    return np.minimum(np.maximum(u, u_min), u_max), ok


class _InputLimits:
    """The step's hard input limits (``MPCDesign.input_limits``), as arrays and as float lists,
    with the clip tolerance on either side; the bounds alone (no rate bound, or no input applied
    yet) are computed once."""

    __slots__ = ("lo", "hi", "lo_l", "hi_l", "lo_tol", "hi_tol")

    def __init__(self, lo: np.ndarray, hi: np.ndarray, tol: np.ndarray) -> None:
        self.lo, self.hi = lo, hi
        self.lo_l, self.hi_l = lo.tolist(), hi.tolist()
        self.lo_tol, self.hi_tol = (lo - tol).tolist(), (hi + tol).tolist()

    def clip(self, u: np.ndarray) -> tuple[np.ndarray, bool]:
        """``clip_into_bounds(u, lo, hi, tol)``, the same result, with the tests on floats."""
        v = u.tolist()
        if within(v, self.lo_l, self.hi_l):   # inside (tol ≥ 0): clipping leaves every bit of u
            return u.copy(), True
        return np.minimum(np.maximum(u, self.lo), self.hi), within(v, self.lo_tol, self.hi_tol)


class MPCController(Controller):
    """What lmpc and nmpc share around their solvers: configuration check against the plant, the
    verbs, the set-up around the solver, the offset-free step and the counters ``stats()``
    reports (solves, solve failures, unreachable steady-state targets).

    - ``prepare()`` designs once (:func:`controllers.mpc.design.design_mpc`), sets up the solver
      (the subclass's ``_setup_solver``), the disturbance estimator on the subclass's prediction
      model (``_predictor``), its steady-state target (``_steady_state_target``), the state
      read-out and the fallback plan; a later call returns the first call's record
    - ``reset()`` clears the run state only: counters, estimator, target warm start, fallback
      plan, last input and the solver's warm start and caches (``_reset_solver_state``); it needs
      ``prepare()``
    - ``act(m)`` the step of the module docstring; the subclass only solves (``_solve``: the plan
      in absolute inputs, or ``None`` when the solve failed) and keeps or drops its warm start
      once the answer is accepted or rejected (``_keep_warm_start``)
    """

    deterministic = True
    learns_online = False

    def __init__(self, case: Any, config: MPCConfig | None = None) -> None:
        super().__init__(case, config or self.config_class())
        self.config.validate(self.plant)
        self._solver: Any = None
        self._record: dict[str, Any] | None = None
        self._ny = self.plant.ny
        self._reset_counters()

    # --- set-up ----------------------------------------------------------------------------
    def prepare(self, progress: bool = False) -> dict[str, Any]:
        """Design (model, weights, terminal cost), set up the solver, estimator, target, state
        read-out and fallback plan; idempotent (later calls return the same record)."""
        if self._record is not None:
            return self._record
        t0 = time.perf_counter()
        W = design_mpc(self.case, self.config)
        self.design = W
        self._N, self._nx, self._nu = W.N, self.plant.nx, self.plant.nu
        solver_info = self._setup_solver(W)
        self._estimator = DisturbanceEstimator(self._predictor(W), W.Phi)
        self._target = self._steady_state_target(W)
        self._measure = MeasuredState(self.plant, W.model.C)
        self._plan = FallbackPlan(W.N, self._nu)
        self._tol = self.config.bound_tol * (W.u_max - W.u_min)
        self._box = _InputLimits(*W.input_limits(None), self._tol)   # the limits without a rate bound
        self._rate_limited = W.du_max is not None
        self._clear_run_state()
        self.setup_s = time.perf_counter() - t0
        self._record = {"setup_s": self.setup_s, "horizon": W.N, **solver_info, **W.describe()}
        return self._record

    def _check_prepared(self) -> None:
        if self._record is None:
            raise RuntimeError(f"{type(self).__name__}.prepare() must run before reset()/act()")

    def reset(self) -> None:
        """Clear the run state before a closed-loop run; never designs (``prepare()`` first)."""
        self._check_prepared()
        self._clear_run_state()

    def _clear_run_state(self) -> None:
        self._reset_counters()
        self._estimator.reset()
        self._target.reset()
        self._plan.reset()
        self._u_last: np.ndarray | None = None
        self._reset_solver_state()

    def _reset_counters(self) -> None:
        self._failures = self._solves = self._unreachable = 0

    def stats(self) -> dict[str, float]:
        return {"solves": float(self._solves), "solve_failures": float(self._failures),
                "unreachable_targets": float(self._unreachable)}

    # --- the step --------------------------------------------------------------------------
    def act(self, m: Measurement) -> np.ndarray:
        if self._record is None:
            self._check_prepared()
        check_measurement(m, self._ny, self.plant.nd, self.plant.nx)
        x = self._measure(m)
        d = np.asarray(m.d, dtype=float)
        w = self._estimator.update(x, d)
        x_s, u_s, reachable = self._target.solve(np.asarray(m.y_sp, dtype=float), d, w)
        if not reachable:
            self._unreachable += 1
        self._solves += 1
        plan = self._solve(x, d, w, x_s, u_s)
        u_last = self._u_last
        lim = (self._box if u_last is None or not self._rate_limited
               else _InputLimits(*self.design.input_limits(u_last), self._tol))
        ok = plan is not None
        if ok:
            u0, ok = lim.clip(plan[0])
        self._keep_warm_start(ok)
        if ok:
            self._plan.store(plan)
        else:
            self._failures += 1
            u0 = np.minimum(np.maximum(self._plan.fallback(u_last, u_s), lim.lo), lim.hi)
        self._u_last = u0
        self._estimator.record(u0)
        return u0

    # --- what a solver supplies --------------------------------------------------------------
    def _setup_solver(self, design: MPCDesign) -> dict[str, Any]:
        """Build the solver (``self._solver``); returns its entries of the prepare record."""
        raise NotImplementedError

    def _predictor(self, design: MPCDesign) -> Predictor:
        """The one-step prediction model of the disturbance estimator."""
        raise NotImplementedError

    def _steady_state_target(self, design: MPCDesign) -> SteadyStateTarget:
        """The steady-state target of the prediction model (:class:`SteadyStateTarget`)."""
        raise NotImplementedError

    def _reset_solver_state(self) -> None:
        """Forget the solver's warm start and what it caches between steps."""
        raise NotImplementedError

    def _solve(self, x: np.ndarray, d: np.ndarray, w: np.ndarray, x_s: np.ndarray,
               u_s: np.ndarray) -> np.ndarray | None:
        """One warm-started solve for measured state ``x``, disturbance ``d``, estimate ``w`` and
        target ``(x_s, u_s)``: the plan ``(N, nu)`` in absolute inputs, or ``None`` (failed)."""
        raise NotImplementedError

    def _keep_warm_start(self, accepted: bool) -> None:
        """After ``_solve``: keep its answer as the next warm start (``accepted``) or not."""
        raise NotImplementedError
