"""Ornstein–Uhlenbeck exploration noise (§4, Alg. 1 lines 4 and 8; Lillicrap et al. 2016)."""
from __future__ import annotations

import numpy as np

__all__ = ["OUNoise"]


class OUNoise:
    """``x ← x + θ(μ − x)·dt + σ·√dt·N(0, 1)`` per step (dt = 1 step, μ = 0), reset to μ at the
    start of every episode (Alg. 1 line 4).

    Units: normalised action units, where the input range ``[u_min, u_max]`` maps to ``[−1, 1]``;
    so Table 1's exploration noise σ = 0.2 is ``0.2·(u_max − u_min)/2`` in physical units (e.g.
    10 m³/h of steam), the scaling of Lillicrap et al.'s ±1 action spaces.  The stationary
    standard deviation is ``σ/√(2θ − θ²)`` ≈ 0.38 for θ = 0.15, σ = 0.2."""

    def __init__(self, size: int, theta: float, sigma: float, rng: np.random.Generator) -> None:
        self.size, self.theta, self.sigma, self.rng = int(size), float(theta), float(sigma), rng
        self.x = np.zeros(self.size)

    def reset(self) -> None:
        self.x = np.zeros(self.size)

    def sample(self) -> np.ndarray:
        self.x = self.x - self.theta * self.x + self.sigma * self.rng.standard_normal(self.size)
        return self.x
