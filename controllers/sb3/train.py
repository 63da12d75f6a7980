"""Training an SB3 agent on a case's training episodes, and the run's model cache.

The environment is ``plants.ProcessControlEnv(case, mode="train", normalize_actions=True, …)``
(wrapped in SB3's ``Monitor`` for the learning curve; with an offset-free formulation in
:class:`controllers.shaping.ShapedEnv` first): the case's training sampler, the 200-step
episodes with the §8.1 early end, eq. 17 and ``⟨y, y_sp[, d]⟩`` — see :mod:`controllers.sb3.config`.
SB3 is seeded with the configuration's seed and trains on one torch thread (restored afterwards);
the evaluation scenario is never used.

Cache entries (``cache_dir``): ``<key>.zip`` (SB3's ``model.save``) and ``<key>.json`` (the
training record, the learning curve and the SHA-256 of the zip), written atomically, the JSON
last; an entry is used only when the JSON parses and the zip matches its checksum — otherwise
it is moved aside (``.invalid.<time>.<pid>``) and the model trained again.  Training a key holds
an advisory lock on ``<key>.lock``, so two processes that need the same model (a siso cell and a
plant_change cell of the same seed) train it once.
"""
from __future__ import annotations

import contextlib
import hashlib
import json
import os
import sys
import time
from typing import Any, Iterator

import numpy as np

from .config import SB3Config, algorithm_class, changes_from_sb3_defaults

__all__ = ["make_train_env", "train_model", "load_cached", "save_cached", "cache_lock"]


def make_shaping(case: Any, cfg: SB3Config) -> Any:
    """The law between agent and plant that ``cfg`` names (:mod:`controllers.shaping`), or None."""
    from .. import shaping
    if cfg.residual is not None:
        return shaping.ResidualPID(case, cfg.residual)
    if cfg.integral is not None:
        return shaping.IntegralObservation(case, cfg.integral)
    if cfg.pid_gains is not None:
        return shaping.PIDGains(case, cfg.pid_gains)
    return None


def make_train_env(case: Any, cfg: SB3Config):
    """The training environment for ``case`` with ``cfg``'s action, reward and state options (with
    ``residual``, ``integral`` or ``pid_gains``: wrapped in :class:`controllers.shaping.ShapedEnv`;
    with ``randomize_gain``/``randomize_time``: each episode's plant a random variation of the
    nominal one)."""
    from plants.env import ProcessControlEnv
    law = make_shaping(case, cfg)
    sampler = None
    if cfg.randomize_gain or cfg.randomize_time:
        nominal = case.plant

        def sampler(rng):
            return nominal.randomized(rng, cfg.randomize_gain, cfg.randomize_time)
    env = ProcessControlEnv(case, mode="train", normalize_actions=cfg.normalize_actions and law is None,
                            reward=cfg.reward, c=cfg.reward_c, include_disturbances=cfg.include_disturbances,
                            max_steps=cfg.episode_steps, hold_steps=cfg.hold_steps, plant_sampler=sampler,
                            include_state=cfg.observe_state)
    if law is None:
        return env
    from ..shaping import ShapedEnv
    return ShapedEnv(env, law)


def env_settings(env: Any) -> dict[str, Any]:
    """The resolved settings of a training environment (part of the training key and record)."""
    base = env.unwrapped
    law = getattr(env, "law", None)
    out = {"reward": base.reward_name, "reward_c": base.c, "include_disturbances": bool(base.include_d),
           "episode_steps": base.max_steps, "hold_steps": base.hold_steps, "eps": np.asarray(base.eps).tolist(),
           "normalize_actions": bool(base.normalize_actions) or law is not None}
    if base.include_state:      # keyed only when set: the keys of models trained before the option stay
        out["include_state"] = True
    if law is not None:
        out.update(law.settings())
    return out


def build_model(cfg: SB3Config, env: Any):
    """An untrained SB3 model: SB3's defaults except ``changes_from_sb3_defaults(cfg)``; with
    ``matmul="portable"`` (the default) its linear layers run on the portable products
    (:mod:`controllers.sb3.portable`)."""
    cls = algorithm_class(cfg.algo)
    kwargs: dict[str, Any] = {"policy_kwargs": cfg.policy_kwargs(), "seed": cfg.seed, "device": "cpu", "verbose": 0}
    if cfg.noise_sigma is not None:
        from stable_baselines3.common.noise import NormalActionNoise
        n = env.action_space.shape[0]
        kwargs["action_noise"] = NormalActionNoise(np.zeros(n), cfg.noise_sigma * np.ones(n))
    model = cls("MlpPolicy", env, **kwargs)
    if cfg.matmul == "portable":
        from .portable import portable
        portable(model.policy)
    return model


def train_model(case: Any, cfg: SB3Config, steps: int, *, progress: bool = False, desc: str = "sb3",
                score: Any = None):
    """Train a new model for ``steps`` env steps on ``case``'s training episodes.

    Returns ``(model, record)``; the record holds ``train_steps`` (SB3's ``num_timesteps``: PPO
    and A2C round up to whole rollouts), ``train_s``, ``updates``, ``episodes`` and
    ``learning_curve`` (one entry per finished episode: ``episode``, ``step`` at its end,
    ``return``, ``length``); with ``score`` (``score(model) -> float``, the deterministic policy on
    the fixed development episodes of :mod:`controllers.evaluation`) also ``budget_curve``."""
    import torch
    from stable_baselines3.common.monitor import Monitor
    env = make_train_env(case, cfg)
    settings = env_settings(env)
    monitor = Monitor(env)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        model = build_model(cfg, monitor)
        bar = _ProgressCallback(steps, desc) if progress else None
        marks = _MarksCallback(score) if score is not None else None
        callbacks = [c for c in (bar, marks) if c is not None]
        t0 = time.perf_counter()
        c0 = time.process_time()
        model.learn(total_timesteps=steps, callback=callbacks or None)
        train_s, cpu_s = time.perf_counter() - t0, time.process_time() - c0
        if bar is not None:
            bar.close()
    finally:
        torch.set_num_threads(threads)
    returns, lengths = monitor.get_episode_rewards(), monitor.get_episode_lengths()
    ends = np.cumsum(lengths).tolist() if lengths else []
    curve = [{"episode": i + 1, "step": int(ends[i]), "return": float(r), "length": int(n)}
             for i, (r, n) in enumerate(zip(returns, lengths))]
    record = {"algo": cfg.algo, "trained_on": case.name, "train_steps": int(model.num_timesteps),
              "train_s": train_s, "train_cpu_s": cpu_s, "steps_per_s": model.num_timesteps / max(train_s, 1e-9),
              "updates": int(getattr(model, "_n_updates", 0)), "episodes": len(curve), "env": settings,
              "changes_from_sb3_defaults": changes_from_sb3_defaults(cfg), "learning_curve": curve}
    if marks is not None:
        from ..evaluation import protocol
        record["budget_curve"], record["budget_protocol"] = marks.curve, protocol()
    return model, record


class _MarksCallback:
    """Scores the policy at every :data:`controllers.evaluation.BUDGET_MARKS` step the run reaches
    (the time it takes is inside ``train_s``)."""

    def __new__(cls, score: Any):
        from stable_baselines3.common.callbacks import BaseCallback

        from ..evaluation import BUDGET_MARKS

        class Marks(BaseCallback):
            def __init__(self) -> None:
                super().__init__()
                self.curve: list[dict[str, float]] = []

            def _on_step(self) -> bool:
                if self.num_timesteps in BUDGET_MARKS:
                    self.curve.append({"step": int(self.num_timesteps), "offset_over_eps": score(self.model)})
                return True

        return Marks()


class _ProgressCallback:
    """A tqdm bar over the env steps (``prepare(progress=True)``)."""

    def __new__(cls, total: int, desc: str):
        from stable_baselines3.common.callbacks import BaseCallback
        from tqdm.auto import tqdm

        class Bar(BaseCallback):
            def __init__(self) -> None:
                super().__init__()
                self.bar = tqdm(total=total, desc=desc, unit="step", mininterval=1.0, leave=False)

            def _on_step(self) -> bool:
                if self.num_timesteps % 500 == 0:
                    self.bar.update(500)
                return True

            def close(self) -> None:
                self.bar.close()

        return Bar()


# --- the run's model cache ---------------------------------------------------------------------

def _sha256(path: str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


@contextlib.contextmanager
def cache_lock(cache_dir: str, key: str) -> Iterator[None]:
    """Hold an advisory lock on ``<key>.lock`` (released by the kernel on any exit)."""
    os.makedirs(cache_dir, exist_ok=True)
    path = os.path.join(cache_dir, key + ".lock")
    with open(path, "a") as fh:
        try:
            import fcntl
            fcntl.flock(fh, fcntl.LOCK_EX)
        except (ImportError, OSError):   # no advisory locks here: at worst both train the same model
            pass
        yield


def load_cached(cache_dir: str, key: str, cfg: SB3Config, who: str):
    """``(model, record)`` from the cache, or ``None`` (absent, or a bad entry, which is moved aside)."""
    zpath, jpath = (os.path.join(cache_dir, key + ext) for ext in (".zip", ".json"))
    if not os.path.isfile(jpath):
        return None
    try:
        with open(jpath, encoding="utf-8") as fh:
            meta = json.load(fh)
        if not isinstance(meta, dict) or not isinstance(meta.get("record"), dict):
            raise ValueError("its record is missing or not an object")
        if meta.get("key") != key or meta.get("sha256") != _sha256(zpath):
            raise ValueError("its zip does not match the recorded SHA-256")
        if meta.get("record_sha256") != _record_hash(key, meta["record"]):
            raise ValueError("its record does not match the recorded SHA-256")
        model = algorithm_class(cfg.algo).load(zpath, device="cpu")
        if cfg.matmul == "portable":
            from .portable import portable
            portable(model.policy)
    except Exception as exc:   # any bad entry: set aside, train again (never fatal)
        stamp = f".invalid.{time.strftime('%Y%m%dT%H%M%S')}.{os.getpid()}"
        for p in (zpath, jpath):
            if os.path.exists(p):
                os.replace(p, p + stamp)
        print(f"{who}: cached model {key} unusable ({type(exc).__name__}: {exc}); moved aside, training again",
              file=sys.stderr)
        return None
    record = dict(meta["record"])
    record["loaded_from"] = zpath
    return model, record


def _record_hash(key: str, record: dict[str, Any]) -> str:
    """SHA-256 of a cache entry's key and record (canonical JSON): an edited record, or one copied
    from another key, does not load."""
    blob = json.dumps({"key": key, "record": record}, sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()


def save_cached(cache_dir: str, key: str, model: Any, record: dict[str, Any]) -> str:
    """Write ``<key>.zip`` and then ``<key>.json`` atomically; returns the zip's path."""
    os.makedirs(cache_dir, exist_ok=True)
    zpath, jpath = (os.path.join(cache_dir, key + ext) for ext in (".zip", ".json"))
    tmp = f"{zpath}.tmp.{os.getpid()}"
    with open(tmp, "wb") as fh:
        model.save(fh)
    os.replace(tmp, zpath)
    meta = {"key": key, "sha256": _sha256(zpath), "record": record, "record_sha256": _record_hash(key, record)}
    tmp = f"{jpath}.tmp.{os.getpid()}"
    with open(tmp, "w", encoding="utf-8") as fh:
        json.dump(meta, fh)
    os.replace(tmp, jpath)
    return zpath
