"""What the linear (OSQP) and nonlinear (CasADi) MPC share: configuration, weights, the cost,
the operating point, the steady-state target, the robustness rule and the fallback plan.

Both controllers solve, every step, the same finite-horizon problem (SPEC §3)::

    min  Σ_{k=0}^{N−1} [ ‖C(x_k − x_s)‖²_Q + ‖u_k − u_s‖²_R + ‖u_k − u_{k−1}‖²_S ] + ‖x_N − x_s‖²_P
    s.t. x_0 = x̂,  x_{k+1} = F(x_k, u_k, d) + ŵ,  u_min ≤ u_k ≤ u_max,  (|u_k − u_{k−1}| ≤ Δu_max),
         u_{−1} = the input applied at the previous step

with ``x̂`` the measured state (:class:`MeasuredState`), ``F`` the prediction model (lmpc: the
exact/linearised model; nmpc: the plant's own ``f``), ``d`` the measured disturbance held constant
over the horizon, ``ŵ`` the offset-free disturbance estimate of :mod:`controllers.estimation`, and
``(x_s, u_s)`` the steady-state target (:class:`SteadyStateTarget`): the model steady state, with
ŵ, whose output is the setpoint.  The costs are written once, in :func:`stage_cost` and
:func:`terminal_cost`; lmpc's QP matrices are their exact derivatives (:func:`condensed_qp`), nmpc
uses them symbolically, so the two controllers minimise the same function.

Weights (from the nominal model; nothing is fitted to an evaluation scenario)::

    Q = q_weight · diag(1/ε²)       ε = the case's tracking band per output
    R = r_weight · Gᵀ Q G           G = C (I − A)⁻¹ B, the steady-state gain at the operating point
    S = rate_weight · Gᵀ Q G
    P = the DARE solution for (A, B, CᵀQC, R)   (the unconstrained infinite-horizon cost-to-go)

``R`` measures an input deviation by the output deviation it causes at steady state, so one
``r_weight`` means the same in every direction of the ill-conditioned distillation column (with
``R ∝ diag(1/u_span²)`` the column's weak direction, σ_min/σ_max ≈ 1/142, is penalised so hard that
its outputs settle in > 120 min instead of ≈ 55).  ``r_weight`` itself comes from a robustness
rule (:func:`design_mpc`, ``MPCConfig.gain_margin``): the tracking weight alone would make the loop
nearly dead-beat, and a dead-beat loop on a slow plant has an upper gain margin of only
(1 + a)/a ≈ 2 (distillation, a = e^(−1/75)) — the doubled gain of ``plant_change`` would sit on the
stability boundary.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np
import scipy.linalg
import scipy.optimize

from plants.base import LinearModel, Plant

from .base import Controller, Measurement

__all__ = [
    "MPCConfig", "MPCDesign", "design_mpc", "stage_cost", "terminal_cost", "horizon_cost", "condensed_qp",
    "qp_matrices", "terminal_weight", "robustly_stable", "active_input_range",
    "operating_point", "MeasuredState", "SteadyStateTarget", "FallbackPlan", "clip_into_bounds",
]

ESTIMATORS = ("plant", "first_order")


@dataclass
class MPCConfig:
    """Configuration shared by ``lmpc`` and ``nmpc`` (the defaults are the documented design).

    horizon         N, prediction and control horizon in steps (20: ≥ 3 time constants of the paper
                    machine (τ ≈ 2 s) and of the heating coil (τ ≈ 7–14 s); for the distillation
                    column (τ = 75 min) the terminal cost P carries the tail, so N need not cover it)
    q_weight        multiplies Q = diag(1/ε²): an error of one tracking band costs q_weight per step
    r_weight        multiplies R = GᵀQG on ``u − u_s``.  None (default) = the robustness rule of
                    :func:`design_mpc` (the most aggressive weight whose loop tolerates an input-gain
                    error up to ``gain_margin``); a number overrides it
    rate_weight     multiplies S = GᵀQG on ``u_k − u_{k−1}`` (0: R alone sets the aggressiveness;
                    the robustness rule accounts for S when it is set)
    gain_margin     required upper gain margin of the unconstrained loop, estimator included (3.0,
                    ≈ 9.5 dB: above the usual minimum GM > 2 (Skogestad & Postlethwaite 2005,
                    §2.4.3) and about what SIMC-tuned PI loops have)
    du_max          optional hard rate bound per input [input units per step]; None = no bound
    estimator       the disturbance filter Φ of :mod:`controllers.estimation`: "plant" (Φ = A, the
                    DMC/IMC output-disturbance estimate; no tuning parameter) or "first_order"
                    (Φ = (1 − α)·I)
    estimator_gain  α for ``estimator="first_order"`` (0.3); unused otherwise
    op_setpoint     where a nonlinear plant is linearised (lmpc model; weights, terminal cost and
                    robustness rule of both): None = the case's initial state x0 (a steady state:
                    for hvac u = 200 at nominal d, SPEC §2) with the input that holds it; else the
                    steady state at nominal d whose output is this setpoint.  Linear plants: exact
                    anywhere (the origin is used)
    bound_tol       a solver's answer may exceed an input bound by its feasibility tolerance; up to
                    ``bound_tol · u_span`` it is clipped into the bounds (so raw outputs never
                    violate them), beyond it the solve counts as failed (1e-6 ≫ the solvers'
                    tolerances on these scales)
    """

    horizon: int = 20
    q_weight: float = 1.0
    r_weight: float | None = None
    rate_weight: float = 0.0
    gain_margin: float = 3.0
    du_max: tuple[float, ...] | None = None
    estimator: str = "plant"
    estimator_gain: float = 0.3
    op_setpoint: tuple[float, ...] | None = None
    bound_tol: float = 1e-6

    def validate(self, plant: Plant) -> None:
        """Raise ``ValueError`` naming a bad value and the allowed range."""
        if isinstance(self.horizon, bool) or not isinstance(self.horizon, (int, np.integer)) or self.horizon < 1:
            raise ValueError(f"horizon must be an integer ≥ 1, got {self.horizon!r}")
        if not np.isfinite(self.q_weight) or self.q_weight <= 0:
            raise ValueError(f"q_weight must be a finite number > 0, got {self.q_weight!r}")
        if self.r_weight is not None and (not np.isfinite(self.r_weight) or self.r_weight <= 0):
            raise ValueError(f"r_weight must be None (robustness rule) or a finite number > 0, got {self.r_weight!r}")
        if not np.isfinite(self.rate_weight) or self.rate_weight < 0:
            raise ValueError(f"rate_weight must be a finite number ≥ 0, got {self.rate_weight!r}")
        if not 1.0 < self.gain_margin <= 100.0:
            raise ValueError(f"gain_margin must lie in (1, 100], got {self.gain_margin!r}")
        if self.estimator not in ESTIMATORS:
            raise ValueError(f"estimator must be one of {ESTIMATORS}, got {self.estimator!r}")
        if not 0.0 < self.estimator_gain <= 1.0:
            raise ValueError(f"estimator_gain must lie in (0, 1], got {self.estimator_gain!r}")
        if self.du_max is not None:
            du = np.asarray(self.du_max, dtype=float)
            if du.shape != (plant.nu,) or not np.all(du > 0) or not np.all(np.isfinite(du)):
                raise ValueError(f"du_max must be {plant.nu} finite number(s) > 0 [input units/step], "
                                 f"got {self.du_max!r}")
        if self.op_setpoint is not None and np.shape(self.op_setpoint) != (plant.ny,):
            raise ValueError(f"op_setpoint must have {plant.ny} value(s), got {self.op_setpoint!r}")
        if not 0 <= self.bound_tol < 1e-2:
            raise ValueError(f"bound_tol must lie in [0, 1e-2), got {self.bound_tol!r}")


@dataclass(frozen=True)
class MPCDesign:
    """Everything both MPCs derive from the nominal plant and the configuration."""

    N: int
    model: LinearModel        # linearisation at the operating point (exact for linear plants)
    Q: np.ndarray             # (ny, ny) output weight
    R: np.ndarray             # (nu, nu) input-deviation weight
    S: np.ndarray             # (nu, nu) input-rate weight
    P: np.ndarray             # (nx, nx) terminal weight (DARE)
    Phi: np.ndarray           # (nx, nx) disturbance-estimator filter
    r_weight: float           # the r_weight used (from the robustness rule unless configured)
    qp: ca.Function           # condensed_qp of the model: (Q, R, S, P) -> (H, G_x, G_u)
    u_min: np.ndarray
    u_max: np.ndarray
    du_max: np.ndarray | None

    def input_limits(self, u_last: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """The hard limits on this step's input: the bounds, intersected with the rate bound
        around the last applied input when ``du_max`` is set."""
        if self.du_max is None or u_last is None:
            return self.u_min, self.u_max
        return np.maximum(self.u_min, u_last - self.du_max), np.minimum(self.u_max, u_last + self.du_max)

    def cost(self, X: list[Any], U: list[Any], x_s: Any, u_s: Any, u_prev: Any) -> Any:
        """:func:`horizon_cost` with this design's weights."""
        return horizon_cost(X, U, x_s, u_s, u_prev, self.model.C, self.Q, self.R, self.S, self.P)

    def describe(self) -> dict[str, Any]:
        m = self.model
        return {"horizon": self.N, "r_weight": self.r_weight, "Q": self.Q.tolist(), "R": self.R.tolist(),
                "S": self.S.tolist(), "P": self.P.tolist(), "Phi": self.Phi.tolist(), "x_op": m.x_op.tolist(),
                "u_op": m.u_op.tolist(), "d_op": m.d_op.tolist(),
                "du_max": None if self.du_max is None else self.du_max.tolist()}


# --- the cost: one place --------------------------------------------------------------------

def stage_cost(dx: Any, du: Any, ddu: Any, C: Any, Q: Any, R: Any, S: Any) -> Any:
    """``‖C dx‖²_Q + ‖du‖²_R + ‖ddu‖²_S`` with ``dx = x − x_s``, ``du = u − u_s``,
    ``ddu = u_k − u_{k−1}`` (CasADi expressions; weights numeric or symbolic)."""
    e = ca.mtimes(C, dx)
    return ca.mtimes([e.T, Q, e]) + ca.mtimes([du.T, R, du]) + ca.mtimes([ddu.T, S, ddu])


def terminal_cost(dx: Any, P: Any) -> Any:
    """``‖x_N − x_s‖²_P``."""
    return ca.mtimes([dx.T, P, dx])


def horizon_cost(X: list[Any], U: list[Any], x_s: Any, u_s: Any, u_prev: Any,
                 C: Any, Q: Any, R: Any, S: Any, P: Any) -> Any:
    """The MPC objective for states ``X[0..N]`` and inputs ``U[0..N−1]`` (CasADi expressions)."""
    J = 0
    prev = u_prev
    for k in range(len(U)):
        J = J + stage_cost(X[k] - x_s, U[k] - u_s, U[k] - prev, C, Q, R, S)
        prev = U[k]
    return J + terminal_cost(X[len(U)] - x_s, P)


def condensed_qp(A: np.ndarray, B: np.ndarray, C: np.ndarray, N: int) -> ca.Function:
    """The objective of a linear model in deviation variables as a QP in ``δU`` (N·nu)::

        J = ½ δUᵀ H δU + (G_x δx_0 + G_u δu_{−1})ᵀ δU + const,   δx_{k+1} = A δx_k + B δu_k

    returned as a CasADi Function ``(Q, R, S, P) -> (H, G_x, G_u)`` — exact derivatives of
    :func:`horizon_cost`, so the QP is the same function nmpc minimises."""
    nx, nu = B.shape
    ny = C.shape[0]
    dz, dx0, dup = ca.SX.sym("dz", N * nu), ca.SX.sym("dx0", nx), ca.SX.sym("dup", nu)
    Q, R, S, P = ca.SX.sym("Q", ny, ny), ca.SX.sym("R", nu, nu), ca.SX.sym("S", nu, nu), ca.SX.sym("P", nx, nx)
    U = [dz[k * nu:(k + 1) * nu] for k in range(N)]
    X, xk = [dx0], dx0
    for k in range(N):
        xk = ca.mtimes(A, xk) + ca.mtimes(B, U[k])
        X.append(xk)
    J = horizon_cost(X, U, ca.DM.zeros(nx), ca.DM.zeros(nu), dup, C, Q, R, S, P)
    H, grad = ca.hessian(J, dz)
    grad0 = ca.substitute(grad, dz, ca.DM.zeros(N * nu))
    return ca.Function("condensed_qp", [Q, R, S, P], [H, ca.jacobian(grad0, dx0), ca.jacobian(grad0, dup)])


def qp_matrices(fun: ca.Function, Q: np.ndarray, R: np.ndarray, S: np.ndarray,
                P: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    H, Gx, Gu = (np.array(v, dtype=float) for v in fun(Q, R, S, P))
    return 0.5 * (H + H.T), Gx, Gu


def terminal_weight(A: np.ndarray, B: np.ndarray, C: np.ndarray, Q: np.ndarray, R: np.ndarray) -> np.ndarray:
    """P of the DARE for ``(A, B, CᵀQC, R)``: the unconstrained infinite-horizon cost-to-go."""
    P = scipy.linalg.solve_discrete_are(A, B, C.T @ Q @ C, R)
    return 0.5 * (P + P.T)


def robustly_stable(A: np.ndarray, B: np.ndarray, C: np.ndarray, H: np.ndarray, Gx: np.ndarray, Gu: np.ndarray,
                    Phi: np.ndarray, gains: np.ndarray) -> bool:
    """Is the unconstrained MPC with its offset-free estimator and target stable when the plant's
    input gain is multiplied by each factor ``k`` in ``gains``?

    Unconstrained, the MPC is the linear feedback ``δu_0 = −K_x δx_0 − K_u δu_{−1}`` (first block
    of ``H⁻¹[G_x, G_u]``), the target ``(x_s, u_s) = (T_x ŵ, T_u ŵ)`` (inverse of
    ``[[A − I, B], [C, 0]]``) and the estimator the recursion of
    :mod:`controllers.estimation` with filter ``Phi``; with the true plant ``x+ = A x + kBu`` the
    loop is linear in ``s_t = (x_t, x_{t−1}, u_{t−1}, D_{t−1})`` and must have spectral radius < 1.
    (A linear test, input saturation is not in it.  Checked with saturation on step responses
    that are not the evaluation scenario, gain factors 0.5 … 2.9: stable and offset-free on the
    paper machine and the column — on the column only thanks to the bounded-least-squares
    target of :class:`SteadyStateTarget`; with component-wise clipping a ×1.5 gain already
    limit-cycles.)"""
    nx, nu = B.shape
    K = np.linalg.solve(H, np.hstack([Gx, Gu]))[:nu]
    Kx, Ku = K[:, :nx], K[:, nx:]
    Jinv = np.linalg.inv(np.block([[A - np.eye(nx), B], [C, np.zeros((C.shape[0], nu))]]))
    Tx, Tu = -Jinv[:nx, :nx], -Jinv[nx:, :nx]
    Ix, Z = np.eye(nx), np.zeros
    # D_t = Phi D_{t-1} + e_t,  e_t = x_t − A x_{t−1} − B u_{t−1},  ŵ_t = (I − Phi) D_t
    Dm = np.hstack([Ix, -A, -B, Phi])
    Wm = (Ix - Phi) @ Dm
    Um = (Tu + Kx @ Tx + Ku @ Tu) @ Wm + np.hstack([-Kx, Z((nu, nx)), -Ku, Z((nu, nx))])
    for k in gains:
        M = np.vstack([np.hstack([A, Z((nx, nx)), Z((nx, nu)), Z((nx, nx))]) + k * B @ Um,
                       np.hstack([Ix, Z((nx, nx)), Z((nx, nu)), Z((nx, nx))]),
                       Um, Dm])
        if np.max(np.abs(np.linalg.eigvals(M))) >= 1.0 - 1e-9:
            return False
    return True


# --- design ----------------------------------------------------------------------------------

def operating_point(case: Any, op_setpoint: tuple[float, ...] | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(x_op, u_op, d_op)`` of the case's nominal plant: see ``MPCConfig.op_setpoint``."""
    plant: Plant = case.plant
    d_op = np.asarray(plant.d_nominal, dtype=float).reshape(plant.nd)
    if plant.nd == 0 and op_setpoint is None:
        # linear plants of this benchmark: the linearisation is exact anywhere; use the origin
        lm = plant.linearize(np.zeros(plant.nx), np.zeros(plant.nu), d_op)
        if np.allclose(lm.f_op, 0.0):
            return np.zeros(plant.nx), np.zeros(plant.nu), d_op
    r = np.asarray(plant.output(np.asarray(case.x0, dtype=float)) if op_setpoint is None else op_setpoint, dtype=float)
    guess = plant.linearize(np.asarray(case.x0, dtype=float), 0.5 * (plant.u_min + plant.u_max), d_op)
    target = SteadyStateTarget.nonlinear(plant, guess)
    x_op, u_op, ok = target.solve(r, d_op, np.zeros(plant.nx))
    if not ok:
        raise ValueError(f"no steady state of {plant.name} with output {r.tolist()} inside the input bounds")
    return x_op, u_op, d_op


def active_input_range(plant: Plant, model: LinearModel, iterations: int = 60,
                       margin: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """The part of the input range where the input acts on the plant at the operating point.

    An input whose Jacobian ``∂f/∂u_i`` is exactly zero at a bound has a dead zone there (the
    heating coil: the valve's water flow is clamped at zero for u below ≈ 153.6, SPEC §1.3); the
    edge of the dead zone is found by bisection between the bound and the operating input.  An NLP
    solver needs this: inside the dead zone the cost falls towards the edge (the input weight
    pulls u towards u_s) while the dynamics ignore u, so the optimum sits on the kink of
    ``max(0, ·)`` — a non-smooth point on which IPOPT and SQP do not converge.  Restricting the
    inputs to the active range removes nothing the plant could use (every input in the dead zone
    acts like its edge) and puts that optimum on a bound instead.  The bound is placed
    ``margin · u_span`` inside the live side, so that iterates on a (tolerance-relaxed) bound
    never fall into the dead zone."""
    lo, hi = np.array(plant.u_min, dtype=float), np.array(plant.u_max, dtype=float)

    def gain(i: int, v: float) -> float:
        u = model.u_op.copy()
        u[i] = v
        return float(np.max(np.abs(plant.linearize(model.x_op, u, model.d_op).B[:, i])))

    for i in range(plant.nu):
        for bound, out in ((plant.u_min[i], lo), (plant.u_max[i], hi)):
            if gain(i, bound) != 0.0 or gain(i, model.u_op[i]) == 0.0:
                continue
            dead, live = float(bound), float(model.u_op[i])
            for _ in range(iterations):
                mid = 0.5 * (dead + live)
                dead, live = (mid, live) if gain(i, mid) == 0.0 else (dead, mid)
            # a margin inside the live side: solvers relax bounds by their tolerance
            out[i] = live + margin * np.sign(live - bound) * (plant.u_max[i] - plant.u_min[i])
    return lo, hi


def design_mpc(case: Any, cfg: MPCConfig) -> MPCDesign:
    """Model, weights, terminal cost and estimator filter from the case's nominal plant (see the
    module docstring).

    With ``cfg.r_weight = None`` the input weight is the smallest (most aggressive) ``r_weight``
    for which the unconstrained loop — MPC, target and disturbance estimator together — stays
    stable for every input-gain factor in ``(0, gain_margin]`` (:func:`robustly_stable` on 60
    factors; bisection on log10 r_weight in [−6, 9] to 0.02 decades)."""
    plant: Plant = case.plant
    cfg.validate(plant)
    x_op, u_op, d_op = operating_point(case, cfg.op_setpoint)
    model = plant.linearize(x_op, u_op, d_op)
    A, B, C = model.A, model.B, model.C
    N = int(cfg.horizon)
    eps = np.asarray(case.eps, dtype=float).reshape(plant.ny)
    Q = cfg.q_weight * np.diag(1.0 / eps ** 2)
    G = C @ np.linalg.solve(np.eye(plant.nx) - A, B)          # steady-state gain
    R1 = G.T @ Q @ G
    S = cfg.rate_weight * R1
    Phi = A.copy() if cfg.estimator == "plant" else (1.0 - cfg.estimator_gain) * np.eye(plant.nx)
    qp = condensed_qp(A, B, C, N)
    gains = np.linspace(0.05, cfg.gain_margin, 60)

    def robust(log_r: float) -> bool:
        R = 10.0 ** log_r * R1
        H, Gx, Gu = qp_matrices(qp, Q, R, S, terminal_weight(A, B, C, Q, R))
        return robustly_stable(A, B, C, H, Gx, Gu, Phi, gains)

    if cfg.r_weight is None:
        lo, hi = -6.0, 9.0
        if not robust(hi):
            raise ValueError(f"{plant.name}: no r_weight ≤ 1e9 gives gain margin {cfg.gain_margin}")
        if robust(lo):
            hi = lo
        while hi - lo > 0.02:
            mid = 0.5 * (lo + hi)
            lo, hi = (lo, mid) if robust(mid) else (mid, hi)
        r_weight = float(10.0 ** hi)
    else:
        r_weight = float(cfg.r_weight)
    R = r_weight * R1
    P = terminal_weight(A, B, C, Q, R)
    return MPCDesign(N=N, model=model, Q=Q, R=R, S=S, P=P, Phi=Phi, r_weight=r_weight, qp=qp,
                     u_min=np.array(plant.u_min, dtype=float), u_max=np.array(plant.u_max, dtype=float),
                     du_max=None if cfg.du_max is None else np.asarray(cfg.du_max, dtype=float))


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

    def __call__(self, m: Measurement) -> np.ndarray:
        if self.all_outputs:
            x = np.empty(self.nx)
        else:
            x = np.array(m.x, dtype=float)
            if x.shape != (self.nx,):
                raise ValueError(f"measurement x must have shape ({self.nx},), got {x.shape}")
        x[self.out_idx] = m.y
        return x


# --- steady-state target ---------------------------------------------------------------------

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
        self.Wq = np.eye(nu) if Q is None else np.linalg.cholesky(np.asarray(Q, dtype=float)).T
        self._z0 = np.asarray(z0, dtype=float).copy()
        self.z = self._z0.copy()
        self.tol, self.max_iter = tol, max_iter
        self.iterations = 0
        self._lin: tuple[np.ndarray, ...] | None = None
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
        t._lin = (J_inv[:, :nx].copy(), J_inv[:, nx:].copy(), Ix_inv, B, Bd, c, C @ Ix_inv @ B)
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
            k = -(Bd @ d + c + w)
            z = Jx @ k + Jr @ r
            u = z[nx:]
            if (u >= self.u_min).all() and (u <= self.u_max).all():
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


class MPCController(Controller):
    """What lmpc and nmpc share around their solvers: configuration check against the plant and
    the counters ``stats()`` reports (solves, solve failures, unreachable steady-state targets)."""

    def __init__(self, case: Any, config: MPCConfig) -> None:
        super().__init__(case, config)
        self.config.validate(self.plant)
        self._solver: Any = None
        self._ny = self.plant.ny
        self._reset_counters()

    def _reset_counters(self) -> None:
        self._failures = self._solves = self._unreachable = 0

    def stats(self) -> dict[str, float]:
        return {"solves": float(self._solves), "solve_failures": float(self._failures),
                "unreachable_targets": float(self._unreachable)}
