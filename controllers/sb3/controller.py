"""``SB3Controller``: a Stable-Baselines3 agent as a benchmark controller.

``prepare()`` trains the configured algorithm (:mod:`controllers.sb3.config`) on the case's
training episodes — or loads the model from the run's cache (``cache_dir``) — and extracts the
deterministic policy once as a numpy forward pass (:mod:`controllers.sb3.policy`); ``act(m)`` is
that forward pass on ``⟨y, y_sp[, d]⟩``, mapped from [−1, 1] to the input bounds.  No learning
during the run (``learns_online = False``).

A case that names a ``pretrain_case`` (``plant_change``: ``siso``, the same nominal plant and the
same training sampler) is trained on that case's episodes, so its model is the pretrain case's
one — loaded from the cache when the siso cell of the same seed ran first: on ``plant_change``
the row is the *deployed* siso policy meeting the doubled gain without learning (paper case 4's
question, asked of a policy that does not learn online) — or, with ``online=True``, the same
policy continuing to learn through SB3's own ``learn`` loop on the scored trajectory
(:mod:`controllers.sb3.online`; ``learns_online``).

With an offset-free formulation (``residual``, ``integral`` or ``pid_gains``;
:mod:`controllers.shaping`) ``act`` appends the law's entries to the observation and maps the
policy's action through the law: the PID plus a bounded correction, the input itself next to the
error integral, or the PID with the gains the policy schedules.

``SB3Controller.from_model(model, case)`` wraps a model trained elsewhere (e.g. on
``gymnasium.make("ProcessControl/PaperMachine-v0", normalize_actions=True)``) for the bench.
"""
from __future__ import annotations

import os
from typing import Any

import numpy as np

from ..base import Controller, Measurement, check_measurement
from .config import SB3Config
from .policy import NumpyPolicy, from_model

__all__ = ["SB3Controller"]


class SB3Controller(Controller):
    """A Stable-Baselines3 agent (TD3, SAC, DDPG, PPO, A2C, …) trained offline (module docstring)."""

    name = "sb3"
    config_class = SB3Config
    deterministic = False
    #: with the default products (``matmul="portable"``: the networks' products in training and
    #: acting through controllers/matmul.py, tanh/exp of the act path from libm) training and
    #: evaluation give the same bits on every x86-64 CPU model with AVX2+FMA; ``matmul="mkl"`` is a
    #: host-specific opt-in.  What stays with ATen (element-wise ops, random normals):
    #: controllers/sb3/portable.py
    cpu_independent = True
    learns_online = False

    def __init__(self, case: Any, config: SB3Config | None = None) -> None:
        config = SB3Config() if config is None else config
        super().__init__(case, config)
        self.train_case_name = getattr(case, "pretrain_case", None) or case.name
        from .train import env_settings, make_train_env
        env = make_train_env(self._train_case(), config)    # validates the reward/state options now
        self.env_settings = env_settings(env)
        self.include_d = bool(env.unwrapped.include_d)
        self.include_x = bool(env.unwrapped.include_state)
        from plants.env import action_map
        self._u_mid, self._u_half = action_map(case.plant)
        self._normalized = bool(self.env_settings["normalize_actions"])   # the policy acts in [−1, 1], else physical
        #: the offset-free law (controllers/shaping.py; a PID in it is designed on the training case, as in
        #: training), or None: the policy sets the input
        self._law = getattr(env, "law", None)
        self.model: Any = None
        self.policy: NumpyPolicy | None = None
        self.train_info: dict[str, Any] = {}
        #: ``online=True`` on a case with plant changes: SB3's learn loop runs through the scored run
        self.learns_online = bool(config.online and getattr(case, "events", None))
        if config.online and not self.learns_online:
            raise ValueError(f"online=True learns during a run with plant changes; case {case.name!r} has none")
        if self.learns_online and self._law is not None:
            raise ValueError("online=True is not offered with residual, integral or pid_gains")
        self._online: Any = None
        self._pending: Measurement | None = None

    @classmethod
    def from_model(cls, model: Any, case: Any, config: SB3Config | None = None) -> "SB3Controller":
        """A prepared controller acting with ``model``'s deterministic policy on ``case``.

        The model's action space must be ``[−1, 1]`` (``normalize_actions=True``) or the plant's
        bounds; its observation ``⟨y, y_sp⟩`` or ``⟨y, y_sp, d⟩`` (inferred from the shape)."""
        plant = case.plant
        n_obs = int(np.prod(model.observation_space.shape))
        if n_obs not in (2 * plant.ny, 2 * plant.ny + plant.nd):
            raise ValueError(f"the model observes {n_obs} values; case {case.name!r} gives ⟨y, y_sp⟩ = {2 * plant.ny}"
                             + (f" or ⟨y, y_sp, d⟩ = {2 * plant.ny + plant.nd}" if plant.nd else ""))
        include_d = n_obs != 2 * plant.ny
        if config is None:
            config = SB3Config(algo=type(model).__name__, include_disturbances=include_d if plant.nd else None)
        self = cls(case, config)
        lo, hi = (np.asarray(v, dtype=float) for v in (model.action_space.low, model.action_space.high))
        if lo.shape != (plant.nu,):
            raise ValueError(f"the model acts on {lo.shape} inputs, the plant has {plant.nu}")
        if np.allclose(lo, -1.0) and np.allclose(hi, 1.0):
            self._normalized = True
        elif np.allclose(lo, plant.u_min, rtol=1e-6) and np.allclose(hi, plant.u_max, rtol=1e-6):
            self._normalized = False
        else:
            raise ValueError(f"the model's action box [{lo.tolist()}, {hi.tolist()}] is neither [−1, 1] nor the "
                             f"plant's bounds [{plant.u_min.tolist()}, {plant.u_max.tolist()}]")
        self.include_d = include_d
        self._install(model, {"algo": type(model).__name__, "from_model": True,
                              "train_steps": int(getattr(model, "num_timesteps", 0)), "learning_curve": []})
        return self

    # --- design procedure -------------------------------------------------------------------
    def prepare(self, progress: bool = False) -> dict[str, Any]:
        """Train (or load from ``cache_dir``) the model; idempotent."""
        if self.policy is not None:
            return self.train_info
        from .train import cache_lock, load_cached, save_cached, train_model
        cfg = self.config
        steps = cfg.steps_for(self.train_case_name)
        key = cfg.training_key(self.train_case_name, steps, self.env_settings)
        who = f"{cfg.algo.lower()}[{self.case.name} seed {cfg.seed}]"
        if cfg.cache_dir:
            with cache_lock(cfg.cache_dir, key):
                got = load_cached(cfg.cache_dir, key, cfg, who)
                if got is None:
                    model, record = train_model(self._train_case(), cfg, steps, progress=progress, desc=who,
                                                score=self._score)
                    record["saved_to"] = save_cached(cfg.cache_dir, key, model, record)
                else:
                    model, record = got
        else:
            model, record = train_model(self._train_case(), cfg, steps, progress=progress, desc=who,
                                        score=self._score)
        info = {"profile": cfg.profile, "budget_steps": steps, "budget_scale": cfg.budget_scale, "cache_key": key,
                "budget_from": cfg.budget_source(self.train_case_name), "deployed": self.train_case_name != self.case.name}
        self._install(model, {**info, **record})
        return self.train_info

    def _score(self, model: Any) -> float:
        """``model``'s deterministic policy, as ``act`` deploys it, on the fixed development episodes
        of :mod:`controllers.evaluation` (the training case's)."""
        from ..evaluation import score_policy
        policy = self.policy
        self.policy = from_model(model)
        try:
            return score_policy(self._train_case(), self._act_policy,
                                self._law.reset if self._law is not None else lambda: None)
        finally:
            self.policy = policy

    def _install(self, model: Any, record: dict[str, Any]) -> None:
        self.model = model
        self.policy = from_model(model)
        if self.learns_online:
            from plants.rewards import REWARDS
            from .online import OnlineLearner
            self._online = OnlineLearner(model, self.config, REWARDS[self.env_settings["reward"]], self.case.eps,
                                         self.env_settings["reward_c"])
        n_obs = (2 * self.plant.ny + (self.plant.nd if self.include_d else 0) + (self.plant.nx if self.include_x else 0)
                 + (self._law.n_extra if self._law else 0))
        if self.policy.n_in != n_obs:
            raise ValueError(f"the model's policy takes {self.policy.n_in} inputs, the controller gives {n_obs}")
        self.train_info = record

    def _train_case(self) -> Any:
        if self.train_case_name == self.case.name:
            return self.case
        import plants
        return plants.make_case(self.train_case_name, seed=self.case.seed)

    # --- closed loop ------------------------------------------------------------------------
    def reset(self) -> None:
        if self.policy is None:
            raise RuntimeError("SB3Controller.prepare() must run before reset()/act()")
        if self._law is not None:
            self._law.reset()
        if self._online is not None:
            self._online.start()

    def observation(self, m: Measurement) -> np.ndarray:
        """The environment's observation ``⟨y, y_sp[, d][, x]⟩`` (float32) for measurement ``m``."""
        parts = [m.y, m.y_sp]
        if self.include_d:
            d = np.asarray(m.d)
            if d.shape != (self.plant.nd,):
                raise ValueError(f"measurement d must have shape ({self.plant.nd},), got {d.shape}")
            parts.append(d)
        if self.include_x:
            x = np.asarray(m.x)
            if x.shape != (self.plant.nx,):
                raise ValueError(f"measurement x must have shape ({self.plant.nx},), got {x.shape}")
            parts.append(x)
        return np.concatenate(parts).astype(np.float32)

    def act(self, m: Measurement) -> np.ndarray:
        check_measurement(m, self.plant.ny)
        if self.policy is None:
            raise RuntimeError("SB3Controller.prepare() must run before act()")
        if self._online is not None:
            self._pending = m
            return self._u_mid + self._u_half * self._online.act(self.observation(m))
        return self._act_policy(m)

    def _act_policy(self, m: Measurement) -> np.ndarray:
        """The deterministic policy's input for ``m`` (through the offset-free law, if any)."""
        if self._law is not None:
            obs = np.concatenate((self.observation(m), self._law.extra(m))).astype(np.float32)
            return self._law.input(m, self.policy(obs))
        a = self.policy(self.observation(m))
        return self._u_mid + self._u_half * a if self._normalized else a

    def observe(self, m_next: Measurement, u_applied: np.ndarray) -> None:
        """Online runs: hand SB3 the next observation and the reward; returns once it has learned."""
        if self._online is None or self._pending is None:
            return
        m = self._pending
        self._online.observe(m.y, m_next.y, m.y_sp, self.observation(m_next))

    def stats(self) -> dict[str, float]:
        return {"online_updates": float(self._online.updates)} if self._online is not None else {}

    def describe(self) -> dict[str, Any]:
        d = super().describe()
        d["config"]["net_arch"] = list(self.config.net_arch)
        d.update(algo=self.config.algo, env=self.env_settings, trained_on=self.train_case_name,
                 steps=self.config.steps_for(self.train_case_name))
        if self.model is not None:
            import stable_baselines3
            d["sb3_version"] = stable_baselines3.__version__
        return d

    def save(self, path: str) -> None:
        """Save the trained SB3 model (``model.save``)."""
        if self.model is None:
            raise RuntimeError("nothing to save: prepare() has not run")
        self.model.save(os.fspath(path))
