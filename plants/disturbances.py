"""Seeded bounded random walks for measured disturbances (SPEC §1.3)."""
from __future__ import annotations

import numpy as np

__all__ = ["reflected_random_walk"]


def reflect(values: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Reflect values at the bounds (mirror image, repeated for large excursions)."""
    span = hi - lo
    y = np.mod(values - lo, 2.0 * span)
    return lo + np.where(y > span, 2.0 * span - y, y)


def reflected_random_walk(start: np.ndarray, lo: np.ndarray, hi: np.ndarray, step_std: np.ndarray,
                          n_steps: int, rng: np.random.Generator) -> np.ndarray:
    """``n_steps + 1`` samples (row 0 = ``start``) of a Gaussian random walk reflected at
    ``[lo, hi]``; each step adds ``N(0, step_std²)`` per channel."""
    start, lo, hi, std = (np.asarray(a, dtype=float) for a in (start, lo, hi, step_std))
    if np.any(start < lo) or np.any(start > hi):
        raise ValueError(f"random walk start {start.tolist()} outside [{lo.tolist()}, {hi.tolist()}]")
    out = np.empty((n_steps + 1, start.size))
    out[0] = start
    incr = rng.normal(0.0, 1.0, size=(n_steps, start.size)) * std
    for t in range(n_steps):
        out[t + 1] = reflect(out[t] + incr[t], lo, hi)
    return out
