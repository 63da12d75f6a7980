"""The README's example of a user's own controller: a fixed-gain proportional controller.

    python -m bench run --controller tests.example_controller:PController --case siso --profile quick
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from controllers.base import Controller, Measurement


@dataclass(frozen=True)
class PConfig:
    gain: float = 1.0  # fraction of the input span per unit of error, same for every input


class PController(Controller):
    """u = u_mid + gain·(u_max − u_min)·(y_sp − y), per input paired with the output of the same index."""

    name = "p_example"
    config_class = PConfig
    deterministic = True
    color = "tab:cyan"

    def act(self, m: Measurement) -> np.ndarray:
        p = self.plant
        e = (m.y_sp - m.y)[: p.nu]
        return 0.5 * (p.u_min + p.u_max) + self.config.gain * (p.u_max - p.u_min) * e
