"""The paper's reward hypotheses (§3.3).  One place for both equations."""
from __future__ import annotations

import numpy as np

__all__ = ["linear_reward", "polar_reward", "REWARDS", "within_band"]


def within_band(y: np.ndarray, y_sp: np.ndarray, eps: np.ndarray) -> bool:
    """All outputs within ε of their setpoints."""
    return bool(np.all(np.abs(np.asarray(y) - np.asarray(y_sp)) <= eps))


def linear_reward(y: np.ndarray, y_next: np.ndarray, y_sp: np.ndarray, eps: np.ndarray, c: float) -> float:
    """Eq. 17: ``c`` if every output of the next state is within ε of its setpoint, else
    ``−Σ_i |y_i − y_sp,i|``."""
    e = np.abs(np.asarray(y_next) - np.asarray(y_sp))
    return float(c) if bool(np.all(e <= eps)) else -float(np.sum(e))


def polar_reward(y: np.ndarray, y_next: np.ndarray, y_sp: np.ndarray, eps: np.ndarray, c: float) -> float:
    """Eq. 18 (discrete polar): ``0`` if every output moved closer to its setpoint
    (``|y_t − y_sp| > |y_{t+1} − y_sp|`` for all i), else ``−1``.  (``eps`` and ``c`` are unused;
    kept for one signature.)"""
    closer = np.abs(np.asarray(y) - y_sp) > np.abs(np.asarray(y_next) - y_sp)
    return 0.0 if bool(np.all(closer)) else -1.0


REWARDS = {"linear": linear_reward, "polar": polar_reward}
