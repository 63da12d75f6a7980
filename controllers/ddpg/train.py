"""Offline training on the case's training episodes (Algorithm 1; §4, §8.1).

Episodes come from ``plants.ProcessControlEnv(case, mode="train")``, i.e. from
``case.sample_training_episode``: a random setpoint from the case's range, a randomised initial
output (and, for the coil, a fresh disturbance walk); an episode ends after 200 steps or once
every output has stayed within ε for 5 steps (§8.1).  The evaluation scenario is never used.

Per env step: ``a = μ(s) + N`` (OU noise, reset each episode) — or a uniform random action
during the first ``warmup_steps`` (Table 1) —, the plant clips it to the bounds (§9.2), the
transition with the *applied* action is stored (§8.5 filter), then ``updates_per_step``
minibatch updates (none during the warm-up).  Every transition bootstraps: neither episode end
is a termination of the plant.
"""
from __future__ import annotations

import time
from typing import Any

import numpy as np

from ..shaping import measurement
from .agent import DDPGAgent

__all__ = ["train_offline", "validate", "noise_sigma_at", "SELECT_SEED"]

#: Seed of the fixed training episodes that checkpoint selection (``select_every``) scores on; the
#: diagnostic validation (``validate_every``) draws a held-out set (``DDPGConfig.validate_seed``).
SELECT_SEED = 12345


def noise_sigma_at(cfg, step: int, steps: int) -> float:
    """Exploration σ at env step ``step`` of ``steps``: ``cfg.noise_sigma`` (Table 1), or with
    ``cfg.noise_sigma_final`` linear from ``noise_sigma`` at the end of the warm-up to
    ``noise_sigma_final`` at the last step."""
    if cfg.noise_sigma_final is None:
        return cfg.noise_sigma
    span = max(1, steps - cfg.warmup_steps)
    frac = min(1.0, max(0.0, (step - cfg.warmup_steps) / span))
    return cfg.noise_sigma + (cfg.noise_sigma_final - cfg.noise_sigma) * frac


def make_law(case, cfg):
    """The offset-free law of ``cfg`` (``integral``: :class:`controllers.shaping.IntegralObservation`), or None."""
    if cfg.integral is None:
        return None
    from ..shaping import IntegralObservation
    return IntegralObservation(case, cfg.integral)


class _States:
    """Normalised states of an environment's observations, with the law's entries appended."""

    def __init__(self, scaling, law) -> None:
        self.sc, self.law = scaling, law

    def reset(self, obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        if self.law is not None:
            self.law.reset()
        return self.next(obs, info)

    def next(self, obs: np.ndarray, info: dict[str, Any], u_applied: np.ndarray | None = None) -> np.ndarray:
        """The state after a step that applied ``u_applied`` (None: an episode's first state)."""
        if self.law is None:
            return self.sc.obs(obs)
        if u_applied is not None:
            self.law.record_input(u_applied)
        return self.sc.obs(np.concatenate([obs, self.law.extra(measurement(obs, info, self.sc.ny))]))


def _make_env(case, cfg, reward: str):
    """The training environment; with ``randomize_gain``/``randomize_time`` each episode's plant is
    a random variation of the nominal one (domain randomisation; training episodes only)."""
    from plants.env import ProcessControlEnv
    sampler = None
    if cfg.randomize_gain or cfg.randomize_time:
        nominal = case.plant

        def sampler(rng):
            return nominal.randomized(rng, cfg.randomize_gain, cfg.randomize_time)
    return ProcessControlEnv(case, mode="train", reward=reward, c=cfg.reward_c,
                             include_disturbances=cfg.include_disturbances,
                             max_steps=cfg.episode_steps, hold_steps=cfg.hold_steps, plant_sampler=sampler)


def validate(agent: DDPGAgent, case, cfg, reward: str, episodes: int = 10, seed: int = SELECT_SEED) -> dict[str, float]:
    """Deterministic policy on ``episodes`` fresh *training* episodes (fixed validation seed,
    never the evaluation scenario), run for the full episode length without early end: mean
    |e|/ε over each episode's last 20 % steps and the fraction of episodes ending within ε."""
    env = _make_env(case, cfg, reward)
    env.hold_steps = 10 ** 9  # run the whole episode
    pol = agent.numpy_policy()
    sc = agent.scaling
    ny = sc.ny
    law = make_law(case, cfg)
    tails, inside = [], []
    obs, info = env.reset(seed=seed)
    if law is not None:
        law.reset()
    for _ in range(episodes):
        errs = []
        done = False
        while not done:
            y, ysp = obs[:ny], obs[ny:2 * ny]
            extra = None if law is None else law.extra(measurement(obs, info, ny))
            u = pol(y, ysp, obs[2 * ny:2 * ny + sc.nd] if sc.nd else None, extra)
            obs, _, term, trunc, info = env.step(np.clip(u, env.case.plant.u_min, env.case.plant.u_max))
            if law is not None:
                law.record_input(info["u_applied"])
            errs.append(np.max(np.abs(obs[:ny] - obs[ny:2 * ny]) / env.eps))
            done = term or trunc
        k = max(1, len(errs) // 5)
        tails.append(float(np.mean(errs[-k:])))
        inside.append(float(errs[-1] <= 1.0))
        obs, info = env.reset()
        if law is not None:
            law.reset()
    return {"val_tail_err_over_eps": float(np.mean(tails)), "val_frac_within_eps": float(np.mean(inside))}


def train_offline(agent: DDPGAgent, case, cfg, reward: str, *, steps: int | None = None, progress: bool = False,
                  desc: str | None = None) -> dict[str, Any]:
    """Train ``agent`` for ``steps`` env steps (default ``cfg.train_steps``, warm-up included).

    Returns ``{"train_steps", "train_s", "updates", "episodes", "learning_curve": [...],
    "validation": [...]}``; each learning-curve entry is one episode: ``{"episode", "step"
    (env steps at its end), "return", "mean_abs_e" (mean over outputs and steps of |y − y_sp|),
    "length", "warmup"}``; each validation entry (every ``cfg.validate_every`` steps after the warm-up)
    scores the deterministic actor on ``cfg.validate_episodes`` training episodes drawn with
    ``cfg.validate_seed`` (default: the held-out set, not the selection set).

    With ``cfg.select_every`` also ``"selection"`` (step, score on ``cfg.select_episodes`` episodes
    of the selection set ``SELECT_SEED``; every ``select_every`` steps after the warm-up and at the
    last step), ``"selected_step"`` and ``"selected_val_tail_err_over_eps"`` (the minimum: biased
    low as an estimate; the held-out validation is the unbiased one): the agent ends with the
    networks of that step.  A non-finite score never wins; if every score is non-finite training
    fails with an error.  ``train_s`` includes the scoring time.

    ``budget_curve``: the current actor scored at every :data:`controllers.evaluation.BUDGET_MARKS`
    step the run reaches (:func:`budget_score`; draws none of the agent's random numbers)."""
    steps = cfg.train_steps if steps is None else steps
    if cfg.select_every and not hasattr(agent.learner, "state_dict"):
        raise ValueError("select_every needs the fast implementation (the reference one has no state_dict)")
    env = _make_env(case, cfg, reward)
    sc = agent.scaling
    ny = sc.ny
    states = _States(sc, make_law(case, cfg))
    obs, info = env.reset(seed=agent.env_seed)
    s = states.reset(obs, info)
    agent.noise.reset()
    curve: list[dict[str, Any]] = []
    vals: list[dict[str, Any]] = []
    ep_ret, ep_err, ep_len = 0.0, 0.0, 0
    t0 = time.perf_counter()
    bar = None
    if progress:
        from tqdm.auto import tqdm
        bar = tqdm(total=steps, desc=desc or f"ddpg {case.name}", unit="step", mininterval=1.0, leave=False)
    step = 0
    anneal = cfg.noise_sigma_final is not None
    selection: list[dict[str, Any]] = []
    best: tuple[float, int, dict] | None = None   # (score, step, learner state) of the best actor so far
    from ..evaluation import marks_within, protocol as budget_protocol
    marks = set(marks_within(steps))
    budget: list[dict[str, Any]] = []
    for step in range(1, steps + 1):
        warm = step <= cfg.warmup_steps
        if anneal and not warm:
            agent.noise.sigma = noise_sigma_at(cfg, step, steps)
        z = agent.random_z() if warm else agent.policy_z(s) + agent.noise.sample()
        obs2, r, term, trunc, info = env.step(sc.to_phys(z))
        s2 = states.next(obs2, info, info["u_applied"])
        agent.store(s, sc.to_norm(info["u_applied"]), r, s2)
        if not warm:
            agent.learn(cfg.updates_per_step)
        ep_ret += r
        ep_err += float(np.mean(np.abs(obs2[:ny] - obs2[ny:2 * ny])))
        ep_len += 1
        s = s2
        if term or trunc:
            curve.append({"episode": len(curve) + 1, "step": step, "return": ep_ret, "mean_abs_e": ep_err / ep_len,
                          "length": ep_len, "warmup": warm})
            if bar is not None and len(curve) % 10 == 0:
                recent = curve[-20:]
                bar.set_postfix(ret=f"{np.mean([c['return'] for c in recent]):.1f}",
                                abs_e=f"{np.mean([c['mean_abs_e'] for c in recent]):.3f}", refresh=False)
            obs, info = env.reset()
            s = states.reset(obs, info)
            agent.noise.reset()
            ep_ret, ep_err, ep_len = 0.0, 0.0, 0
        if bar is not None and step % 500 == 0:
            bar.update(500)
        if cfg.validate_every and step % cfg.validate_every == 0 and not warm:
            v = validate(agent, case, cfg, reward, episodes=cfg.validate_episodes, seed=cfg.validate_seed)
            v["step"] = step
            vals.append(v)
        if step in marks:
            budget.append({"step": step, "offset_over_eps": budget_score(agent, case, cfg)})
        if cfg.select_every and step % cfg.select_every == 0 and not warm:
            best = _score_checkpoint(agent, case, cfg, reward, step, selection, best)
        if cfg.max_train_seconds is not None and time.perf_counter() - t0 > cfg.max_train_seconds:
            break
    if cfg.select_every and step > cfg.warmup_steps and (not selection or selection[-1]["step"] != step):
        best = _score_checkpoint(agent, case, cfg, reward, step, selection, best)   # the last networks compete too
    if bar is not None:
        bar.close()
    out = {"train_steps": step, "train_s": time.perf_counter() - t0, "updates": agent.updates,
           "episodes": len(curve), "learning_curve": curve, "validation": vals,
           "replay_size": len(agent.replay), "replay_filtered": agent.replay.n_filtered, "budget_curve": budget,
           "budget_protocol": budget_protocol()}
    if cfg.select_every:
        if selection and best is None:
            raise RuntimeError(f"checkpoint selection: every score was non-finite ({selection})")
        if best is not None:
            # the networks, their Adam moments and the learner's own update/Adam step counts of the
            # best score; the replay memory, the noise state and ``agent.updates`` (the count the
            # run reports) stay those of the last step
            agent.learner.load_state_dict(best[2])
        out.update({"selection": selection, "selected_step": None if best is None else best[1],
                    "selected_val_tail_err_over_eps": None if best is None else best[0]})
    return out


def budget_score(agent: DDPGAgent, case, cfg) -> float:
    """The current deterministic actor (its law included) on the fixed development episodes of
    :mod:`controllers.evaluation` — the score every learner gets at the same step counts."""
    from ..evaluation import score_policy
    pol, sc, law = agent.numpy_policy(), agent.scaling, make_law(case, cfg)

    def act(m):
        d = m.d if sc.nd else None
        if law is None:
            return pol(m.y, m.y_sp, d)
        u = pol(m.y, m.y_sp, d, law.extra(m))
        law.record_input(u)
        return u
    return score_policy(case, act, law.reset if law is not None else lambda: None)


def _score_checkpoint(agent: DDPGAgent, case, cfg, reward: str, step: int, selection: list,
                      best: tuple[float, int, dict] | None) -> tuple[float, int, dict] | None:
    """Score the current actor on the selection set, record it, and return the new best
    (score, step, learner state copy); a non-finite score is recorded but never best."""
    score = validate(agent, case, cfg, reward, episodes=cfg.select_episodes, seed=SELECT_SEED)["val_tail_err_over_eps"]
    selection.append({"step": step, "val_tail_err_over_eps": score})
    if np.isfinite(score) and (best is None or score < best[0]):
        return score, step, agent.learner.state_dict()   # copies
    return best
