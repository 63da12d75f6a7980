"""Residual RL on top of the tuned PID: the action is the PID's plus a bounded learned correction.

The PID is the benchmark's own ``pid`` row (``controllers.registry.TUNED_PID``, tuned by its
documented procedure on the training case); the agent sees ``⟨y, y_sp[, d], a_pid⟩`` — the environment's
observation and the PID's action in normalised units — and chooses ``a ∈ [−1, 1]``; the plant gets

    u = u_pid + residual · u_half · a          (clipped to the bounds, as every action is)

with ``u_half`` half the input span and ``residual`` the correction's bound as a fraction of it
(``SB3Config.residual``).  The PID keeps its integrator, so a constant correction is integrated
away: the closed loop stays offset-free wherever the PID's is, and the learner can only reshape
transients within the bound.  One object, :class:`ResidualPID`, holds the PID and the map, and
serves both training (:class:`ResidualPIDEnv`, a gymnasium wrapper any SB3 algorithm trains on)
and deployment (``SB3Controller`` with ``residual``), so the two cannot drift apart.
"""
from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from ..base import Measurement

__all__ = ["ResidualPID", "ResidualPIDEnv"]


class ResidualPID:
    """The tuned PID of ``case`` and the residual map (module docstring)."""

    def __init__(self, case: Any, residual: float) -> None:
        from plants.env import action_map

        from .. import make_controller
        from ..registry import TUNED_PID
        if not 0.0 < residual <= 1.0:
            raise ValueError(f"residual must lie in (0, 1] (a fraction of the half input span), got {residual!r}")
        self.residual = float(residual)
        self.pid = make_controller(TUNED_PID, case)   # by registry name: no family imports another
        self.pid.prepare()
        self.u_mid, self.u_half = action_map(case.plant)
        self.nu = case.plant.nu

    def reset(self) -> None:
        self.pid.reset()

    def pid_action(self, m: Measurement) -> np.ndarray:
        """The PID's next action (advances its state: call once per step)."""
        return np.asarray(self.pid.act(m), dtype=float)

    def normalised(self, u: np.ndarray) -> np.ndarray:
        """``u`` in the [−1, 1] units of ``normalize_actions`` (what the agent observes)."""
        return np.clip((u - self.u_mid) / self.u_half, -1.0, 1.0)

    def combine(self, u_pid: np.ndarray, a: np.ndarray) -> np.ndarray:
        """The plant input for the PID's ``u_pid`` and the agent's correction ``a ∈ [−1, 1]``."""
        return u_pid + self.residual * self.u_half * np.clip(np.asarray(a, dtype=float), -1.0, 1.0)


class ResidualPIDEnv(gym.Wrapper):
    """A :class:`plants.ProcessControlEnv` (physical-unit actions) whose agent acts through
    :class:`ResidualPID`: action ``a ∈ [−1, 1]^nu``, observation the environment's with the PID's
    normalised action appended."""

    def __init__(self, env: Any, law: ResidualPID) -> None:
        super().__init__(env)
        base = env.unwrapped
        if base.normalize_actions:
            raise ValueError("ResidualPIDEnv wraps an environment with physical-unit actions (normalize_actions=False)")
        self.law = law
        nu = base.case.plant.nu
        low = np.concatenate([env.observation_space.low, -np.ones(nu)]).astype(np.float32)
        high = np.concatenate([env.observation_space.high, np.ones(nu)]).astype(np.float32)
        self.observation_space = spaces.Box(low, high, dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(nu,), dtype=np.float32)
        self._u_pid = np.zeros(nu)

    def _measure(self, obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        base = self.env.unwrapped
        ny = base.case.plant.ny
        m = Measurement(int(info["t"]), np.asarray(obs[:ny], dtype=float), np.asarray(obs[ny:2 * ny], dtype=float),
                        np.asarray(info["d"], dtype=float), np.asarray(info["x"], dtype=float))
        self._u_pid = self.law.pid_action(m)
        return np.concatenate([obs, self.law.normalised(self._u_pid)]).astype(np.float32)

    def reset(self, **kwargs: Any):
        obs, info = self.env.reset(**kwargs)
        self.law.reset()
        return self._measure(obs, info), info

    def step(self, action: Any):
        u = self.law.combine(self._u_pid, action)
        obs, reward, terminated, truncated, info = self.env.step(u)
        return self._measure(obs, info), reward, terminated, truncated, info
