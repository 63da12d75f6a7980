"""A toy plant and case, registered the way the README's "Adding a plant" says (the test of that
promise in test_registry.py): a first-order tank level, y[t+1] = a·y[t] + b·u[t]."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

import plants
from plants.base import Plant, as_array, vec
from plants.cases import Case, segments_from


@dataclass(frozen=True, repr=False)
class ToyTank(Plant):
    name: ClassVar[str] = "toy_tank"
    state_names: ClassVar[tuple[str, ...]] = ("level",)
    state_units: ClassVar[tuple[str, ...]] = ("m",)
    input_names: ClassVar[tuple[str, ...]] = ("inflow",)
    input_units: ClassVar[tuple[str, ...]] = ("m3/s",)
    output_names: ClassVar[tuple[str, ...]] = ("level",)
    output_units: ClassVar[tuple[str, ...]] = ("m",)
    default_params: ClassVar[dict[str, float]] = {"a": 0.9, "b": 0.02}
    gain_params: ClassVar[tuple[str, ...]] = ("b",)
    u_min: ClassVar[np.ndarray] = as_array([0.0])
    u_max: ClassVar[np.ndarray] = as_array([10.0])
    y_min: ClassVar[np.ndarray] = as_array([0.0])
    y_max: ClassVar[np.ndarray] = as_array([2.0])
    x0: ClassVar[np.ndarray] = as_array([0.0])
    d_nominal: ClassVar[np.ndarray] = as_array([])

    def f(self, x: Any, u: Any, d: Any = None, d_next: Any = None) -> Any:
        return vec(self.params["a"] * x[0] + self.params["b"] * u[0])

    def h(self, x: Any) -> Any:
        return vec(x[0])


def build_toy_case(seed: int) -> Case:
    return Case(name="toy", plant=ToyTank(), eps=np.array([0.02]), x0=np.array([0.0]),
                segments=segments_from([[0.5], [1.5]], 60), d=np.zeros((121, 0)), seed=seed,
                _sample_setpoint=lambda rng: np.array([rng.uniform(0.2, 1.8)]),
                _sample_x0=lambda rng, sp: np.array([rng.uniform(0.0, 2.0)]),
                description="toy tank, level 0.5 → 1.5 m, 60 s each")


def register() -> None:
    plants.register_plant(ToyTank)                                                  # edit 1 (plant)
    plants.register_case("toy", build_toy_case, env_id="ProcessControl/ToyTank-v0")  # edit 2 (case, env)


def unregister() -> None:
    plants.unregister_case("toy")
    plants.PLANTS.pop("toy_tank", None)
