"""Online SB3: an agent that keeps learning through SB3's own ``learn`` loop during the scored run.

On a case with plant changes (``plant_change``) and ``SB3Config(online=True)`` the controller
deploys the model trained offline on the pretrain case (the siso model of the same seed) and
continues ``model.learn`` on the scored trajectory itself: SB3 owns its loop — action noise,
replay buffer, ``train_freq`` and gradient steps, exactly as in offline training — and the bench
owns the plant.  The two meet in :class:`BridgeEnv`, a gymnasium environment whose ``step`` hands
the action to the bench and returns the bench's next measurement; ``learn`` runs in a helper
thread and every hand-over is synchronous (one side waits while the other runs), so the run is as
deterministic as offline training.

Per sample: ``act(m)`` gives the thread the measurement and waits for its action (SB3's
``predict`` with its action noise: the *act* time); ``observe(m′)`` gives it the next observation
and the eq. 17 reward and waits until SB3 has stored the transition and run its gradient steps
(the *learn* time, the moment SB3's next rollout starts).  ``learn`` runs with
``reset_num_timesteps=False``, so SB3's random warm-up (``learning_starts``) is not repeated and
the run continues the same learner; the replay buffer starts empty (SB3 does
not save it with the model).  No episode ends inside the run (a continuing task, like the
paper's online DDPG).  Each run starts from the offline model again (kept as SB3 zip bytes) with
SB3 seeded by the configuration's seed.
"""
from __future__ import annotations

import io
import queue
import threading
from typing import Any

import gymnasium as gym
import numpy as np

__all__ = ["OnlineLearner", "BridgeEnv"]

_STOP = object()


class _Stopped(Exception):
    """Raised inside SB3's loop when the bench ends a run early (a new run, or the controller closes)."""


class BridgeEnv(gym.Env):
    """The bench's plant as SB3 sees it during an online run (module docstring)."""

    def __init__(self, observation_space: gym.Space, action_space: gym.Space) -> None:
        self.observation_space, self.action_space = observation_space, action_space
        self.to_env: queue.Queue = queue.Queue()
        self.to_bench: queue.Queue = queue.Queue()

    def _next(self) -> tuple[np.ndarray, float]:
        item = self.to_env.get()
        if item is _STOP:
            raise _Stopped
        return item

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        obs, _ = self._next()
        return obs, {}

    def step(self, action):
        self.to_bench.put(("action", np.array(action, dtype=float)))
        obs, reward = self._next()
        return obs, float(reward), False, False, {}


class OnlineLearner:
    """One online run of an SB3 model at a time (module docstring)."""

    #: the ``total_timesteps`` given to ``learn``: more than any run; a run ends when the bench stops
    #: calling (the thread then waits at its next hand-over until :meth:`close` or the next :meth:`start`)
    MAX_STEPS = 10 ** 9

    def __init__(self, model: Any, cfg: Any, reward: Any, eps: np.ndarray, c: float) -> None:
        buf = io.BytesIO()
        model.save(buf)
        self._zip = buf.getvalue()
        self.cfg = cfg
        self.observation_space, self.action_space = model.observation_space, model.action_space
        self._reward, self._eps, self._c = reward, np.asarray(eps, dtype=float), float(c)
        self._thread: threading.Thread | None = None
        self._env: BridgeEnv | None = None
        self.model: Any = None
        self.updates = 0

    # --- the run -----------------------------------------------------------------------------
    def start(self) -> None:
        """A fresh run from the offline model (an unfinished earlier run is stopped first)."""
        self.close()
        from .config import algorithm_class
        model = algorithm_class(self.cfg.algo).load(io.BytesIO(self._zip), device="cpu")
        if self.cfg.matmul == "portable":
            from .portable import portable
            portable(model.policy)
        env = BridgeEnv(self.observation_space, self.action_space)
        model.set_env(env)
        model.set_random_seed(self.cfg.seed)
        self.model, self._env, self._first = model, env, True
        self._updates0 = int(getattr(model, "_n_updates", 0))
        self._thread = threading.Thread(target=self._learn, name="sb3-online", daemon=True)
        self._thread.start()

    def _learn(self) -> None:
        import torch
        from stable_baselines3.common.callbacks import BaseCallback
        env = self._env

        class Signals(BaseCallback):
            def _on_rollout_start(self) -> None:      # SB3 has run its gradient steps of the last sample
                env.to_bench.put(("trained", None))

            def _on_step(self) -> bool:
                return True

        torch.set_num_threads(1)
        try:
            self.model.learn(total_timesteps=self.MAX_STEPS, callback=Signals(), reset_num_timesteps=False)
            env.to_bench.put(("error", RuntimeError(f"the run went past {self.MAX_STEPS} steps")))
        except _Stopped:
            pass
        except BaseException as exc:   # reported to the bench in its next hand-over
            env.to_bench.put(("error", exc))

    def _wait(self, wanted: tuple[str, ...]) -> Any:
        while True:
            kind, value = self._env.to_bench.get()
            if kind == "error":
                raise RuntimeError(f"online SB3 learning failed: {type(value).__name__}: {value}") from value
            if kind in wanted:
                return kind, value

    def act(self, obs: np.ndarray) -> np.ndarray:
        """SB3's next action (in its action space) for observation ``obs``."""
        if self._env is None:
            raise RuntimeError("OnlineLearner.start() must run before act()")
        if self._first:
            self._env.to_env.put((obs, 0.0))
            self._first = False
        return self._wait(("action",))[1]

    def observe(self, y: np.ndarray, y_next: np.ndarray, y_sp: np.ndarray, obs_next: np.ndarray) -> None:
        """The transition's next observation and its reward; returns once SB3 has learned from it."""
        r = self._reward(np.asarray(y, dtype=float), np.asarray(y_next, dtype=float), np.asarray(y_sp, dtype=float),
                         self._eps, self._c)
        self._env.to_env.put((obs_next, r))
        self._wait(("trained",))
        self.updates = int(getattr(self.model, "_n_updates", 0)) - self._updates0

    def close(self) -> None:
        """Stop a run that has not finished (its thread leaves SB3's loop at the next hand-over)."""
        if self._thread is not None and self._thread.is_alive():
            self._env.to_env.put(_STOP)
            self._thread.join(timeout=60)
        self._thread = None
