"""High-purity distillation column, LV configuration (SPEC §1.2; paper eq. 24, case 2).

Skogestad, Morari & Doyle (1988), deviation variables, time in minutes::

    y(s) = 1/(75 s + 1) · K · u(s),   K = [[0.878, −0.864], [1.0819, −1.0958]]

``y1`` distillate composition, ``y2`` bottom composition; ``u1`` reflux ``L`` and ``u2`` boil-up
``V`` (the seed swaps the labels; the source model's first column is reflux).  Exact zero-order
hold with dt = 1 min::

    y[t+1] = a·y[t] + (1 − a)·K·u[t],   a = exp(−dt/τ)
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from .base import Plant, as_array, vec
from .registry import register_plant

__all__ = ["Distillation"]


@register_plant
@dataclass(frozen=True, repr=False)
class Distillation(Plant):
    """2×2 ill-conditioned plant. Options: ``tau`` [min] (75), the gains ``k11 … k22``."""

    name: ClassVar[str] = "distillation"
    dt: ClassVar[float] = 1.0
    time_unit: ClassVar[str] = "min"
    state_names: ClassVar[tuple[str, ...]] = ("y_D", "x_B")
    state_units: ClassVar[tuple[str, ...]] = ("-", "-")
    input_names: ClassVar[tuple[str, ...]] = ("L", "V")
    input_units: ClassVar[tuple[str, ...]] = ("kmol/min", "kmol/min")
    output_names: ClassVar[tuple[str, ...]] = ("y_D", "x_B")
    output_units: ClassVar[tuple[str, ...]] = ("-", "-")
    disturbance_names: ClassVar[tuple[str, ...]] = ()
    disturbance_units: ClassVar[tuple[str, ...]] = ()
    default_params: ClassVar[dict[str, float]] = {
        "tau": 75.0, "k11": 0.878, "k12": -0.864, "k21": 1.0819, "k22": -1.0958,
    }
    gain_params: ClassVar[tuple[str, ...]] = ("k11", "k12", "k21", "k22")
    time_params: ClassVar[tuple[str, ...]] = ("tau",)

    u_min: ClassVar[np.ndarray] = as_array([0.0, 0.0])
    u_max: ClassVar[np.ndarray] = as_array([50.0, 50.0])
    #: outputs in [0, 5]² (SPEC §1.2; the training setpoints' range)
    operating_min: ClassVar[np.ndarray] = as_array([0.0, 0.0])
    operating_max: ClassVar[np.ndarray] = as_array([5.0, 5.0])
    x0: ClassVar[np.ndarray] = as_array([0.0, 0.0])
    d_nominal: ClassVar[np.ndarray] = as_array([])

    def _validate_params(self) -> None:
        if self.params["tau"] <= 0:
            raise ValueError(f"distillation tau must be > 0 min, got {self.params['tau']}")

    @property
    def K(self) -> np.ndarray:
        p = self.params
        return np.array([[p["k11"], p["k12"]], [p["k21"], p["k22"]]])

    @property
    def a(self) -> float:
        return math.exp(-self.dt / self.params["tau"])

    def _ss_box(self) -> tuple[np.ndarray, np.ndarray]:
        corners = np.array([[l, v] for l in (self.u_min[0], self.u_max[0]) for v in (self.u_min[1], self.u_max[1])])
        ys = corners @ self.K.T
        return ys.min(axis=0), ys.max(axis=0)

    @property
    def y_min(self) -> np.ndarray:  # type: ignore[override]
        return as_array(np.minimum(0.0, self._ss_box()[0]))

    @property
    def y_max(self) -> np.ndarray:  # type: ignore[override]
        return as_array(np.maximum(5.0, self._ss_box()[1]))

    def steady_input(self, y_sp: np.ndarray) -> np.ndarray:
        """Input holding ``y_sp`` at steady state (``K⁻¹ y_sp``); feasible iff inside the bounds."""
        return np.linalg.solve(self.K, np.asarray(y_sp, dtype=float))

    def is_feasible(self, y_sp: np.ndarray) -> bool:
        u = self.steady_input(y_sp)
        return bool(np.all(u >= self.u_min) and np.all(u <= self.u_max))

    def f(self, x: Any, u: Any, d: Any = None, d_next: Any = None) -> Any:
        p, a = self.params, self.a
        b = 1.0 - a  # exact ZOH of 1/(τs+1)
        return vec(a * x[0] + b * (p["k11"] * u[0] + p["k12"] * u[1]),   # SPEC §1.2, paper eq. 24
                   a * x[1] + b * (p["k21"] * u[0] + p["k22"] * u[1]))

    def h(self, x: Any) -> Any:
        return vec(x[0], x[1])
