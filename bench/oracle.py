"""The oracle: the lowest tracking cost a controller could reach on one (case, scenario, seed).

The oracle knows everything a controller does not: the true (stressed) plant and its changes, every
disturbance (measured or not, past and future), and it sees no sensor noise.  It is held to what
every controller is held to: the input bounds (with an unmeasured input disturbance ``du`` the
plant receives ``clip(u + du)``, so the oracle chooses that effective input inside
``[clip(u_min + du), clip(u_max + du)]``) and the setpoints' view — a segment's setpoint becomes
known at the segment's start.  It minimises the scored objective itself, ``Σ_t Σ_j |e_tj|·dt`` with
``e = y − y_sp`` and ``y`` the true output (:func:`bench.metrics.iae`):

``iae_oracle`` (no preview)
    solved segment by segment, each from the state in which the previous segment's optimum ends.
    Segment ``[a, b)`` chooses the inputs ``u_a … u_{b−2}`` to minimise ``Σ_{t=a}^{b−1} |e_t|``
    (``e_a`` is fixed by the state it starts in); its last input ``u_{b−1}`` moves only ``y_b``,
    which the next segment scores, so it is chosen to minimise ``|y_b − r|`` against the setpoint
    ``r`` the oracle still knows — it keeps holding it.
``iae_preview`` (full preview)
    one problem over the whole run, every setpoint known in advance.  Every controller's applied
    input sequence is feasible for it, so no controller's IAE can be lower (to the solver's
    tolerance): it is a bound.  The segment-by-segment oracle is not one in that strict sense —
    a controller may end a segment in a state that happens to suit the next setpoint better.

Sensor noise does not enter: the scored outputs are the true ones (:func:`bench.runner.run_closed_loop`),
so a noise scenario has its nominal world's oracle.

Formulation: with slack variables ``s_t ≥ |e_t|`` the problem is a linear programme for a plant
that is affine in ``(x, u)`` (checked numerically at random points, :func:`affine_model`): solved
with HiGHS (``scipy.optimize.linprog``).  Any other plant (the heating coil) gets the same slack
formulation as a CasADi NLP over inputs, states and slacks (multiple shooting) solved with IPOPT,
initialised from the inputs that hold the window's setpoint at steady state under the plant and
disturbances at the window's start, simulated forward (a local optimum: for a nonconvex plant the
figure is the best the solver found, not a certificate).  Either way the reported IAE* is that of
the chosen inputs simulated through the plant exactly as the closed loop does, so it is reachable.
"""
from __future__ import annotations

import hashlib
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator, Sequence

import numpy as np

__all__ = ["ORACLE_VERSION", "ORACLE_METRICS", "Problem", "problem_of", "affine_model", "solve",
           "oracle_record", "oracle_path", "read_records", "ensure_oracles", "oracle_rows", "task_id"]

#: bump when the oracle's definition or its solvers change: cached records of another version are
#: recomputed
ORACLE_VERSION = 1
#: the per-cell metrics this module adds (``bench.experiment.collect_metrics``)
ORACLE_METRICS = ("iae_oracle", "iae_preview", "iae_ratio")
#: the relative tolerance of the LP's feasibility and of the NLP (what "≥ 1 up to the solver's
#: tolerance" allows)
SOLVER_TOL = 1e-9
#: IPOPT's option sets: the first runs from each initial guess (:func:`_guesses`), the others then
#: polish the best point found; the inputs with the lowest simulated cost are kept.  The problem is
#: not convex for the coil (its water flow has a kink at zero near the lower valve bound and falls
#: again near the upper one): the exact Hessian with IPOPT's monotone barrier stalled at the kink,
#: the quasi-Newton Hessian from one guess converged to a poor local optimum on one stress
#: scenario, two guesses found the best optimum seen (paper/decisions.md)
NLP_ATTEMPTS = ({"ipopt.mu_strategy": "adaptive", "ipopt.hessian_approximation": "limited-memory"},
                {"ipopt.mu_strategy": "adaptive", "ipopt.max_iter": 50})
NLP_MAX_ITER = 300


@dataclass(frozen=True)
class Problem:
    """What the oracle is solved from, step by step (``n`` steps, ``t = 0 … n−1``):

    plants   the true plant in force at each step (one object per plant change)
    lo, hi   (n, nu) the effective input's bounds
    d        (n + 1, nd) disturbance rows (``d[t]``, ``d[t+1]`` step the plant)
    dy       (n + 1, ny) unmeasured output disturbance (zeros without)
    ref      (n, ny) the setpoints
    segments ``[(start, stop), …]``
    """

    x0: np.ndarray
    plants: tuple[Any, ...]
    lo: np.ndarray
    hi: np.ndarray
    d: np.ndarray
    dy: np.ndarray
    ref: np.ndarray
    segments: tuple[tuple[int, int], ...]
    dt: float

    @property
    def n(self) -> int:
        return len(self.ref)

    def digest(self) -> str:
        """SHA-256 of everything the oracle's figure depends on (and :data:`ORACLE_VERSION`)."""
        h = hashlib.sha256(f"oracle-v{ORACLE_VERSION}".encode())
        kinds = {}
        for p in self.plants:
            if id(p) not in kinds:   # one object per plant change: described once
                kinds[id(p)] = json.dumps([type(p).__module__, type(p).__qualname__, sorted(p.params.items())])
        h.update(json.dumps([kinds[id(p)] for p in self.plants]).encode())
        for a in (self.x0, self.lo, self.hi, self.d, self.dy, self.ref, np.asarray(self.segments, dtype=float)):
            a = np.ascontiguousarray(a, dtype=float)
            h.update(str(a.shape).encode())
            h.update(a.tobytes())
        h.update(repr(float(self.dt)).encode())
        return h.hexdigest()


def problem_of(world: Any) -> Problem:
    """The oracle's problem of a case or a stress scenario's world (:func:`plants.scenarios.make_world`)."""
    plant0 = world.plant
    n, nu, ny = world.n_steps, plant0.nu, plant0.ny
    changes = dict(world.plants_by_step())
    plants, plant = [], changes[0]
    for t in range(n):
        plant = changes.get(t, plant)
        plants.append(plant)
    u_min, u_max = (np.broadcast_to(np.asarray(b, dtype=float), (n, nu)) for b in (plant0.u_min, plant0.u_max))
    du = getattr(world, "input_disturbance", None)
    if du is None:
        lo, hi = u_min.copy(), u_max.copy()
    else:  # the plant receives clip(u + du): the image of [u_min, u_max] under it
        du = np.asarray(du, dtype=float).reshape(n, nu)
        lo = np.minimum(np.maximum(u_min, u_min + du), u_max)
        hi = np.maximum(np.minimum(u_max, u_max + du), u_min)
    dy = getattr(world, "output_disturbance", None)
    dy = np.zeros((n + 1, ny)) if dy is None else np.asarray(dy, dtype=float).reshape(n + 1, ny)
    d = np.asarray(world.d, dtype=float).reshape(len(world.d), plant0.nd)[: n + 1]
    return Problem(x0=np.asarray(world.x0, dtype=float).copy(), plants=tuple(plants), lo=lo, hi=hi, d=d, dy=dy,
                   ref=np.asarray(world.setpoints, dtype=float), segments=tuple((s.start, s.stop) for s in world.segments),
                   dt=float(world.dt))


# --- the plant as the solvers see it ---------------------------------------------------------------

@dataclass(frozen=True)
class Affine:
    """``x+ ≈ f(x̄, ū, d, d+) + A (x − x̄) + B (u − ū)``, ``y ≈ h(x̄) + C (x − x̄)``: exact for an
    affine plant (``x̄ = 0, ū = 0``), a linearisation otherwise (the NLP's initial guess)."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    x_bar: np.ndarray
    u_bar: np.ndarray

    def offset(self, plant: Any, d: np.ndarray, dn: np.ndarray) -> np.ndarray:
        """``c`` of ``x+ = A x + B u + c`` at one step's disturbance rows."""
        return _f(plant, self.x_bar, self.u_bar, d, dn) - self.A @ self.x_bar - self.B @ self.u_bar

    def h0(self, plant: Any) -> np.ndarray:
        return plant.output(self.x_bar) - self.C @ self.x_bar


def linearised(plant: Any, x_bar: np.ndarray, u_bar: np.ndarray, d: np.ndarray) -> Affine:
    lm = plant.linearize(x_bar, u_bar, d)
    return Affine(A=lm.A, B=lm.B, C=lm.C, x_bar=np.asarray(x_bar, dtype=float), u_bar=np.asarray(u_bar, dtype=float))


def _f(plant: Any, x: np.ndarray, u: np.ndarray, d: np.ndarray, dn: np.ndarray) -> np.ndarray:
    return np.asarray(plant.f(x, u, d, dn), dtype=float).reshape(plant.nx)


def affine_model(plant: Any, d_rows: np.ndarray, rng_seed: int = 0, tol: float = 1e-9) -> Affine | None:
    """The plant's affine form if it has one (``None`` otherwise): ``plants.linear.is_affine`` on
    the problem's disturbance rows, then the Jacobians from CasADi at ``x0`` and the mid input."""
    from plants.linear import is_affine
    d_rows = np.asarray(d_rows, dtype=float).reshape(len(d_rows), plant.nd)
    if not is_affine(plant, d_rows if len(d_rows) else np.zeros((0, plant.nd)), rng_seed, tol):
        return None
    d0 = d_rows[0] if len(d_rows) else np.zeros(plant.nd)
    lm = plant.linearize(np.asarray(plant.x0, dtype=float), 0.5 * (np.asarray(plant.u_min, dtype=float)
                                                                   + np.asarray(plant.u_max, dtype=float)), d0)
    return Affine(A=lm.A, B=lm.B, C=lm.C, x_bar=np.zeros(plant.nx), u_bar=np.zeros(plant.nu))


# --- one window: inputs u[t0 .. t1−1] minimising Σ_{t=t0+1}^{t1} |y_t + dy_t − ref_t| --------------

class OracleFailure(RuntimeError):
    """A solver did not return an optimum (the record says which and why)."""


def _window_lp(pb: Problem, models: dict[int, Affine], x_init: np.ndarray, t0: int, t1: int,
               ref: np.ndarray) -> np.ndarray:
    """The window's LP (variables ``u_0 … u_{L−1}``, ``x_1 … x_L``, slacks ``s_1 … s_L``; the
    dynamics as equalities, ``±e_k ≤ s_k`` as inequalities, cost ``dt·Σs``) solved by HiGHS."""
    import scipy.optimize
    import scipy.sparse as sp
    L = t1 - t0
    p0 = pb.plants[t0]
    nx, nu, ny = p0.nx, p0.nu, p0.ny
    nU, nX = L * nu, L * nx
    iu = lambda k: k * nu            # noqa: E731  (column of u_k, k = 0 … L−1)
    ix = lambda k: nU + (k - 1) * nx  # noqa: E731  (column of x_k, k = 1 … L)
    is_ = lambda k: nU + nX + (k - 1) * ny  # noqa: E731
    nvar = nU + nX + L * ny
    eq_r, eq_c, eq_v, b_eq = [], [], [], np.zeros(nX)
    ub_r, ub_c, ub_v, b_ub = [], [], [], np.zeros(2 * L * ny)

    def put(rows, cols, vals, r0, c0, M):
        M = np.atleast_2d(M)
        for i in range(M.shape[0]):
            for j in range(M.shape[1]):
                if M[i, j] != 0.0:
                    rows.append(r0 + i)
                    cols.append(c0 + j)
                    vals.append(M[i, j])

    for k in range(L):       # x_{k+1} − A x_k − B u_k = c_k
        t = t0 + k
        plant, m = pb.plants[t], models[id(pb.plants[t])]
        c = m.offset(plant, pb.d[t], pb.d[t + 1])
        r0 = k * nx
        put(eq_r, eq_c, eq_v, r0, ix(k + 1), np.eye(nx))
        put(eq_r, eq_c, eq_v, r0, iu(k), -m.B)
        if k == 0:
            b_eq[r0:r0 + nx] = c + m.A @ x_init
        else:
            put(eq_r, eq_c, eq_v, r0, ix(k), -m.A)
            b_eq[r0:r0 + nx] = c
    for k in range(1, L + 1):  # ±(C x_k + g_k) ≤ s_k
        t = t0 + k
        plant_t = pb.plants[min(t, pb.n - 1)]
        m = models[id(plant_t)]
        g = m.h0(plant_t) + pb.dy[t] - ref[k - 1]
        r0 = 2 * (k - 1) * ny
        put(ub_r, ub_c, ub_v, r0, ix(k), m.C)
        put(ub_r, ub_c, ub_v, r0, is_(k), -np.eye(ny))
        b_ub[r0:r0 + ny] = -g
        put(ub_r, ub_c, ub_v, r0 + ny, ix(k), -m.C)
        put(ub_r, ub_c, ub_v, r0 + ny, is_(k), -np.eye(ny))
        b_ub[r0 + ny:r0 + 2 * ny] = g
    A_eq = sp.csr_matrix((eq_v, (eq_r, eq_c)), shape=(nX, nvar))
    A_ub = sp.csr_matrix((ub_v, (ub_r, ub_c)), shape=(2 * L * ny, nvar))
    cost = np.zeros(nvar)
    cost[nU + nX:] = pb.dt
    bounds = np.zeros((nvar, 2))
    bounds[:nU, 0], bounds[:nU, 1] = pb.lo[t0:t1].ravel(), pb.hi[t0:t1].ravel()
    bounds[nU:nU + nX] = (-np.inf, np.inf)
    bounds[nU + nX:] = (0.0, np.inf)
    res = scipy.optimize.linprog(cost, A_ub=A_ub, b_ub=b_ub, A_eq=A_eq, b_eq=b_eq, bounds=bounds, method="highs",
                                 options={"primal_feasibility_tolerance": SOLVER_TOL,
                                          "dual_feasibility_tolerance": SOLVER_TOL})
    if res.status != 0 or res.x is None:
        raise OracleFailure(f"HiGHS: {res.message}")
    return np.clip(res.x[:nU].reshape(L, nu), pb.lo[t0:t1], pb.hi[t0:t1])


def _steady_hold(pb: Problem, t0: int, r: np.ndarray) -> np.ndarray:
    """The input that holds ``r`` at steady state under the plant and disturbances at ``t0``."""
    from plants.linear import steady_state_for_output
    plant = pb.plants[t0]
    try:
        _, u = steady_state_for_output(plant, r - pb.dy[t0], pb.d[t0] if plant.nd else None)
    except (RuntimeError, np.linalg.LinAlgError, ValueError):
        u = 0.5 * (np.asarray(plant.u_min, dtype=float) + np.asarray(plant.u_max, dtype=float))
    return np.asarray(u, dtype=float)


def _window_nlp(pb: Problem, x_init: np.ndarray, t0: int, t1: int, ref: np.ndarray) -> np.ndarray:
    import casadi as ca
    L = t1 - t0
    p0 = pb.plants[t0]
    nx, nu, ny = p0.nx, p0.nu, p0.ny
    funcs: dict[int, Any] = {}

    def step_fn(plant: Any) -> Any:
        if id(plant) not in funcs:
            x, u = ca.SX.sym("x", nx), ca.SX.sym("u", nu)
            d, dn = ca.SX.sym("d", plant.nd), ca.SX.sym("dn", plant.nd)
            funcs[id(plant)] = ca.Function("F", [x, u, d, dn], [plant.f(x, u, d, dn), plant.h(plant.f(x, u, d, dn))])
        return funcs[id(plant)]

    U, X, S = ca.SX.sym("U", nu, L), ca.SX.sym("X", nx, L), ca.SX.sym("S", ny, L)
    g, xk = [], ca.DM(x_init)
    for k in range(L):
        t = t0 + k
        F = step_fn(pb.plants[t])
        x_next, _ = F(xk, U[:, k], pb.d[t], pb.d[t + 1])
        g.append(X[:, k] - x_next)
        # the output at t + 1 is read with the plant in force at t + 1
        plant_next = pb.plants[min(t + 1, pb.n - 1)]
        e = plant_next.h(X[:, k]) + pb.dy[t + 1] - ref[k]
        g.append(S[:, k] - e)
        g.append(S[:, k] + e)
        xk = X[:, k]
    z = ca.veccat(U, X, S)
    nlp = {"x": z, "f": pb.dt * ca.sum1(ca.vec(S)), "g": ca.vertcat(*g)}
    base = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.tol": SOLVER_TOL,
            "ipopt.acceptable_tol": 1e-7, "ipopt.max_iter": NLP_MAX_ITER}
    lbz = np.concatenate([pb.lo[t0:t1].ravel(), np.full(L * nx, -np.inf), np.zeros(L * ny)])
    ubz = np.concatenate([pb.hi[t0:t1].ravel(), np.full(L * nx, np.inf), np.full(L * ny, np.inf)])
    ng = L * (nx + 2 * ny)
    lbg, ubg = np.zeros(ng), np.zeros(ng)
    for k in range(L):
        o = k * (nx + 2 * ny) + nx
        ubg[o:o + 2 * ny] = np.inf
    solvers = [ca.nlpsol("oracle", "ipopt", nlp, {**base, **extra}) for extra in NLP_ATTEMPTS]
    tried: list[str] = []
    best: tuple[float, np.ndarray, bool] | None = None

    def attempt(solver: Any, U0: np.ndarray) -> None:
        nonlocal best
        X0, S0 = _simulate(pb, x_init, t0, U0, ref)
        z0 = np.concatenate([U0.T.ravel(order="F"), X0.T.ravel(order="F"), S0.T.ravel(order="F")])
        sol = solver(x0=z0, lbx=lbz, ubx=ubz, lbg=lbg, ubg=ubg)
        status = solver.stats().get("return_status", "")
        zs = np.asarray(sol["x"], dtype=float).ravel()
        U = np.clip(zs[:L * nu].reshape(L, nu), pb.lo[t0:t1], pb.hi[t0:t1])
        converged = status in ("Solve_Succeeded", "Solved_To_Acceptable_Level")
        if not converged:
            tried.append(status)
        cost = float(_simulate(pb, x_init, t0, U, ref)[1].sum())
        if np.isfinite(cost) and (best is None or cost < best[0] - 1e-12 * (1.0 + best[0])):
            best = (cost, U, converged)

    for U0 in _guesses(pb, x_init, t0, t1, ref):
        cost0 = float(_simulate(pb, x_init, t0, U0, ref)[1].sum())
        if best is None or cost0 < best[0]:
            best = (cost0, U0, False)
        attempt(solvers[0], U0)
    for solver in solvers[1:]:   # polish the best point with the other settings
        assert best is not None
        attempt(solver, best[1])
    assert best is not None
    if not best[2] and tried:
        raise _Unconverged(best[1], f"IPOPT: {', '.join(sorted(set(tried)))}")
    return best[1]


def _guesses(pb: Problem, x_init: np.ndarray, t0: int, t1: int, ref: np.ndarray) -> list[np.ndarray]:
    """The NLP's initial guesses: the LP solution of the plant linearised at the window's start
    (around the input that holds its setpoint), and that input held."""
    L, p0 = t1 - t0, pb.plants[t0]
    u_hold = np.clip(_steady_hold(pb, t0, ref[0]), pb.lo[t0], pb.hi[t0])
    held = np.clip(np.broadcast_to(u_hold, (L, p0.nu)), pb.lo[t0:t1], pb.hi[t0:t1])
    d0 = pb.d[t0] if p0.nd else np.zeros(0)
    distinct = {id(p): p for p in pb.plants[t0:t1 + 1]}
    models = {k: linearised(p, x_init, u_hold, d0) for k, p in distinct.items()}
    try:
        return [_window_lp(pb, models, x_init, t0, t1, ref), held]
    except OracleFailure:
        return [held]


class _Unconverged(OracleFailure):
    """No attempt converged; ``inputs`` is the best iterate found (what the record then uses)."""

    def __init__(self, inputs: np.ndarray, message: str) -> None:
        super().__init__(message)
        self.inputs = inputs


def _simulate(pb: Problem, x_init: np.ndarray, t0: int, U: np.ndarray, ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """States ``x_{t0+1} … x_{t0+L}`` and ``|e|`` at those steps under inputs ``U``."""
    L = len(U)
    X, E = np.empty((L, len(x_init))), np.empty((L, pb.ref.shape[1]))
    x = np.asarray(x_init, dtype=float)
    for k in range(L):
        t = t0 + k
        x = pb.plants[t].step(x, U[k], pb.d[t], pb.d[t + 1])
        X[k] = x
        E[k] = np.abs(pb.plants[min(t + 1, pb.n - 1)].output(x) + pb.dy[t + 1] - ref[k])
    return X, E


# --- the two oracles ------------------------------------------------------------------------------

def _models(pb: Problem) -> dict[int, Affine] | None:
    out: dict[int, Affine] = {}
    for p in pb.plants:
        if id(p) not in out:
            m = affine_model(p, pb.d)
            if m is None:
                return None
            out[id(p)] = m
    return out


def _window(pb: Problem, models: dict[int, Affine] | None, x: np.ndarray, t0: int, t1: int,
            ref: np.ndarray, notes: list[str]) -> np.ndarray:
    """The window's inputs; an NLP that did not converge gives its best iterate and a note."""
    if t1 <= t0:
        return np.zeros((0, pb.lo.shape[1]))
    if models is not None:
        return _window_lp(pb, models, x, t0, t1, ref)
    try:
        return _window_nlp(pb, x, t0, t1, ref)
    except _Unconverged as exc:
        notes.append(f"steps {t0}-{t1}: {exc} (best iterate used)")
        return exc.inputs


def rollout(pb: Problem, U: np.ndarray) -> np.ndarray:
    """The scored outputs ``y_t`` (true output + output disturbance), ``t = 0 … n−1``, under the
    effective inputs ``U`` (n, nu) — stepped exactly as the closed loop steps the plant."""
    n = pb.n
    Y = np.empty((n, pb.ref.shape[1]))
    x = pb.x0.copy()
    for t in range(n):
        Y[t] = pb.plants[t].output(x) + pb.dy[t]
        x = pb.plants[t].step(x, U[t], pb.d[t], pb.d[t + 1])
    return Y


def solve(pb: Problem, method: str | None = None) -> dict[str, Any]:
    """Both oracles of ``pb``: ``{"iae_oracle", "iae_preview", "method", "segments_iae", "inputs",
    "preview_inputs", "solve_s"}``.  ``method``: ``"lp"`` or ``"nlp"`` (default: LP when every plant
    in force is affine, else NLP) — the two give the same figure on a linear plant (the
    cross-check of the tests)."""
    t_start = time.perf_counter()
    models = _models(pb) if method in (None, "lp") else None
    if method == "lp" and models is None:
        raise ValueError("the LP oracle needs a plant that is affine in (x, u)")
    kind = "lp-highs" if models is not None else "nlp-ipopt"
    n, nu = pb.n, pb.lo.shape[1]
    notes: list[str] = []
    hold = lambda t: np.clip(U[t - 1] if t > 0 else 0.5 * (pb.lo[0] + pb.hi[0]), pb.lo[t], pb.hi[t])  # noqa: E731

    # no preview: segment by segment
    U = np.zeros((n, nu))
    x = pb.x0.copy()
    for a, b in pb.segments:
        ref = pb.ref[a:b]
        U[a:b - 1] = _window(pb, models, x, a, b - 1, ref[1:], notes)
        if b < n:   # the last input holds this segment's setpoint one step further
            xb = _advance(pb, x, a, U[a:b - 1])
            U[b - 1] = _window(pb, models, xb, b - 1, b, ref[-1:], notes)[0]
        else:
            U[b - 1] = hold(b - 1)
        x = _advance(pb, x, a, U[a:b])
    Y = rollout(pb, U)
    err = np.abs(Y - pb.ref)
    # full preview: one window over the run
    Up = np.zeros((n, nu))
    Up[: n - 1] = _window(pb, models, pb.x0, 0, n - 1, pb.ref[1:], notes)
    Up[n - 1] = np.clip(Up[n - 2] if n > 1 else pb.lo[0], pb.lo[n - 1], pb.hi[n - 1])
    Yp = rollout(pb, Up)
    return {"method": kind, "iae_oracle": float(err.sum() * pb.dt), "iae_preview": float(np.abs(Yp - pb.ref).sum() * pb.dt),
            "segments_iae": [float(err[a:b].sum() * pb.dt) for a, b in pb.segments],
            "inputs": U, "preview_inputs": Up, "notes": notes, "solve_s": time.perf_counter() - t_start}


def _advance(pb: Problem, x: np.ndarray, t0: int, U: np.ndarray) -> np.ndarray:
    for k in range(len(U)):
        x = pb.plants[t0 + k].step(x, U[k], pb.d[t0 + k], pb.d[t0 + k + 1])
    return x


# --- records in the run folder --------------------------------------------------------------------

#: the record format of ``oracle/<task>.json``
RECORD_FORMAT = "oracle-1"


def task_id(case: str, scenario: str, seed: int) -> str:
    """``siso@mismatch-gain-1.3__seed100`` (``siso__seed100`` for the nominal scenario): a cell id
    without its controller."""
    where = case if scenario == "nominal" else f"{case}@{scenario}"
    return f"{where}__seed{int(seed)}"


def oracle_path(out: str | Path, case: str, scenario: str, seed: int) -> Path:
    return Path(out) / "oracle" / f"{task_id(case, scenario, seed)}.json"


def oracle_record(case: str, scenario: str, seed: int, pb: Problem | None = None) -> dict[str, Any]:
    """Solve both oracles of one task and return its record (never raises for a solver failure:
    the record's ``status`` is ``"failed"`` and its figures NaN)."""
    from plants.scenarios import make_world
    if pb is None:
        pb = problem_of(make_world(f"{case}/{scenario}", seed))
    rec: dict[str, Any] = {"task": {"case": case, "scenario": scenario, "seed": int(seed)},
                           "oracle_version": ORACLE_VERSION, "problem_sha256": pb.digest()}
    t0 = time.perf_counter()
    try:
        res = solve(pb)
    except OracleFailure as exc:
        rec.update(status="failed", error=str(exc), method="", iae_oracle=math.nan, iae_preview=math.nan,
                   segments_iae=[], notes=[], solve_s=time.perf_counter() - t0)
        return rec
    rec.update(status="unconverged" if res["notes"] else "ok", error="", method=res["method"],
               iae_oracle=res["iae_oracle"], iae_preview=res["iae_preview"], segments_iae=res["segments_iae"],
               notes=res["notes"], solve_s=res["solve_s"])
    return rec


def _seal(rec: dict[str, Any]) -> dict[str, Any]:
    from .runfolder import record_digest
    rec = {k: v for k, v in rec.items() if k != "record_sha256"}
    rec["format"] = RECORD_FORMAT
    rec["record_sha256"] = record_digest(rec)
    return rec


def _read(path: Path) -> dict[str, Any] | None:
    """A valid record at ``path`` (checksum and shape), else None."""
    from .io import read_json
    from .runfolder import record_digest
    try:
        rec = read_json(path)
    except (OSError, ValueError):
        return None
    if not isinstance(rec, dict) or rec.get("format") != RECORD_FORMAT or rec.get("record_sha256") != record_digest(rec):
        return None
    if not all(isinstance(rec.get(k), (int, float)) for k in ("iae_oracle", "iae_preview", "solve_s")):
        return None
    return rec


def read_records(out: str | Path) -> list[dict[str, Any]]:
    """The valid oracle records of a run folder (task order)."""
    folder = Path(out) / "oracle"
    if not folder.is_dir():
        return []
    return [r for p in sorted(folder.glob("*.json")) if (r := _read(p)) is not None]


def _solve_task(task: tuple[str, str, int]) -> dict[str, Any]:
    """A pool worker's job: one task's record (one thread: the pool supplies the parallelism)."""
    return oracle_record(*task)


def ensure_oracles(out: str | Path, tasks: Sequence[tuple[str, str, int]],
                   jobs: int | None = None) -> dict[tuple[str, str, int], dict[str, Any]]:
    """The oracle record of every task, from ``out/oracle/`` where a valid record of the same
    problem (its SHA-256) and oracle version is there, else solved — each distinct problem once,
    on ``jobs`` worker processes (default: the cores available) — and written.  A task whose world
    cannot be built any more (an external case whose module is gone) is left out; a folder that
    cannot be written still gets the figures (computed, not cached)."""
    import os

    from plants.scenarios import make_world
    out = Path(out)
    by_digest: dict[str, dict[str, Any]] = {}
    for rec in read_records(out):
        if rec.get("oracle_version") == ORACLE_VERSION and not rec.get("same_as"):
            by_digest.setdefault(rec["problem_sha256"], rec)
    found: dict[tuple[str, str, int], dict[str, Any]] = {}
    todo: dict[tuple[str, str, int], str] = {}
    problems: dict[tuple[str, str, int], Problem] = {}
    for case, scenario, seed in tasks:
        key = (case, scenario, int(seed))
        try:
            problems[key] = problem_of(make_world(f"{case}/{scenario}", int(seed)))
        except (ValueError, KeyError):
            continue
        digest = problems[key].digest()
        cached = _read(oracle_path(out, *key))
        if cached is not None and cached.get("problem_sha256") == digest and cached.get("oracle_version") == ORACLE_VERSION:
            found[key] = cached
        else:
            todo[key] = digest
    first: dict[str, tuple[str, str, int]] = {}
    for key, digest in todo.items():
        if digest not in by_digest:
            first.setdefault(digest, key)
    for key, rec in _solve_all(list(first.values()), jobs if jobs is not None else len(os.sched_getaffinity(0)), problems):
        rec = by_digest[rec["problem_sha256"]] = _seal(rec)
        _write(out, key, rec)    # as each finishes: an interrupted report keeps what it solved
    for key, digest in todo.items():
        same = by_digest[digest]
        if first.get(digest) == key:
            rec = same
        else:   # the same problem under another name (a noise scenario, another seed)
            rec = _seal({**same, "task": {"case": key[0], "scenario": key[1], "seed": key[2]}, "solve_s": 0.0,
                         "same_as": task_id(**same["task"])})
        found[key] = rec
        if first.get(digest) != key:
            _write(out, key, rec)
    return found


def _write(out: Path, key: tuple[str, str, int], rec: dict[str, Any]) -> None:
    from .io import atomic_write_json
    try:
        atomic_write_json(oracle_path(out, *key), rec)
    except OSError:
        pass   # a read-only folder: the figures are still reported, only not cached


def _solve_all(tasks: list[tuple[str, str, int]], jobs: int,
               problems: dict[tuple[str, str, int], Problem]) -> Iterator[tuple[tuple[str, str, int], dict[str, Any]]]:
    """Every task's record as it is solved: the LPs here (a fraction of a second each), the NLPs
    (seconds each) on a pool of ``jobs`` processes when there are several."""
    nlp = [t for t in tasks if _models(problems[t]) is None]
    pooled = nlp if jobs > 1 and len(nlp) > 1 else []
    for t in tasks:
        if t not in pooled:
            yield t, oracle_record(*t, problems[t])
    if pooled:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor, as_completed
        with ProcessPoolExecutor(max_workers=min(jobs, len(pooled)), mp_context=multiprocessing.get_context("spawn")) as pool:
            futures = {pool.submit(_solve_task, t): t for t in pooled}
            for fut in as_completed(futures):
                yield futures[fut], fut.result()


def oracle_rows(metrics: dict[str, float], rec: dict[str, Any] | None) -> dict[str, float]:
    """The per-cell metrics of :data:`ORACLE_METRICS` for a cell with ``metrics`` on a task whose
    oracle record is ``rec``: ``iae_ratio = iae / iae_oracle`` (1 is the best possible; NaN when
    the oracle failed or is 0)."""
    if rec is None:
        return {}
    star, preview = float(rec["iae_oracle"]), float(rec["iae_preview"])
    iae = float(metrics.get("iae", math.nan))
    ratio = iae / star if math.isfinite(star) and star > 0.0 else math.nan
    return {"iae_oracle": star, "iae_preview": preview, "iae_ratio": ratio}
