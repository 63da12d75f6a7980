"""Gymnasium environments, one per case (registered on ``import plants``)."""
from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from .cases import Case
from .registry import make_case
from .rewards import REWARDS, within_band

__all__ = ["ProcessControlEnv"]

class ProcessControlEnv(gym.Env):
    """Setpoint tracking on one of the paper's plants (Spielberg et al., §3–§4, §8.1).

    ## Observation space
    ``Box(float32)`` holding ``⟨y, y_sp⟩`` — the measured outputs then their setpoints, in the
    plant's units — followed, for the heating coil with ``include_disturbances=True``, by the
    measured disturbances ``[f_a kg/s, T_wi °C, T_ai °C]``.  Bounds: outputs and setpoints in the
    plant's reachable output range (``plant.y_min … plant.y_max``; paper machine [0, 12.5] %,
    distillation [−43.2, 43.9] × [−54.8, 54.1], coil [0, 100] °C); disturbances in their walk range.

    ## Action space
    ``Box(float32)`` in physical units: paper machine steam flow [0, 100] m³/h; distillation
    [L, V] ∈ [0, 50]² kmol/min; heating coil valve command [150, 800] (12-bit).  An action outside
    the bounds is clipped (paper §9.2) and reported in ``info["clipped"]`` with the raw value in
    ``info["u_raw"]``; a NaN/inf or wrongly shaped action raises ``ValueError``.

    ## Reward
    ``"linear"`` — eq. 17: ``c`` when every output is within ``ε`` of its setpoint after the step,
    else ``−Σ|y − y_sp|``.  ``"polar"`` — eq. 18: ``0`` when every output moved closer to its
    setpoint, else ``−1``.  Default: the case's (linear for siso/mimo/plant_change, polar for hvac);
    ``c`` default 1, ``ε`` the case's band (0.1 %, 0.05, 0.1 °C).

    ## Starting state
    ``mode="train"`` (default): a training episode of the case — setpoint drawn from the case's
    range (siso {0, 0.5, …, 10}; mimo feasible pairs with |y1 − y2| ≤ 0.5; hvac U[30, 35] °C),
    randomised initial output, and for the coil a fresh seeded disturbance walk.
    ``mode="eval"``: the case's fixed evaluation scenario (setpoint schedule, events, disturbances).

    ## Episode end
    Train: ``terminated`` once every output has stayed within ``ε`` for ``hold_steps`` (5)
    consecutive steps; ``truncated`` after ``max_steps`` (200) steps (paper §8.1).
    Eval: ``truncated`` at the end of the scenario; no early termination.
    """

    metadata = {"render_modes": []}

    def __init__(self, case: str | Case = "siso", *, mode: str = "train", reward: str | None = None,
                 c: float = 1.0, eps: float | list[float] | None = None, include_disturbances: bool = False,
                 max_steps: int | None = None, hold_steps: int | None = None, case_seed: int = 0) -> None:
        self.case = make_case(case, seed=case_seed) if isinstance(case, str) else case
        plant = self.case.plant
        if mode not in ("train", "eval"):
            raise ValueError(f"mode={mode!r} is unknown; allowed: ['eval', 'train']")
        reward = self.case.reward if reward is None else reward
        if reward not in REWARDS:
            raise ValueError(f"reward={reward!r} is unknown; allowed: {sorted(REWARDS)}")
        if not np.isfinite(c):
            raise ValueError(f"reward constant c must be finite, got {c!r}")
        self.mode, self.reward_name, self.c = mode, reward, float(c)
        self._reward = REWARDS[reward]
        self.eps = self.case.eps if eps is None else np.broadcast_to(np.asarray(eps, dtype=float), (plant.ny,)).copy()
        if np.any(~np.isfinite(self.eps)) or np.any(self.eps <= 0):
            raise ValueError(f"eps must be positive, got {eps!r}")
        if include_disturbances and plant.nd == 0:
            raise ValueError(f"include_disturbances=True but plant {plant.name!r} has no disturbances")
        self.include_d = include_disturbances
        self.max_steps = int(self.case.episode_steps if max_steps is None else max_steps)
        self.hold_steps = int(self.case.hold_steps if hold_steps is None else hold_steps)
        if self.max_steps < 1 or self.hold_steps < 1:
            raise ValueError(f"max_steps and hold_steps must be ≥ 1, got {self.max_steps}, {self.hold_steps}")

        lo = np.concatenate([plant.y_min, plant.y_min])
        hi = np.concatenate([plant.y_max, plant.y_max])
        if self.include_d:
            lo = np.concatenate([lo, plant.d_min])  # type: ignore[attr-defined]
            hi = np.concatenate([hi, plant.d_max])  # type: ignore[attr-defined]
        self.observation_space = spaces.Box(lo.astype(np.float32), hi.astype(np.float32), dtype=np.float32)
        self.action_space = spaces.Box(plant.u_min.astype(np.float32), plant.u_max.astype(np.float32), dtype=np.float32)
        self._x = np.array(plant.x0, dtype=float)

    # --- gymnasium API ---
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        case = self.case
        self._t, self._in_band, self._ended = 0, 0, False
        if self.mode == "eval":
            self._x = np.array(case.x0, dtype=float)
            self._sp = case.setpoints
            self._d = case.d
            self._horizon = case.n_steps
            self._plants = case.plants_by_step()
        else:
            ep = case.sample_training_episode(self.np_random, steps=self.max_steps)
            self._x, self._d = ep.x0.copy(), ep.d
            self._sp = np.broadcast_to(ep.setpoint, (self.max_steps, case.plant.ny))
            self._horizon = self.max_steps
            self._plants = [(0, case.plant)]
        self._plant = self._plants[0][1]
        return self._obs(), self._info()

    def step(self, action):
        if not hasattr(self, "_plant"):
            raise ValueError("step() before reset(): call env.reset() first")
        if self._t >= self._horizon or self._ended:
            raise ValueError(f"step() after the episode ended (t = {self._t}): call env.reset() first")
        u_raw, u, clipped = self._plant.check_action(action)
        t = self._t
        y = self._plant.output(self._x)
        y_sp = self._sp[t]
        self._x = self._plant.step(self._x, u, self._d[t], self._d[t + 1])
        self._t = t + 1
        for start, plant in self._plants:  # plant change events (eval mode)
            if start == self._t:
                self._plant = plant
        y_next = self._plant.output(self._x)
        reward = self._reward(y, y_next, y_sp, self.eps, self.c)
        self._in_band = self._in_band + 1 if within_band(y_next, y_sp, self.eps) else 0
        terminated = self.mode == "train" and self._in_band >= self.hold_steps
        truncated = not terminated and self._t >= self._horizon
        self._ended = terminated or truncated
        info = self._info()
        info.update(u_raw=u_raw, u_applied=u, clipped=clipped)
        if self._t >= self._horizon:
            obs = self._obs(sp_index=t)
        else:
            obs = self._obs()
        return obs, float(reward), bool(terminated), bool(truncated), info

    # --- helpers ---
    def _obs(self, sp_index: int | None = None) -> np.ndarray:
        i = self._t if sp_index is None else sp_index
        parts = [self._plant.output(self._x), self._sp[i]]
        if self.include_d:
            parts.append(self._d[self._t])
        return np.concatenate(parts).astype(np.float32)

    def _info(self) -> dict[str, Any]:
        return {"t": self._t, "x": self._x.copy(), "d": self._d[self._t].copy() if self._d.shape[1] else self._d[0]}
