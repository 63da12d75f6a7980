"""Gymnasium environments, one per case (registered on ``import plants``; ids in
:mod:`plants.registry`)."""
from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from .cases import Case, disturbance_walk
from .registry import make_case
from .rewards import REWARDS, within_band

__all__ = ["ProcessControlEnv", "action_map", "default_reward", "default_include_disturbances"]


def action_map(plant: Any) -> tuple[np.ndarray, np.ndarray]:
    """``(u_mid, u_half)`` of the plant's input box: a normalised action ``a ∈ [−1, 1]`` is the
    physical input ``u = u_mid + u_half·a`` (``a = ±1`` at the bounds).  The one map used by
    ``normalize_actions=True`` and by controllers that act in normalised units."""
    lo, hi = np.asarray(plant.u_min, dtype=float), np.asarray(plant.u_max, dtype=float)
    return (lo + hi) / 2.0, (hi - lo) / 2.0


def default_reward(case: Case) -> str:
    """The environments' default reward: eq. 17 (``"linear"``) on every case — the setting the
    project's DDPG trains with (standard profile; on the heating coil eq. 18, the paper's choice,
    did not learn: ``paper/decisions.md``).  ``reward="case"`` gives the case's paper reward
    (``case.reward``: eq. 18, ``"polar"``, for hvac)."""
    return "linear"


def default_include_disturbances(case: Case) -> bool:
    """The environments' default state: the measured disturbances are in it whenever the plant
    measures any (§8.4; the heating coil's ``[f_a, T_wi, T_ai]``) — as in the project's DDPG
    (standard profile).  ``include_disturbances=False`` gives the paper's ``⟨y, y_sp⟩``."""
    return case.plant.nd > 0


class ProcessControlEnv(gym.Env):
    """Setpoint tracking on one of the paper's plants (Spielberg et al., §3–§4, §8.1).

    ## Description
    One case of the benchmark (``plants.make_case``) as a gymnasium environment: the agent moves
    the plant's inputs so that its outputs follow a setpoint.  ``mode="train"`` (default) draws the
    case's training episodes — what learners train on; ``mode="eval"`` plays the case's fixed
    evaluation scenario, which the bench scores (never use it for training or tuning).

    ## Action space
    ``Box(float32)``, shape ``(nu,)``.  Default: physical units — paper machine steam flow
    [0, 100] m³/h; distillation [L, V] ∈ [0, 50]² kmol/min; heating coil valve command [150, 800]
    (12-bit).  ``normalize_actions=True``: ``Box(−1, 1)``, mapped affinely to the bounds
    (``u = u_mid + u_half·a``, :func:`action_map`) — what Stable-Baselines3 expects (its
    ``check_env`` then gives no warning).  An action outside the bounds is clipped (paper §9.2) and
    reported in ``info["clipped"]``, with the raw input in physical units in ``info["u_raw"]`` and
    the applied one in ``info["u_applied"]``; a NaN/inf or wrongly shaped action raises
    ``ValueError``.

    ## Observation space
    ``Box(float32)`` holding ``⟨y, y_sp⟩`` — the measured outputs then their setpoints, in the
    plant's units — followed, with ``include_disturbances``, by the measured disturbances (heating
    coil ``[f_a kg/s, T_wi °C, T_ai °C]``).  Default ``include_disturbances``: on for a plant that
    measures disturbances (only the coil; :func:`default_include_disturbances`).  Bounds: outputs
    and setpoints in the plant's reachable output range (``plant.y_min … plant.y_max``; paper
    machine [0, 12.5] %, distillation [−43.2, 43.9] × [−54.8, 54.1], coil [0, 100] °C);
    disturbances in their walk range.  ``include_state=True`` appends the plant's states (every
    state is measured here; unbounded entries).  Not normalised (the wrapper adds nothing of its own).

    ## Rewards
    ``"linear"`` — eq. 17: ``c`` when every output is within ``ε`` of its setpoint after the step,
    else ``−Σ|y − y_sp|``.  ``"polar"`` — eq. 18: ``0`` when every output moved closer to its
    setpoint, else ``−1``.  ``"case"`` — the case's paper reward (``case.reward``: polar for hvac,
    linear elsewhere).  Default: ``"linear"`` on every case (:func:`default_reward`; for the coil
    this is what the project's DDPG uses, the paper's eq. 18 is ``reward="polar"``).  ``c``
    default 1, ``ε`` the case's band (0.1 %, 0.05, 0.1 °C).

    ## Starting state
    Train: a training episode of the case (``case.sample_training_episode``) — setpoint drawn
    from the case's range (siso and plant_change {0, 0.5, …, 10}; mimo feasible pairs with
    |y1 − y2| ≤ 0.5; hvac U[30, 35] °C), randomised initial output, and for the coil a fresh
    seeded disturbance walk.  ``PaperMachineChange-v0`` in train mode is therefore the same as
    ``PaperMachine-v0``: the nominal plant is the same, the plant change (gain doubled at
    t = 3000 s) is part of the evaluation scenario, and no controller may train on the changed
    plant (SPEC §7) — it is what a policy trained on the nominal plant meets when deployed.
    Eval: the case's fixed evaluation scenario (initial state, setpoint schedule, disturbances,
    the plant change).

    ## Episode end
    Train: ``terminated`` once every output has stayed within ``ε`` for ``hold_steps`` (5)
    consecutive steps (paper §8.1; the plant itself has no terminal state, so a learner may
    prefer to bootstrap here too); ``truncated`` after ``max_steps`` steps — by default the case's
    ``episode_steps``, the paper's 200.  Eval: ``truncated`` at the end of the scenario (siso 400,
    mimo 600, hvac 600, plant_change 6000 steps); no early termination.

    Through ``gymnasium.make(id)`` the episode limit is the spec's ``max_episode_steps`` (200,
    ``plants.register_case``), enforced by gymnasium's ``TimeLimit`` wrapper: the registered ids
    pass ``time_limit="wrapper"``, so the environment itself then draws training episodes of any
    length (the coil's disturbance walk is continued as needed) and ``gymnasium.make(id,
    max_episode_steps=N)`` sets the length to ``N`` (``-1``: no limit).  The first 200 steps are
    the same episodes as a directly constructed environment's.  An explicit ``max_steps`` still
    truncates inside.  Eval mode through ``gymnasium.make``: pass ``max_episode_steps=-1`` (or the
    scenario length) so that the wrapper does not cut the scenario at 200.

    ## Arguments
    ``case`` name or :class:`plants.Case` (``case_seed`` seeds a named case's scenario);
    ``mode`` ``"train"`` | ``"eval"``; ``reward``, ``c``, ``eps``, ``include_disturbances`` as
    above; ``max_steps``, ``hold_steps`` (default the case's 200 and 5); ``normalize_actions``;
    ``time_limit`` ``"internal"`` (default) | ``"wrapper"`` (see above); ``render_mode``
    ``None`` | ``"rgb_array"`` (a small gauge image: output, white, and setpoint, red, per output).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, case: str | Case = "siso", *, mode: str = "train", reward: str | None = None,
                 c: float = 1.0, eps: float | list[float] | None = None, include_disturbances: bool | None = None,
                 max_steps: int | None = None, hold_steps: int | None = None, case_seed: int = 0,
                 normalize_actions: bool = False, time_limit: str = "internal",
                 render_mode: str | None = None, plant_sampler: Any = None, include_state: bool = False) -> None:
        self.case = make_case(case, seed=case_seed) if isinstance(case, str) else case
        #: train mode: ``plant_sampler(np_random) -> Plant`` draws each episode's plant (domain
        #: randomisation, e.g. ``lambda rng: case.plant.randomized(rng, 0.15, 0.15)``); None: nominal
        self.plant_sampler = plant_sampler
        plant = self.case.plant
        if mode not in ("train", "eval"):
            raise ValueError(f"mode={mode!r} is unknown; allowed: ['eval', 'train']")
        if reward is None:
            reward = default_reward(self.case)
        elif reward == "case":
            reward = self.case.reward
        if reward not in REWARDS:
            raise ValueError(f"reward={reward!r} is unknown; allowed: {sorted(REWARDS) + ['case', None]}")
        if isinstance(c, bool) or not isinstance(c, (int, float, np.floating)) or not np.isfinite(c):
            raise ValueError(f"reward constant c must be a finite number, got {c!r}")
        if time_limit not in ("internal", "wrapper"):
            raise ValueError(f"time_limit={time_limit!r} is unknown; allowed: ['internal', 'wrapper']")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode={render_mode!r} is unknown; allowed: {self.metadata['render_modes'] + [None]}")
        for flag, v in (("normalize_actions", normalize_actions), ("include_disturbances", include_disturbances),
                        ("include_state", include_state)):
            if not isinstance(v, bool) and not (flag == "include_disturbances" and v is None):
                raise ValueError(f"{flag} must be True or False, got {v!r}")
        self.mode, self.reward_name, self.c = mode, reward, float(c)
        self.render_mode = render_mode
        self._reward = REWARDS[reward]
        self.eps = self.case.eps if eps is None else np.broadcast_to(np.asarray(eps, dtype=float), (plant.ny,)).copy()
        if np.any(~np.isfinite(self.eps)) or np.any(self.eps <= 0):
            raise ValueError(f"eps must be positive, got {eps!r}")
        if include_disturbances is None:
            include_disturbances = default_include_disturbances(self.case)
        if include_disturbances and plant.nd == 0:
            raise ValueError(f"include_disturbances=True but plant {plant.name!r} has no disturbances")
        self.include_d = include_disturbances
        #: the plant's (measured) states appended after everything else (unbounded Box entries)
        self.include_state = include_state
        for name, v in (("max_steps", max_steps), ("hold_steps", hold_steps)):
            if v is not None and (isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1):
                raise ValueError(f"{name} must be an integer ≥ 1 or None, got {v!r}")
        #: the internal train-mode episode limit (None: none — gymnasium's TimeLimit wrapper ends episodes)
        self.max_steps: int | None = (int(max_steps) if max_steps is not None
                                      else None if time_limit == "wrapper" else int(self.case.episode_steps))
        self.hold_steps = int(self.case.hold_steps if hold_steps is None else hold_steps)
        self.normalize_actions = normalize_actions
        self._u_mid, self._u_half = action_map(plant)

        lo = np.concatenate([plant.y_min, plant.y_min])
        hi = np.concatenate([plant.y_max, plant.y_max])
        if self.include_d:
            lo = np.concatenate([lo, plant.d_min])  # type: ignore[attr-defined]
            hi = np.concatenate([hi, plant.d_max])  # type: ignore[attr-defined]
        if include_state:
            lo = np.concatenate([lo, np.full(plant.nx, -np.inf)])
            hi = np.concatenate([hi, np.full(plant.nx, np.inf)])
        self.observation_space = spaces.Box(lo.astype(np.float32), hi.astype(np.float32), dtype=np.float32)
        if normalize_actions:
            self.action_space = spaces.Box(-1.0, 1.0, shape=(plant.nu,), dtype=np.float32)
        else:
            self.action_space = spaces.Box(plant.u_min.astype(np.float32), plant.u_max.astype(np.float32),
                                           dtype=np.float32)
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
            self._horizon: float = case.n_steps
            self._plants = case.plants_by_step()
        else:
            steps = self.max_steps or case.episode_steps
            ep = case.sample_training_episode(self.np_random, steps=steps)
            self._x, self._d = ep.x0.copy(), ep.d
            self._setpoint = np.asarray(ep.setpoint, dtype=float)
            # no internal limit: one setpoint row per disturbance row, so that the walk is continued
            # (``_extend``) only past the drawn length, never within the first ``steps`` steps
            rows = steps if self.max_steps is not None else len(ep.d)
            self._sp = np.broadcast_to(self._setpoint, (rows, case.plant.ny))
            self._horizon = steps if self.max_steps is not None else math.inf
            plant = case.plant if self.plant_sampler is None else self.plant_sampler(self.np_random)
            self._plants = [(0, plant)]
        self._plant = self._plants[0][1]
        return self._obs(), self._info()

    def step(self, action):
        if not hasattr(self, "_plant"):
            raise ValueError("step() before reset(): call env.reset() first")
        if self._t >= self._horizon or self._ended:
            raise ValueError(f"step() after the episode ended (t = {self._t}): call env.reset() first")
        if self.normalize_actions:
            a = self._plant.check_action(action)[0]          # validated: finite, shape (nu,)
            # a finite action far outside [−1, 1] is clipped to the bounds like any other (and
            # counted): bounded first so that the affine map cannot overflow to ±inf
            action = self._u_mid + self._u_half * np.clip(a, -1e6, 1e6)
        u_raw, u, clipped = self._plant.check_action(action)
        t = self._t
        if self._horizon == math.inf and t + 2 > min(len(self._d), len(self._sp)):
            self._extend()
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

    def render(self) -> np.ndarray | None:
        """``render_mode="rgb_array"``: an image ``(16·ny, 128, 3)`` uint8, one gauge per output
        over its observation range — the output in white, the setpoint in red."""
        if self.render_mode is None:
            return None
        ny = self.case.plant.ny
        img = np.zeros((16 * ny, 128, 3), dtype=np.uint8)
        if not hasattr(self, "_plant"):
            return img
        obs = self._obs(sp_index=min(self._t, len(self._sp) - 1))
        lo, hi = self.observation_space.low, self.observation_space.high
        for i in range(ny):
            for value, colour in ((obs[ny + i], (255, 0, 0)), (obs[i], (255, 255, 255))):
                frac = (float(value) - lo[i]) / max(float(hi[i] - lo[i]), 1e-12)
                col = int(np.clip(frac, 0.0, 1.0) * 127)
                img[16 * i + 2:16 * i + 14, max(0, col - 1):col + 2] = colour
        return img

    # --- helpers ---
    def _extend(self) -> None:
        """Continue a training episode past its drawn length (no internal limit): the setpoint
        stays, the disturbance walk goes on from its last value (one more episode length)."""
        n = self.case.episode_steps
        more = disturbance_walk(self.case.plant, self._d[-1], n, self.np_random)[1:] if self._d.shape[1] else \
            np.zeros((n, 0))
        self._d = np.concatenate([self._d, more])
        self._sp = np.broadcast_to(self._setpoint, (len(self._d), self.case.plant.ny))

    def _obs(self, sp_index: int | None = None) -> np.ndarray:
        i = self._t if sp_index is None else sp_index
        parts = [self._plant.output(self._x), self._sp[i]]
        if self.include_d:
            parts.append(self._d[self._t])
        if self.include_state:
            parts.append(self._x)
        return np.concatenate(parts).astype(np.float32)

    def _info(self) -> dict[str, Any]:
        return {"t": self._t, "x": self._x.copy(), "d": self._d[self._t].copy() if self._d.shape[1] else self._d[0]}
