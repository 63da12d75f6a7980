"""HVAC heating coil (SPEC §1.3; paper eq. 25–27, case 3).

Underwood & Crawford (1991) coil as used by Anderson et al. (1997).  States ``T_wo`` (water
out) and ``T_ao`` (air out, the controlled output) in °C; input ``u`` the valve command in 12-bit
units, bounds [150, 800]; measured disturbances ``d = [f_a, T_wi, T_ai]`` (air flow kg/s, water
in °C, air in °C); dt = 1 s.  With ``T̄w = (T_wi + T_wo)/2`` and everything at t−1 unless
marked::

    f_w     = valve_gain · max(0, 0.008 + 0.00703·(−41.29 + 0.30932·u + c2·u² + 9.56e−8·u³))  # eq. 25
    T_wo[t] = T_wo + 0.64908·f_w·(T_wi − T_wo) + (0.02319 + 0.10357·f_w + 0.02806·f_a)·(T_ai − T̄w)  # eq. 26
    T_ao[t] = T_ao + 0.19739·f_a·(T_ai − T_ao) + (0.03184 + 0.15440·f_w + 0.04468·f_a)·(T̄w − T_ai)
              + 0.20569·(T_ai[t] − T_ai[t−1])                                                  # eq. 27

``c2 = −3.2681e−4`` (SPEC: the seed's −0.3681e−4 makes f_w grow without bound and T_ao exceed the
supply water; it is kept as the option ``quadratic="seed"``).  The last term needs the inlet air
temperature one step later: pass it as ``d_next`` (a predictor assuming constant disturbances
passes nothing, and the term vanishes).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from .base import Plant, as_array, fmax, vec
from .registry import register_plant

__all__ = ["HeatingCoil", "QUADRATIC_COEFFICIENTS"]

#: the two values of the quadratic valve coefficient of eq. 25
QUADRATIC_COEFFICIENTS = {"corrected": -3.2681e-4, "seed": -0.3681e-4}


@register_plant
@dataclass(frozen=True, repr=False)
class HeatingCoil(Plant):
    """Nonlinear SISO coil with three measured disturbances.

    Options: ``quadratic`` (``"corrected"`` default, or ``"seed"`` for the seed's literal value),
    ``valve_gain`` (1.0; multiplies the water flow, what :meth:`scaled_gain` changes)."""

    name: ClassVar[str] = "heating_coil"
    dt: ClassVar[float] = 1.0
    time_unit: ClassVar[str] = "s"
    state_names: ClassVar[tuple[str, ...]] = ("T_wo", "T_ao")
    state_units: ClassVar[tuple[str, ...]] = ("degC", "degC")
    input_names: ClassVar[tuple[str, ...]] = ("valve",)
    input_units: ClassVar[tuple[str, ...]] = ("12-bit",)
    output_names: ClassVar[tuple[str, ...]] = ("T_ao",)
    output_units: ClassVar[tuple[str, ...]] = ("degC",)
    disturbance_names: ClassVar[tuple[str, ...]] = ("f_a", "T_wi", "T_ai")
    disturbance_units: ClassVar[tuple[str, ...]] = ("kg/s", "degC", "degC")
    #: ``valve_gain`` scales the water flow of eq. 25, ``ua_gain`` the two heat-transfer
    #: coefficients of eqs. 26–27 (both 1: the published model; other values: the stress suite's
    #: model mismatch, ``plants.scenarios``)
    default_params: ClassVar[dict[str, float]] = {"c2": QUADRATIC_COEFFICIENTS["corrected"], "valve_gain": 1.0,
                                                  "ua_gain": 1.0}
    gain_params: ClassVar[tuple[str, ...]] = ("valve_gain",)
    time_params: ClassVar[tuple[str, ...]] = ("ua_gain",)

    u_min: ClassVar[np.ndarray] = as_array([150.0])
    u_max: ClassVar[np.ndarray] = as_array([800.0])
    y_min: ClassVar[np.ndarray] = as_array([0.0])
    y_max: ClassVar[np.ndarray] = as_array([100.0])
    #: nominal disturbances [f_a, T_wi, T_ai] and their random-walk ranges (SPEC §1.3)
    d_nominal: ClassVar[np.ndarray] = as_array([0.75, 77.0, 7.0])
    d_min: ClassVar[np.ndarray] = as_array([0.6, 73.0, 4.0])
    d_max: ClassVar[np.ndarray] = as_array([0.9, 81.0, 10.0])
    d_step_std: ClassVar[np.ndarray] = as_array([0.003, 0.05, 0.03])
    #: T_ao in [15, 50] °C: the training initial states (steady states for valve 170…300 over the disturbance range) and setpoints 30…35 °C
    operating_min: ClassVar[np.ndarray] = as_array([15.0])
    operating_max: ClassVar[np.ndarray] = as_array([50.0])
    x0: ClassVar[np.ndarray] = as_array([40.0, 25.0])

    @classmethod
    def from_options(cls, quadratic: str | None = None, **options: float) -> "HeatingCoil":
        if quadratic is not None:
            if quadratic not in QUADRATIC_COEFFICIENTS:
                raise ValueError(
                    f"heating_coil quadratic={quadratic!r} is unknown; allowed: {sorted(QUADRATIC_COEFFICIENTS)}")
            options["c2"] = QUADRATIC_COEFFICIENTS[quadratic]
        return cls(params=options)

    def _validate_params(self) -> None:
        for k in ("valve_gain", "ua_gain"):
            if self.params[k] <= 0:
                raise ValueError(f"heating_coil {k} must be > 0, got {self.params[k]}")

    def water_flow(self, u: Any) -> Any:
        """Eq. 25: water flow f_w [kg/s] for valve command u, clamped at 0 (the cubic dips below
        zero near u = 150)."""
        c2 = self.params["c2"]
        raw = 0.008 + 0.00703 * (-41.29 + 0.30932 * u + c2 * u * u + 9.56e-8 * u * u * u)
        return self.params["valve_gain"] * fmax(0.0, raw)

    def f(self, x: Any, u: Any, d: Any = None, d_next: Any = None) -> Any:
        d = self.d_nominal if d is None else d
        T_wo, T_ao = x[0], x[1]
        f_a, T_wi, T_ai = d[0], d[1], d[2]
        T_ai_next = T_ai if d_next is None else d_next[2]
        f_w = self.water_flow(u[0])                                                   # eq. 25
        T_wbar = 0.5 * (T_wi + T_wo)
        ua = self.params["ua_gain"]   # 1.0 · s is exactly s: the published model bit for bit
        T_wo_next = (T_wo + 0.64908 * f_w * (T_wi - T_wo)                             # eq. 26
                     + (ua * (0.02319 + 0.10357 * f_w + 0.02806 * f_a)) * (T_ai - T_wbar))
        T_ao_next = (T_ao + 0.19739 * f_a * (T_ai - T_ao)                             # eq. 27
                     + (ua * (0.03184 + 0.15440 * f_w + 0.04468 * f_a)) * (T_wbar - T_ai)
                     + 0.20569 * (T_ai_next - T_ai))
        return vec(T_wo_next, T_ao_next)

    def h(self, x: Any) -> Any:
        return vec(x[1])
