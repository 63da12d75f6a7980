"""``DDPGController``: the benchmark's interface (controllers.base.Controller) around the agent.

* ``siso``, ``mimo``, ``hvac``: ``prepare()`` trains offline on the case's training episodes
  (``train.train_offline``) or loads ``config.checkpoint``; ``act(m)`` is then the deterministic
  policy (no noise) as a numpy forward pass with batch norm folded in.
* ``plant_change`` (paper case 4), ``learns_online = True``: one continuous online-learning run.
  ``variant="online"``: from scratch — the first ``online_warmup_steps`` actions are random
  (Table 1's 50 000-step warm-up is impossible in a 6000-step run), then ``act`` adds OU noise and
  ``observe`` stores the transition and does ``online_updates_per_step`` updates.
  ``variant="pretrained"``: ``prepare()`` first trains on ``siso`` (same plant, its own training
  episodes), then the same online learning runs on ``plant_change`` (no warm-up).
  In both, the §8.6 learning switch stops learning, storing and (§8.7) noise once tracking, and
  turns it back on when the error grows (the plant change).
"""
from __future__ import annotations

import os
import time
from typing import Any

import numpy as np
import torch

from ..base import Controller, Measurement, check_measurement
from .agent import DDPGAgent, LearningSwitch, Scaling
from .checkpoint import load_checkpoint, save_checkpoint
from .config import CASE_PROFILES, DDPGConfig, profile_changes
from .train import train_offline

__all__ = ["DDPGController", "DDPGPretrainedController", "DDPGPretrainedConfig", "setup_torch"]


def setup_torch() -> None:
    """One thread (the benchmark's budget) and no denormal floats (they made the products ≈ 8×
    slower as training proceeds)."""
    torch.set_num_threads(1)
    torch.set_flush_denormal(True)


class DDPGController(Controller):
    """The paper's DDPG agent as a benchmark controller (see module docstring)."""

    name = "ddpg"
    config_class = DDPGConfig

    def __init__(self, case: Any, config: DDPGConfig | None = None) -> None:
        config = DDPGConfig() if config is None else config
        # per-case profile values (never over fields the caller set explicitly)
        explicit = getattr(config, "_explicit", frozenset())
        for k, v in CASE_PROFILES.get(config.profile, {}).get(case.name, {}).items():
            if k not in explicit:
                setattr(config, k, v)
        super().__init__(case, config)
        self.online = bool(case.events) or case.name == "plant_change"
        self.learns_online = self.online
        if config.variant == "pretrained" and not self.online:
            raise ValueError(f"variant='pretrained' applies to the plant_change case only, not {case.name!r}")
        if config.include_disturbances and case.plant.nd == 0:
            raise ValueError(f"include_disturbances=True but case {case.name!r} has no measured disturbances")
        self.reward_name = config.reward or case.reward
        from plants.rewards import REWARDS
        self._reward = REWARDS[self.reward_name]
        self.scaling = Scaling.for_plant(case.plant, config.include_disturbances, config.state_clip,
                                         config.state_error, config.error_scale, config.action_basis)
        self.agent: DDPGAgent | None = None
        self.policy = None
        self.train_info: dict[str, Any] = {}
        self._online_stats: dict[str, float] = {}

    # --- design procedure -------------------------------------------------------------------
    def prepare(self, progress: bool = False) -> dict[str, Any]:
        setup_torch()
        cfg = self.config
        self.agent = DDPGAgent(self.scaling, cfg)
        info: dict[str, Any] = {"profile": cfg.profile, "variant": cfg.variant if self.online else "offline",
                                "reward": self.reward_name, "changes_from_table1": {
                                    k: list(v) for k, v in profile_changes(cfg.profile, self.case.name).items()}}
        steps = cfg.pretrain_steps if (self.online and cfg.pretrain_steps is not None) else cfg.train_steps
        cached = None
        if cfg.cache_dir and not (self.online and cfg.variant == "online"):
            cached = os.path.join(cfg.cache_dir, cfg.training_key(self._train_case_name(), steps) + ".pt")
        checkpoint = cfg.checkpoint or (cached if cached and os.path.isfile(cached) else None)
        if checkpoint:
            payload = load_checkpoint(checkpoint, case=self._train_case_name(), ns=self.scaling.ns,
                                      nu=self.scaling.nu, hidden=tuple(cfg.hidden), state_error=self.scaling.error,
                                      action_map=self.scaling.M)
            try:
                self.agent.load_state_dict(payload["agent"])
            except (KeyError, TypeError) as exc:
                raise ValueError(f"DDPG checkpoint {checkpoint!r} is incomplete: missing {exc}") from exc
            result = dict(payload.get("info", {}))
            result["learning_curve"] = payload.get("learning_curve", [])
            result["loaded_checkpoint"] = checkpoint
        elif self.online and cfg.variant == "online":
            result = {"train_steps": 0, "train_s": 0.0, "updates": 0, "episodes": 0, "learning_curve": [],
                      "online_warmup_steps": cfg.online_warmup_steps}
        else:
            import plants
            train_case = plants.make_case(self._train_case_name(), seed=self.case.seed)
            reward = self.reward_name if not self.online else (cfg.reward or train_case.reward)
            result = train_offline(self.agent, train_case, cfg, reward, steps=steps, progress=progress,
                                   validate_every=cfg.validate_every, desc=f"ddpg {self.case.name} seed {cfg.seed}")
            if self.online:
                result["pretrained_on"] = train_case.name
        for path in {p for p in (cfg.save_checkpoint, cached if cached and not checkpoint else None) if p}:
            save_checkpoint(path, agent_state=self.agent.state_dict(), config=cfg.to_dict(),
                            case=self._train_case_name(), scaling=self.scaling.to_dict(),
                            info={k: v for k, v in result.items() if k not in ("learning_curve", "loaded_checkpoint")},
                            learning_curve=result.get("learning_curve", []))
        self.policy = self.agent.numpy_policy()
        self.train_info = {**info, **result}
        return self.train_info

    def _train_case_name(self) -> str:
        return "siso" if (self.online and self.config.variant == "pretrained") else self.case.name

    # --- closed loop ------------------------------------------------------------------------
    def reset(self) -> None:
        if self.agent is None:
            raise RuntimeError("DDPGController.prepare() must run before reset()/act()")
        cfg = self.config
        self._pending: Measurement | None = None
        if self.online:
            self.switch = LearningSwitch(self.case.eps, cfg.switch_window, cfg.switch_off, cfg.switch_on,
                                         cfg.switch_min_steps, enabled=cfg.learning_switch,
                                         statistic=cfg.switch_statistic)
            self.agent.noise.reset()
            sigma = cfg.noise_sigma if cfg.online_noise_sigma is None else cfg.online_noise_sigma
            self.agent.noise.sigma = sigma
            self._t_online = 0
            self._warmup_left = cfg.online_warmup_steps if cfg.variant == "online" else 0
            if cfg.variant == "pretrained":
                self.agent.reseed(stream=1)   # same online run whether trained here or loaded
                if cfg.online_fresh_replay:
                    self.agent.replay.clear()
            self._online_updates = 0
            self._online_stored = 0
            self._learn_s = 0.0

    def act(self, m: Measurement) -> np.ndarray:
        check_measurement(m, self.plant.ny)
        if not self.online:
            return self.policy(m.y, m.y_sp, m.d if self.scaling.nd else None)
        sc = self.scaling
        if self._warmup_left > 0:
            u = sc.to_phys(self.agent.random_z())
        else:
            u = self.policy(m.y, m.y_sp, m.d if sc.nd else None)
            if self.switch.learning:                                   # §8.7: noise only while learning
                u = u + sc.to_delta(self.agent.noise.sample())
        self._pending = m                                              # the transition is formed in observe()
        return u

    def observe(self, m_next: Measurement, u_applied: np.ndarray) -> None:
        if not self.online or self._pending is None:
            return
        t0 = time.perf_counter()
        cfg, sc, agent = self.config, self.scaling, self.agent
        m = self._pending
        y, y_sp = np.asarray(m.y, dtype=float), np.asarray(m.y_sp, dtype=float)
        s = sc.state(y, y_sp, m.d if sc.nd else None)
        # s' keeps the setpoint of s (Alg. 1 line 10: s' ← ⟨y_{t+1}, y_set⟩)
        s2 = sc.state(m_next.y, y_sp, m_next.d if sc.nd else None)
        r = self._reward(y, m_next.y, y_sp, self.case.eps, cfg.reward_c)   # eq. 17 / 18
        learning = self.switch.learning
        self._t_online += 1
        if self._warmup_left > 0:
            self._warmup_left -= 1
            agent.store(s, sc.to_norm(u_applied), r, s2)
            self._online_stored += 1
        elif learning:                                                  # §8.6: store and learn only while on
            if agent.store(s, sc.to_norm(u_applied), r, s2):
                self._online_stored += 1
            n = agent.learn(cfg.online_updates_per_step)
            self._online_updates += n
            if n:
                self.policy = agent.refresh_policy(self.policy)
        self.switch.update(m_next.y, y_sp)
        self._learn_s += time.perf_counter() - t0

    def stats(self) -> dict[str, float]:
        if not self.online or not hasattr(self, "switch"):
            return {}
        offs = [t for t, on in self.switch.toggles if not on]
        ons = [t for t, on in self.switch.toggles if on]
        return {"online_updates": float(self._online_updates), "online_stored": float(self._online_stored),
                "replay_filtered": float(self.agent.replay.n_filtered),
                "switch_toggles": float(len(self.switch.toggles)),
                "switch_first_off_t": float(offs[0]) if offs else float("nan"),
                "switch_first_on_t": float(ons[0]) if ons else float("nan"),
                "learning_at_end": float(self.switch.learning), "online_learn_s": self._learn_s}

    def describe(self) -> dict[str, Any]:
        d = super().describe()
        d["config"] = self.config.to_dict()
        d["scaling"] = self.scaling.to_dict()
        d["reward"] = self.reward_name
        d["online"] = self.online
        return d


class DDPGPretrainedConfig(DDPGConfig):
    """``DDPGConfig`` whose ``variant`` defaults to ``"pretrained"``."""

    def __init__(self, profile: str = "paper", **overrides: Any) -> None:
        overrides.setdefault("variant", "pretrained")
        super().__init__(profile, **overrides)


class DDPGPretrainedController(DDPGController):
    """The plant_change variant pretrained offline on ``siso``, then learning online; register as
    ``"ddpg_pretrained": "controllers.ddpg:DDPGPretrainedController"``."""

    name = "ddpg_pretrained"
    config_class = DDPGPretrainedConfig
