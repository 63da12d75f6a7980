"""A minimal controller for bench tests that must not depend on the real controllers' run time:
a discrete PI with fixed gains per plant (not a benchmark entrant)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from controllers.base import Controller, Measurement


@dataclass
class FakeConfig:
    kp: float = 0.0
    ki: float = 0.0
    seed: int = 0
    profile: str = "quick"
    variant: str = "online"


class FakePI(Controller):
    name = "fake"
    config_class = FakeConfig

    def prepare(self, progress: bool = False) -> dict:
        return {"tuning_s": 0.001, "learning_curve": [{"return": -float(i)} for i in range(5, 0, -1)]}

    def reset(self) -> None:
        self.i = np.zeros(self.plant.nu)

    def act(self, m: Measurement) -> np.ndarray:
        e = m.y_sp - m.y
        if self.plant.name == "distillation":
            e = np.linalg.solve(self.plant.K, e)
        g = {"paper_machine": (4.0, 2.0), "distillation": (0.5, 0.05), "heating_coil": (5.0, 2.0)}[self.plant.name]
        self.i = self.i + g[1] * e
        return self.i + g[0] * e + (200.0 if self.plant.name == "heating_coil" else 0.0)


class FakeFixedPI(FakePI):
    """The same law, declared deterministic (stands in for the classical controllers)."""

    deterministic = True
