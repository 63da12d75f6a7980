"""``DDPGController``: the benchmark's interface (controllers.base.Controller) around the agent.

* A case without plant changes (``siso``, ``mimo``, ``hvac``): ``prepare()`` trains offline on the
  case's training episodes (``train.train_offline``) or loads ``config.checkpoint``; ``act(m)`` is
  then the deterministic policy (no noise) as a numpy forward pass with batch norm folded in.
* A case with plant changes (``case.events``; ``plant_change``, paper case 4): the instance's
  ``learns_online`` is true, one continuous online-learning run.
  ``variant="online"``: from scratch — the first ``online_warmup_steps`` actions are random
  (Table 1's 50 000-step warm-up is impossible in a 6000-step run), then ``act`` adds OU noise and
  ``observe`` stores the transition and does ``online_updates_per_step`` updates.
  ``variant="pretrained"`` (needs ``case.pretrain_case``, e.g. ``siso`` for ``plant_change``):
  ``prepare()`` first trains on the pretrain case (same plant, its own training episodes), then
  the same online learning runs on the case (no warm-up).
  In both, the §8.6 learning switch stops learning, storing and (§8.7) noise once tracking, and
  turns it back on when the error grows (the plant change).

``prepare()`` is idempotent: later calls return the first call's record.
"""
from __future__ import annotations

import copy
import os
import sys
import time
from typing import Any

import numpy as np
import torch

from ..base import Controller, Measurement, check_measurement
from .agent import DDPGAgent, LearningSwitch, Scaling
from .checkpoint import load_checkpoint, save_checkpoint, source_version
from .config import DDPGConfig, changes_from_table1
from .networks import setup_torch
from .train import train_offline

__all__ = ["DDPGController"]



class DDPGController(Controller):
    """The paper's DDPG agent as a benchmark controller (see module docstring)."""

    name = "ddpg"
    config_class = DDPGConfig
    deterministic = False
    #: with the default products (``matmul="portable"``, fp32) training gives the same bits on
    #: every CPU model; ``matmul="mkl"`` and ``precision="bf16"`` are host-specific opt-ins
    cpu_independent = True
    #: the class *may* learn online; an instance learns online when its case has plant changes
    learns_online = True
    color = "tab:red"

    @staticmethod
    def warm_up() -> None:
        """Compile (or load) the numba kernels once, before the bench starts its workers."""
        from .fast import warm_up_kernels
        warm_up_kernels()

    @staticmethod
    def benchmark_training(seconds: float = 3.0) -> dict[str, float]:
        """Gradient updates/s of the fast and the reference implementation (``bench perf``)."""
        from .perf import benchmark_updates
        return benchmark_updates(seconds=seconds)

    def __init__(self, case: Any, config: DDPGConfig | None = None) -> None:
        """``config`` is used as it is (``DDPGConfig.for_case`` resolves a profile's per-case
        values; ``None``: Table 1)."""
        config = DDPGConfig.for_case(case) if config is None else config
        #: why precision="bf16" fell back to fp32 on this CPU (recorded in the run record), or None
        self.precision_fallback: str | None = None
        if config.precision == "bf16":
            from .fast import bf16_support
            why = bf16_support()
            if why is not None:   # the products run in fp32 instead; the training key follows the precision used
                config = copy.copy(config)
                config.precision = "fp32"
                self.precision_fallback = f"precision='bf16' fell back to 'fp32': {why}"
                print(f"ddpg[{case.name}]: {self.precision_fallback}", file=sys.stderr)
        super().__init__(case, config)
        self.online = bool(case.events)
        self.learns_online = self.online
        if config.variant == "pretrained":
            if getattr(case, "pretrain_case", None) is None:
                raise ValueError(f"variant='pretrained' needs a case with a pretrain_case to train on first; "
                                 f"case {case.name!r} has none")
            if not self.online:
                raise ValueError(f"variant='pretrained' pretrains for an online run, but case {case.name!r} "
                                 "has no plant changes (events)")
        if config.include_disturbances and case.plant.nd == 0:
            raise ValueError(f"include_disturbances=True but case {case.name!r} has no measured disturbances")
        self.reward_name = config.reward or case.reward
        from plants.rewards import REWARDS
        self._reward = REWARDS[self.reward_name]
        from .train import make_law
        #: the offset-free law (``integral``: the error integral in the state, controllers/shaping.py) or None
        self._law = make_law(case, config)
        self.scaling = Scaling.for_plant(case.plant, config.include_disturbances, config.state_clip,
                                         config.state_error, config.error_scale, config.action_basis,
                                         extra=None if self._law is None else self._law.bounds())
        self.agent: DDPGAgent | None = None
        self.policy = None
        self.train_info: dict[str, Any] = {}
        #: the prepared agent's state an online run starts from (taken at the first reset())
        self._prepared_state: dict[str, Any] | None = None

    # --- design procedure -------------------------------------------------------------------
    def prepare(self, progress: bool = False) -> dict[str, Any]:
        """Train (or load) the agent; idempotent: later calls return the same record."""
        if self.agent is not None:
            return self.train_info
        setup_torch()
        cfg = self.config
        agent = DDPGAgent(self.scaling, cfg)
        info: dict[str, Any] = {"profile": cfg.profile, "variant": cfg.variant if self.online else "offline",
                                "reward": self.reward_name,
                                "changes_from_table1": {k: list(v) for k, v in changes_from_table1(cfg).items()},
                                "precision": cfg.precision}
        if self.precision_fallback:
            info["precision_fallback"] = self.precision_fallback
        info["case_profile"] = self._case_profile()
        steps = cfg.pretrain_steps if (self.online and cfg.pretrain_steps is not None) else cfg.train_steps
        train_case = self._train_case_name()
        cached = cache_key = None
        if cfg.cache_dir and not (self.online and cfg.variant == "online"):
            name = cfg.training_key(train_case, steps)
            cached = os.path.join(cfg.cache_dir, name + ".pt")
            # what the entry belongs to, inside its hash: an entry copied over another key is refused
            cache_key = {"training_key": name, "case": train_case, "seed": cfg.seed, "train_steps": steps,
                         "code_version": source_version()}
        checkpoint = cfg.checkpoint or (cached if cached and os.path.isfile(cached) else None)
        payload = None
        if checkpoint:
            try:
                payload = self._load(agent, checkpoint, train_case,
                                     cache_key if checkpoint == cached and not cfg.checkpoint else None)
            except ValueError as exc:
                if checkpoint != cached or cfg.checkpoint:
                    raise   # the user's own checkpoint: a clear error
                # a bad entry of the run's agent cache: set it aside and train again (never fatal)
                aside = f"{cached}.invalid.{time.strftime('%Y%m%dT%H%M%S')}.{os.getpid()}"
                os.replace(cached, aside)
                print(f"ddpg[{self.case.name} seed {cfg.seed}]: cached agent unusable ({exc}); moved to {aside}, "
                      "training again", file=sys.stderr)
                info["cache_invalid"] = str(exc)
                agent = DDPGAgent(self.scaling, cfg)
                checkpoint = None
        if payload is not None:
            result = dict(payload.get("info", {}))
            result["learning_curve"] = payload.get("learning_curve", [])
            result["loaded_checkpoint"] = checkpoint
        elif self.online and cfg.variant == "online":
            result = {"train_steps": 0, "train_s": 0.0, "updates": 0, "episodes": 0, "learning_curve": [],
                      "online_warmup_steps": cfg.online_warmup_steps}
        else:
            if self.online:   # the pretrained variant: offline on the pretrain case first
                import plants
                case = plants.make_case(train_case, seed=self.case.seed)
                reward = cfg.reward or case.reward
            else:
                case, reward = self.case, self.reward_name
            result = train_offline(agent, case, cfg, reward, steps=steps, progress=progress,
                                   desc=f"ddpg {self.case.name} seed {cfg.seed}")
            if self.online:
                result["pretrained_on"] = case.name
        for path in {p for p in (cfg.save_checkpoint, cached if cached and not checkpoint else None) if p}:
            save_checkpoint(path, agent_state=agent.state_dict(), config=cfg.to_dict(),
                            case=train_case, scaling=self.scaling.to_dict(),
                            key=cache_key if path == cached else None,
                            info={k: v for k, v in result.items() if k not in ("learning_curve", "loaded_checkpoint")},
                            learning_curve=result.get("learning_curve", []))
        self.policy = agent.numpy_policy()
        self.train_info = {**info, **result}
        self.agent = agent
        return self.train_info

    def _case_profile(self) -> str:
        """Which per-case entry of the profile configured the agent (recorded in the cell: a case
        the profile does not list gets the profile's defaults)."""
        from .config import CASE_PROFILES, PROFILE_ALIASES
        table = PROFILE_ALIASES.get(self.config.profile, self.config.profile)
        name = self.case.name
        if name in CASE_PROFILES.get(table, {}):
            return f"CASE_PROFILES[{table!r}][{name!r}]"
        return f"the {table!r} profile's defaults (no entry for case {name!r} in CASE_PROFILES[{table!r}])"

    def _load(self, agent: DDPGAgent, path: str, train_case: str, key: dict | None = None) -> dict[str, Any]:
        """Validate and load a checkpoint into ``agent`` (``ValueError`` with the reason); ``key``:
        what an agent-cache entry must have been saved under."""
        cfg = self.config
        payload = load_checkpoint(path, case=train_case, ns=self.scaling.ns, nu=self.scaling.nu,
                                  hidden=tuple(cfg.hidden), state_error=self.scaling.error, action_map=self.scaling.M,
                                  key=key)
        try:
            agent.load_state_dict(payload["agent"])
        except (KeyError, TypeError, RuntimeError) as exc:
            raise ValueError(f"DDPG checkpoint {path!r} is incomplete or does not fit: {exc}") from exc
        return payload

    def _train_case_name(self) -> str:
        """The case the agent is trained offline on (and its checkpoints are named by)."""
        return self.case.pretrain_case if self.config.variant == "pretrained" else self.case.name

    # --- closed loop ------------------------------------------------------------------------
    def reset(self) -> None:
        """Clear the run state.  An online run changes the agent (weights, Adam moments, replay
        memory, random streams): the first reset after ``prepare()`` keeps the prepared agent's
        state and every later one puts it back, so each run starts from the agent ``prepare()``
        made, whatever ran before (without it a second run of a short plant change differed from
        its first from step 0)."""
        if self.agent is None:
            raise RuntimeError("DDPGController.prepare() must run before reset()/act()")
        cfg = self.config
        self._pending: Measurement | None = None
        self._pending_extra: np.ndarray | None = None
        if self._law is not None:
            self._law.reset()
        if self.online:
            if self._prepared_state is None:
                self._prepared_state = self._agent_state()
            else:
                self._restore_agent(self._prepared_state)
            self.switch = LearningSwitch(self.case.eps, cfg.switch_window, cfg.switch_off, cfg.switch_on,
                                         cfg.switch_min_steps, enabled=cfg.learning_switch,
                                         statistic=cfg.switch_statistic, persist_on=cfg.switch_persist_on,
                                         persist_window=cfg.switch_persist_window,
                                         min_on_steps=cfg.switch_min_on_steps,
                                         probe_every=cfg.switch_probe_every, probe_abort=cfg.switch_probe_abort,
                                         probe_after_off=cfg.switch_probe_after_off,
                                         persist_outside=cfg.switch_persist_outside)
            self.agent.noise.reset()
            self._sigma0 = cfg.noise_sigma if cfg.online_noise_sigma is None else cfg.online_noise_sigma
            self.agent.noise.sigma = self._sigma0
            self._start_learning_phase()
            self._rollbacks = 0
            if cfg.switch_keep_best and not hasattr(self.agent.learner, "state_dict"):
                raise ValueError("switch_keep_best needs the fast implementation (its learner state is restored)")
            self._t_online = 0
            self._warmup_left = cfg.online_warmup_steps if cfg.variant == "online" else 0
            if cfg.variant == "pretrained":
                self.agent.reseed(stream=1)   # same online run whether trained here or loaded
                if cfg.online_fresh_replay:
                    self.agent.replay.clear()
            self._online_updates = 0
            self._online_stored = 0
            self._stored_at_relearn: int | None = None   # transitions stored when re-learning began
            self._learn_s = 0.0

    def _agent_state(self) -> dict[str, Any]:
        """What an online run changes in the agent: learner and replay memory (copies, from
        ``DDPGAgent.state_dict``), the update count, noise, and both random streams."""
        agent = self.agent
        return {"agent": agent.state_dict(), "torch_gen": agent.torch_gen.get_state(),
                "rng": copy.deepcopy(agent.rng)}

    def _restore_agent(self, state: dict[str, Any]) -> None:
        agent = self.agent
        agent.load_state_dict(state["agent"])          # copies into the agent's own tensors
        agent.torch_gen.set_state(state["torch_gen"])  # shared with the replay memory
        agent.rng = copy.deepcopy(state["rng"])
        agent.noise.rng = agent.rng
        self.policy = agent.refresh_policy(self.policy)

    def act(self, m: Measurement) -> np.ndarray:
        check_measurement(m, self.plant.ny, self.plant.nd if self.scaling.nd else None)
        law = self._law
        if not self.online:
            if law is None:
                return self.policy(m.y, m.y_sp, m.d if self.scaling.nd else None)
            u = self.policy(m.y, m.y_sp, m.d if self.scaling.nd else None, law.extra(m))
            law.record_input(u)
            return u
        sc = self.scaling
        extra = None if law is None else law.extra(m)
        if self._warmup_left > 0:
            u = sc.to_phys(self.agent.random_z())
        else:
            u = self.policy(m.y, m.y_sp, m.d if sc.nd else None, extra)
            if self.switch.learning:                                   # §8.7: noise only while learning
                self.agent.noise.sigma = self._online_sigma()
                u = u + sc.to_delta(self.agent.noise.sample())
        if law is not None:
            law.record_input(u)
        self._pending, self._pending_extra = m, extra                  # the transition is formed in observe()
        return u

    def observe(self, m_next: Measurement, u_applied: np.ndarray) -> None:
        if not self.online or self._pending is None:
            return
        t0 = time.perf_counter()
        cfg, sc, agent = self.config, self.scaling, self.agent
        m = self._pending
        y, y_sp = np.asarray(m.y, dtype=float), np.asarray(m.y_sp, dtype=float)
        s = sc.state(y, y_sp, m.d if sc.nd else None, self._pending_extra)
        # s' keeps the setpoint of s (Alg. 1 line 10: s' ← ⟨y_{t+1}, y_set⟩)
        s2 = sc.state(m_next.y, y_sp, m_next.d if sc.nd else None, None if self._law is None else self._law.peek())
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
            self._noise_steps += 1
            n = agent.learn(cfg.online_updates_per_step, recent=self._recent())
            self._online_updates += n
            if n:
                self.policy = agent.refresh_policy(self.policy)
        was_probing, probes = self.switch.probing, self.switch.probes_done
        if self.switch.update(m_next.y, y_sp) and not learning and not was_probing:
            self._stored_at_relearn = self._online_stored   # back on after a switch-off: re-learning starts
            self._start_learning_phase()
        if cfg.switch_keep_best and self.switch.probes_done > probes:
            self._keep_best(self.switch.last_probe)
        self._learn_s += time.perf_counter() - t0

    def _start_learning_phase(self) -> None:
        """The online run starts, or learning turns back on after a switch-off: exploration noise
        restarts its decay (``online_noise_decay``) and the best probed state is forgotten
        (``switch_keep_best``)."""
        self._noise_steps = 0                         # learning steps since exploration (re)started
        self._best_probe, self._best_state = float("inf"), None

    def _keep_best(self, probe: float) -> None:
        """``switch_keep_best``: remember the learner at its best probe since learning (re)started;
        after a worse probe, go back to it (the replay memory stays as it is)."""
        learner = self.agent.learner
        if probe < self._best_probe:
            self._best_probe, self._best_state = probe, learner.state_dict()
        elif self._best_state is not None and probe > self._best_probe:
            learner.load_state_dict(self._best_state)
            self.policy = self.agent.refresh_policy(self.policy)
            self._rollbacks += 1

    def _online_sigma(self) -> float:
        """The online OU σ: constant, or with ``online_noise_decay`` = N falling linearly from σ to
        ``online_noise_floor``·σ over the first N learning steps since the online run started or
        learning last turned back on after a switch-off (a failed probe does not restart it)."""
        cfg = self.config
        if cfg.online_noise_decay is None:
            return self._sigma0
        frac = max(cfg.online_noise_floor, 1.0 - self._noise_steps / cfg.online_noise_decay)
        return self._sigma0 * frac

    def _recent(self) -> int | None:
        """How many of the most recently stored transitions the online minibatches come from:
        ``online_recent`` (None: all), and with ``online_recent_since_relearn`` = N once learning has
        turned back on after a switch-off, only those stored since then (the last N if fewer)."""
        cfg = self.config
        if cfg.online_recent_since_relearn is None or self._stored_at_relearn is None:
            return cfg.online_recent
        since = max(cfg.online_recent_since_relearn, self._online_stored - self._stored_at_relearn)
        return since if cfg.online_recent is None else min(cfg.online_recent, since)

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
                "learning_at_end": float(self.switch.learning), "online_learn_s": self._learn_s,
                **({"switch_rollbacks": float(self._rollbacks)} if self.config.switch_keep_best else {})}

    def describe(self) -> dict[str, Any]:
        d = super().describe()
        d["config"] = self.config.to_dict()
        d["scaling"] = self.scaling.to_dict()
        d["reward"] = self.reward_name
        d["online"] = self.online
        return d

