"""Laws between a learning agent and the plant: what the agent observes besides ``⟨y, y_sp[, d]⟩``
and how its action ``a ∈ [−1, 1]^k`` becomes the plant's input.  Shared by the learner families, so
that the DRL formulations aimed at offset-free control are written once:

* :class:`ResidualPID` — residual RL on the tuned PID: the agent sees the PID's normalised action
  and adds a bounded correction to it (``u = u_pid + residual·u_half·a``).  The PID keeps its
  integrator, so a constant correction is integrated away: the loop is offset-free wherever the
  PID's is, and the learner reshapes transients within the bound.
* :class:`IntegralObservation` — the agent sets the input itself (``u = u_mid + u_half·a``) and
  also observes the error integral and its last input change (below).  Integral action is then
  *available* to the policy, not built in: a memoryless policy of ``⟨y, y_sp, z⟩`` is offset-free
  only if it learned to move its input while ``z`` moves.
* :class:`PIDGains` — RL that tunes the PID (Lawrence, Forbes, Loewen, Gopaluni et al., Control
  Eng. Practice 2022): the agent's ``2·nu`` actions are multipliers on the tuned PID's
  proportional and integral gains within a verified stable range
  (:mod:`controllers.pid.schedule`), scheduled on what it observes; the PID computes the input.
  Offset-free wherever the scheduled loop is stable.

The PID in both PID laws is the benchmark's own ``pid`` row (``controllers.registry.TUNED_PID``,
tuned by its documented procedure on the training case) built by name, so no family imports another.

Integral state (per output ``i``, sample ``k``; ``s_i`` the output's observation span
``y_max − y_min``, ``N`` the integral's time constant in samples, ``integral`` in the configs)::

    z_i[k+1] = clip(z_i[k] + (y_sp,i[k] − y_i[k]) / (s_i·N), −1, 1)     unless an input was at a bound

(conditional integration: the integral holds while the last applied input sat at either bound of
any input — the anti-windup of Åström & Hägglund §3.5 for a law whose sign is not known), and the
last input change ``Δu[k−1] = (u[k−1] − u[k−2]) / u_half``.  A constant offset of one ε on the
paper machine (0.1 % of a 12.5 % span) over a 200-step episode moves ``z`` by 0.16 with ``N = 20``.

One object serves training (:class:`ShapedEnv`, a gymnasium wrapper any SB3 algorithm trains on)
and deployment (the controller calls :meth:`Shaping.extra` then :meth:`Shaping.input` once per
step), so the two cannot drift apart.
"""
from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from .base import Measurement

__all__ = ["Shaping", "ResidualPID", "IntegralObservation", "PIDGains", "ShapedEnv", "SATURATED", "measurement"]

#: an action component at least this far out (|a| ≥ 1 − 1e-6) counts as an input at its bound
SATURATED = 1.0 - 1e-6


def measurement(obs: np.ndarray, info: dict[str, Any], ny: int) -> Measurement:
    """The :class:`Measurement` of a ``ProcessControlEnv`` observation ``⟨y, y_sp[, d]⟩`` and its info."""
    return Measurement(int(info["t"]), np.asarray(obs[:ny], dtype=float), np.asarray(obs[ny:2 * ny], dtype=float),
                       np.asarray(info["d"], dtype=float), np.asarray(info["x"], dtype=float))


class Shaping:
    """The interface: ``n_extra`` observation entries and an action of ``n_action`` entries."""

    n_extra: int = 0
    n_action: int = 0

    def reset(self) -> None:
        """Clear the run state (a new episode or closed loop)."""

    def extra(self, m: Measurement) -> np.ndarray:
        """The entries appended to ``⟨y, y_sp[, d]⟩`` for measurement ``m`` (call once per step)."""
        raise NotImplementedError

    def input(self, m: Measurement, a: np.ndarray) -> np.ndarray:
        """The plant input (physical units, before the plant's clip) for the agent's ``a``."""
        raise NotImplementedError

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """The observation bounds of :meth:`extra`."""
        return -np.ones(self.n_extra), np.ones(self.n_extra)

    def settings(self) -> dict[str, Any]:
        """What the law is (part of a learner's training key and record)."""
        raise NotImplementedError


def _tuned_pid(case: Any) -> Any:
    from . import make_controller
    from .registry import TUNED_PID
    pid = make_controller(TUNED_PID, case)   # by registry name: no family imports another
    pid.prepare()
    return pid


class ResidualPID(Shaping):
    """The tuned PID of ``case`` plus a correction of at most ``residual`` × half the input span."""

    def __init__(self, case: Any, residual: float) -> None:
        from plants.env import action_map
        if not 0.0 < residual <= 1.0:
            raise ValueError(f"residual must lie in (0, 1] (a fraction of the half input span), got {residual!r}")
        self.residual = float(residual)
        self.pid = _tuned_pid(case)
        self.u_mid, self.u_half = action_map(case.plant)
        self.n_extra = self.n_action = case.plant.nu
        self._u_pid = np.zeros(self.n_action)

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

    def extra(self, m: Measurement) -> np.ndarray:
        self._u_pid = self.pid_action(m)
        return self.normalised(self._u_pid)

    def input(self, m: Measurement, a: np.ndarray) -> np.ndarray:
        return self.combine(self._u_pid, a)

    def settings(self) -> dict[str, Any]:
        return {"residual": self.residual, "pid_gains": self.pid.prepare()["gains"]}


class IntegralObservation(Shaping):
    """The error integral and the last input change as observations (module docstring)."""

    def __init__(self, case: Any, steps: float) -> None:
        from plants.env import action_map
        if not (np.isfinite(steps) and steps >= 1.0):
            raise ValueError(f"integral must be a time constant of at least 1 sample, got {steps!r}")
        plant = case.plant
        self.steps = float(steps)
        self.u_mid, self.u_half = action_map(plant)
        self.scale = 1.0 / ((np.asarray(plant.y_max, dtype=float) - np.asarray(plant.y_min, dtype=float)) * self.steps)
        self.ny, self.nu = plant.ny, plant.nu
        self.n_extra, self.n_action = plant.ny + plant.nu, plant.nu
        self.reset()

    def reset(self) -> None:
        self.z = np.zeros(self.ny)
        self._a_last: np.ndarray | None = None      # the last action, normalised and clipped
        self._du = np.zeros(self.nu)
        self._pending: np.ndarray | None = None     # the error of the step being acted on

    def _next_z(self) -> np.ndarray:
        if self._pending is None or (self._a_last is not None and np.any(np.abs(self._a_last) >= SATURATED)):
            return self.z
        return np.clip(self.z + self._pending * self.scale, -1.0, 1.0)

    def extra(self, m: Measurement) -> np.ndarray:
        self.z = self._next_z()
        self._pending = np.asarray(m.y_sp, dtype=float) - np.asarray(m.y, dtype=float)
        return np.concatenate((self.z, self._du))

    def peek(self) -> np.ndarray:
        """What the next :meth:`extra` returns, without advancing (an online learner's next state)."""
        return np.concatenate((self._next_z(), self._du))

    def input(self, m: Measurement | None, a: np.ndarray) -> np.ndarray:
        a = np.clip(np.asarray(a, dtype=float), -1.0, 1.0)
        if self._a_last is not None:
            self._du = a - self._a_last
        self._a_last = a
        return self.u_mid + self.u_half * a

    def record_input(self, u: np.ndarray) -> None:
        """Book the applied physical input ``u`` (a learner that maps its action to ``u`` itself)."""
        self.input(None, (np.asarray(u, dtype=float) - self.u_mid) / self.u_half)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return (np.concatenate((-np.ones(self.ny), -2.0 * np.ones(self.nu))),
                np.concatenate((np.ones(self.ny), 2.0 * np.ones(self.nu))))

    def settings(self) -> dict[str, Any]:
        return {"integral_steps": self.steps}


class PIDGains(Shaping):
    """The agent sets multipliers on the tuned PID's gains (:mod:`controllers.pid.schedule`)."""

    def __init__(self, case: Any, max_factor: float) -> None:
        self.pid = _tuned_pid(case)
        self.schedule = self.pid.gain_schedule(max_factor)
        self.n_extra, self.n_action = 0, 2 * case.plant.nu

    def reset(self) -> None:
        self.pid.reset()
        self.schedule.restore()

    def extra(self, m: Measurement) -> np.ndarray:
        return np.zeros(0)

    def input(self, m: Measurement, a: np.ndarray) -> np.ndarray:
        self.schedule.set(a)
        return np.asarray(self.pid.act(m), dtype=float)

    def settings(self) -> dict[str, Any]:
        return {"pid_gain_range": self.schedule.checked, "pid_gains": self.pid.prepare()["gains"]}


class ShapedEnv(gym.Wrapper):
    """A :class:`plants.ProcessControlEnv` with physical-unit actions whose agent acts through a
    :class:`Shaping`: action ``a ∈ [−1, 1]^n_action``, observation the environment's with
    :meth:`Shaping.extra` appended."""

    def __init__(self, env: Any, law: Shaping) -> None:
        super().__init__(env)
        base = env.unwrapped
        if base.normalize_actions:
            raise ValueError("ShapedEnv wraps an environment with physical-unit actions (normalize_actions=False)")
        self.law = law
        lo, hi = law.bounds()
        low = np.concatenate([env.observation_space.low, lo]).astype(np.float32)
        high = np.concatenate([env.observation_space.high, hi]).astype(np.float32)
        self.observation_space = spaces.Box(low, high, dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(law.n_action,), dtype=np.float32)
        self._m: Measurement | None = None

    def _observe(self, obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        self._m = measurement(obs, info, self.env.unwrapped.case.plant.ny)
        return np.concatenate([obs, self.law.extra(self._m)]).astype(np.float32)

    def reset(self, **kwargs: Any):
        obs, info = self.env.reset(**kwargs)
        self.law.reset()
        return self._observe(obs, info), info

    def step(self, action: Any):
        u = self.law.input(self._m, action)
        obs, reward, terminated, truncated, info = self.env.step(u)
        return self._observe(obs, info), reward, terminated, truncated, info
