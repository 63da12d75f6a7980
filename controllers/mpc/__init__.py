"""Model predictive control: linear MPC on OSQP (``lmpc``) and nonlinear MPC in CasADi (``nmpc``),
solving the same finite-horizon problem (SPEC §3).

Modules: ``config`` (:class:`MPCConfig` and the two solver configurations), ``design`` (weights,
the cost written once, the condensed QP, terminal weight, robustness rule, the design operating
point and the active input range; its docstring explains the cost and the weights), ``target``
(the steady-state target), ``estimation`` (the offset-free disturbance estimate), ``controller``
(:class:`MPCController`, everything the two controllers share: the verbs, the set-up around the
solver and the offset-free step), ``lmpc`` (the OSQP solve) and ``nmpc`` (the CasADi solve).
"""
from .config import ESTIMATORS, LinearMPCConfig, MPCConfig, NonlinearMPCConfig
from .controller import FallbackPlan, MeasuredState, MPCController, clip_into_bounds
from .design import (MPCDesign, active_input_range, condensed_qp, design_mpc, design_point, horizon_cost,
                     qp_matrices, robustly_stable, stage_cost, terminal_cost, terminal_weight)
from .estimation import DisturbanceEstimator
from .lmpc import LinearMPC
from .nmpc import NonlinearMPC
from .target import SteadyStateTarget

__all__ = [
    "LinearMPC", "NonlinearMPC", "MPCController", "MPCConfig", "LinearMPCConfig", "NonlinearMPCConfig",
    "ESTIMATORS", "MPCDesign", "design_mpc", "design_point", "stage_cost", "terminal_cost", "horizon_cost",
    "condensed_qp", "qp_matrices", "terminal_weight", "robustly_stable", "active_input_range",
    "SteadyStateTarget", "DisturbanceEstimator", "MeasuredState", "FallbackPlan", "clip_into_bounds",
]
