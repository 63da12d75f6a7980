"""The MPC design shared by the linear (OSQP) and nonlinear (CasADi) MPC: weights, the cost
(written once), the condensed QP, the terminal weight, the robustness rule, the design operating
point and the active input range.  (Configuration: :mod:`controllers.mpc.config`; steady-state
target: :mod:`controllers.mpc.target`; disturbance estimate: :mod:`controllers.mpc.estimation`;
state read-out, fallback plan and the shared step: :mod:`controllers.mpc.controller`.)

Both controllers solve, every step, the same finite-horizon problem (SPEC §3)::

    min  Σ_{k=0}^{N−1} [ ‖C(x_k − x_s)‖²_Q + ‖u_k − u_s‖²_R + ‖u_k − u_{k−1}‖²_S ] + ‖x_N − x_s‖²_P
    s.t. x_0 = x̂,  x_{k+1} = F(x_k, u_k, d) + ŵ,  u_min ≤ u_k ≤ u_max,  (|u_k − u_{k−1}| ≤ Δu_max),
         u_{−1} = the input applied at the previous step

with ``x̂`` the measured state (:class:`controllers.mpc.controller.MeasuredState`), ``F`` the
prediction model (lmpc: the exact/linearised model; nmpc: the plant's own ``f``), ``d`` the
measured disturbance held constant over the horizon, ``ŵ`` the offset-free disturbance estimate of
:mod:`controllers.mpc.estimation`, and ``(x_s, u_s)`` the steady-state target
(:class:`SteadyStateTarget`): the model steady state, with ŵ, whose output is the setpoint.  The costs are written once, in :func:`stage_cost` and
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

from plants.base import Plant
from plants.linear import LinearModel, is_affine, static_gains

from .config import MPCConfig
from .target import SteadyStateTarget

__all__ = [
    "MPCDesign", "design_mpc", "design_point", "stage_cost", "terminal_cost", "horizon_cost", "condensed_qp",
    "qp_matrices", "terminal_weight", "robustly_stable", "active_input_range",
]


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
    :mod:`controllers.mpc.estimation` with filter ``Phi``; with the true plant ``x+ = A x + kBu``
    the loop is linear in ``s_t = (x_t, x_{t−1}, u_{t−1}, D_{t−1})`` and must have spectral
    radius < 1.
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

def design_point(case: Any, op_setpoint: tuple[float, ...] | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(x_op, u_op, d_op)`` of the case's nominal plant, the operating point of the MPC design
    (linearisation, weights, terminal cost, robustness rule): see ``MPCConfig.op_setpoint``.
    Without one: the steady state whose output is the start state's (the built-in cases start at
    steady state), else the one of the first setpoint; ``ValueError`` in one line if neither
    exists inside the input bounds."""
    plant: Plant = case.plant
    d_op = np.asarray(plant.d_nominal, dtype=float).reshape(plant.nd)
    if plant.nd == 0 and op_setpoint is None and is_affine(plant):
        # a linear plant: the linearisation is exact anywhere; use the origin when it is a steady state
        lm = plant.linearize(np.zeros(plant.nx), np.zeros(plant.nu), d_op)
        if np.allclose(lm.f_op, 0.0):
            return np.zeros(plant.nx), np.zeros(plant.nu), d_op
    guess = plant.linearize(np.asarray(case.x0, dtype=float), 0.5 * (plant.u_min + plant.u_max), d_op)
    target = SteadyStateTarget.nonlinear(plant, guess)
    if op_setpoint is not None:
        tries = [("op_setpoint", np.asarray(op_setpoint, dtype=float))]
    else:   # the start state's output (a steady start: the built-in cases), else the first setpoint
        tries = [("the start state's output", np.asarray(plant.output(np.asarray(case.x0, dtype=float)), dtype=float)),
                 ("the first setpoint", np.asarray(case.segments[0].setpoint, dtype=float))]
    for _, r in tries:
        x_op, u_op, ok = target.solve(r, d_op, np.zeros(plant.nx))
        if ok:
            return x_op, u_op, d_op
    what = " or ".join(f"{name} {np.round(r, 6).tolist()}" for name, r in tries)
    raise ValueError(f"no steady state of {plant.name} inside the input bounds with {what}; declare an operating "
                     "point: Case.controller_options = {'lmpc': {'op_setpoint': (...)}, 'nmpc': {...}}")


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
    x_op, u_op, d_op = design_point(case, cfg.op_setpoint)
    model = plant.linearize(x_op, u_op, d_op)
    A, B, C = model.A, model.B, model.C
    N = int(cfg.horizon)
    eps = np.asarray(case.eps, dtype=float).reshape(plant.ny)
    Q = cfg.q_weight * np.diag(1.0 / eps ** 2)
    G, _ = static_gains(model)                                # steady-state gain C (I − A)⁻¹ B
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
