"""Configuration of the MPC family: :class:`MPCConfig` (what ``lmpc`` and ``nmpc`` share) and the
two solver-specific subclasses :class:`LinearMPCConfig` (OSQP) and :class:`NonlinearMPCConfig`
(CasADi ``nlpsol``)."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from plants.base import Plant

__all__ = ["ESTIMATORS", "MPCConfig", "LinearMPCConfig", "NonlinearMPCConfig"]

ESTIMATORS = ("plant", "first_order")


def _whole(v: Any, lowest: int) -> bool:
    """``v`` is an integer (not a bool) ≥ ``lowest``."""
    return not isinstance(v, bool) and isinstance(v, (int, np.integer)) and v >= lowest


@dataclass
class MPCConfig:
    """Configuration shared by ``lmpc`` and ``nmpc`` (the defaults are the documented design).

    horizon         N, prediction and control horizon in steps (20: ≥ 3 time constants of the paper
                    machine (τ ≈ 2 s) and of the heating coil (τ ≈ 7–14 s); for the distillation
                    column (τ = 75 min) the terminal cost P carries the tail, so N need not cover it)
    q_weight        multiplies Q = diag(1/ε²): an error of one tracking band costs q_weight per step
    r_weight        multiplies R = GᵀQG on ``u − u_s``.  None (default) = the robustness rule of
                    :func:`controllers.mpc.design.design_mpc` (the most aggressive weight whose loop
                    tolerates an input-gain error up to ``gain_margin``); a number overrides it
    rate_weight     multiplies S = GᵀQG on ``u_k − u_{k−1}`` (0: R alone sets the aggressiveness;
                    the robustness rule accounts for S when it is set)
    gain_margin     required upper gain margin of the unconstrained loop, estimator included (3.0,
                    ≈ 9.5 dB: above the usual minimum GM > 2 (Skogestad & Postlethwaite 2005,
                    §2.4.3) and about what SIMC-tuned PI loops have)
    du_max          optional hard rate bound per input [input units per step]; None = no bound
    estimator       the disturbance filter Φ of :mod:`controllers.mpc.estimation`: "plant" (Φ = A,
                    the DMC/IMC output-disturbance estimate; no tuning parameter) or "first_order"
                    (Φ = (1 − α)·I)
    estimator_gain  α for ``estimator="first_order"`` (0.3); unused otherwise
    op_setpoint     where a nonlinear plant is linearised (lmpc model; weights, terminal cost and
                    robustness rule of both): None = the steady state at nominal d whose output is
                    the initial state's (x0 is one for the built-in cases: for hvac u = 200, SPEC
                    §2), or — a case that does not start at steady state — the first setpoint's;
                    else the steady state at nominal d whose output is this setpoint (a case
                    declares it in ``Case.controller_options``).  Linear plants: exact anywhere
                    (the origin is used)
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
        if not _whole(self.horizon, 1):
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


@dataclass
class LinearMPCConfig(MPCConfig):
    """:class:`MPCConfig` plus the OSQP settings (OSQP 1.x names).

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
        if not _whole(self.max_iter, 1):
            raise ValueError(f"lmpc max_iter must be an integer ≥ 1, got {self.max_iter!r}")
        if not _whole(self.check_termination, 0):
            raise ValueError("lmpc check_termination must be an integer ≥ 0 (0: never), "
                             f"got {self.check_termination!r}")


@dataclass
class NonlinearMPCConfig(MPCConfig):
    """:class:`MPCConfig` plus the NLP solver settings.

    solver          "sqpmethod" (CasADi's SQP with ``qpsol``, default) or "ipopt" (interior point).
                    Both reach the same closed loop (IAE within 1e-7 relative on every case); the
                    warm-started SQP needs 1–2 QP solves per step and ≈ 1/3 of IPOPT's time
                    (``bench perf`` prints both; paper/decisions.md "NMPC solver")
    fallback_solver tried on the same problem, from the same warm start, when ``solver`` fails
                    ("ipopt" by default; None: no second try).  Its use is counted in
                    ``stats()["fallback_solves"]``; a step both fail is a counted solve failure
    qpsol           QP solver of sqpmethod: "qrqp" (CasADi's active-set, default) or "qpoases".  OSQP
                    is not offered: as sqpmethod's QP solver it did not converge on most steps
                    (hvac: 93 failed solves, IAE 414 against 24.9 with qrqp or IPOPT)
    tol             convergence tolerance (IPOPT ``tol``; sqpmethod ``tol_pr`` and ``tol_du``).
                    1e-8: IPOPT's default, and tight enough for lmpc/nmpc agreement on the
                    ill-conditioned column
    max_iter        iteration limit per step (IPOPT 100; an unconverged step is a counted failure)
    mu_init         IPOPT's initial barrier parameter on a warm start (1e-4: the previous solution is
                    close, so the default 0.1 would throw away most of the warm start)
    solver_options  extra options passed to ``nlpsol`` verbatim (e.g. {"ipopt.linear_solver": "ma27"})
    """

    solver: str = "sqpmethod"
    fallback_solver: str | None = "ipopt"
    qpsol: str = "qrqp"
    tol: float = 1e-8
    max_iter: int = 100
    mu_init: float = 1e-4
    solver_options: dict[str, Any] = field(default_factory=dict)

    def validate(self, plant: Any) -> None:
        super().validate(plant)
        if self.solver not in ("ipopt", "sqpmethod"):
            raise ValueError(f"nmpc solver must be 'ipopt' or 'sqpmethod', got {self.solver!r}")
        if self.fallback_solver not in (None, "ipopt", "sqpmethod"):
            raise ValueError(f"nmpc fallback_solver must be None, 'ipopt' or 'sqpmethod', got {self.fallback_solver!r}")
        if self.qpsol not in ("qrqp", "qpoases"):
            raise ValueError(f"nmpc qpsol must be 'qrqp' or 'qpoases', got {self.qpsol!r}"
                             + (" (OSQP does not converge inside sqpmethod here)" if self.qpsol == "osqp" else ""))
        if not 0 < self.tol < 1:
            raise ValueError(f"nmpc tol must lie in (0, 1), got {self.tol!r}")
        if not _whole(self.max_iter, 0):
            raise ValueError(f"nmpc max_iter must be an integer ≥ 0, got {self.max_iter!r}")
        if not 0 < self.mu_init < 1:
            raise ValueError(f"nmpc mu_init must lie in (0, 1), got {self.mu_init!r}")
