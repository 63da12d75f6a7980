"""Paper machine (SPEC §1.1; paper eq. 22–23, cases 1 and 4).

Moisture content ``y`` [%] of the sheet, controlled by steam flow ``u`` [m³/h]::

    y[t] = pole·y[t−1] + gain·u[t−1]        G(z) = 0.05 z⁻¹ / (1 − 0.6 z⁻¹),  dt = 1 s

The seed prints ``G(s) = 0.05 s/(1 − 0.6 s)`` — a typesetting error (zero DC gain, unstable pole);
the journal version gives the discrete form above, DC gain 0.05/(1−0.6) = 0.125.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from .base import Plant, as_array, vec
from .registry import register_plant

__all__ = ["PaperMachine"]


@register_plant
@dataclass(frozen=True, repr=False)
class PaperMachine(Plant):
    """SISO first-order plant. Options: ``gain`` (0.05; case 4 doubles it), ``pole`` (0.6)."""

    name: ClassVar[str] = "paper_machine"
    dt: ClassVar[float] = 1.0
    time_unit: ClassVar[str] = "s"
    state_names: ClassVar[tuple[str, ...]] = ("moisture",)
    state_units: ClassVar[tuple[str, ...]] = ("%",)
    input_names: ClassVar[tuple[str, ...]] = ("steam_flow",)
    input_units: ClassVar[tuple[str, ...]] = ("m3/h",)
    output_names: ClassVar[tuple[str, ...]] = ("moisture",)
    output_units: ClassVar[tuple[str, ...]] = ("%",)
    disturbance_names: ClassVar[tuple[str, ...]] = ()
    disturbance_units: ClassVar[tuple[str, ...]] = ()
    default_params: ClassVar[dict[str, float]] = {"gain": 0.05, "pole": 0.6}
    gain_params: ClassVar[tuple[str, ...]] = ("gain",)
    time_params: ClassVar[tuple[str, ...]] = ("pole",)

    u_min: ClassVar[np.ndarray] = as_array([0.0])
    u_max: ClassVar[np.ndarray] = as_array([100.0])
    #: outputs live in [0, 10] % (SPEC §1.1; setpoints {0, …, 10})
    operating_min: ClassVar[np.ndarray] = as_array([0.0])
    operating_max: ClassVar[np.ndarray] = as_array([10.0])
    x0: ClassVar[np.ndarray] = as_array([0.0])
    d_nominal: ClassVar[np.ndarray] = as_array([])

    def _validate_params(self) -> None:
        if not 0.0 <= self.params["pole"] < 1.0:
            raise ValueError(f"paper_machine pole must lie in [0, 1) (stable), got {self.params['pole']}")
        if self.params["gain"] <= 0:
            raise ValueError(f"paper_machine gain must be > 0, got {self.params['gain']}")

    @property
    def dc_gain(self) -> float:
        return self.params["gain"] / (1.0 - self.params["pole"])

    @property
    def y_min(self) -> np.ndarray:  # type: ignore[override]
        return as_array([0.0])

    @property
    def y_max(self) -> np.ndarray:  # type: ignore[override]
        # outputs live in [0, 10]; transients can reach the DC gain times the largest input
        return as_array([max(10.0, self.dc_gain * float(self.u_max[0]))])

    def f(self, x: Any, u: Any, d: Any = None, d_next: Any = None) -> Any:
        p = self.params
        return vec(p["pole"] * x[0] + p["gain"] * u[0])  # SPEC §1.1, paper eq. 22

    def h(self, x: Any) -> Any:
        return vec(x[0])
