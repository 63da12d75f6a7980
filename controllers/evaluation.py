"""Learners compared at equal environment steps: the fixed development episodes every learner's
deterministic policy is scored on while it trains.

At each of :data:`BUDGET_MARKS` that a training run reaches, the learner's current deterministic
policy (no exploration noise, its offset-free law included) runs :data:`EPISODES` episodes of the
case's *training* sampler drawn from :data:`SEED` — the same episodes for every learner, never the
evaluation scenario or a stress scenario — on the nominal plant, each for the full episode length
without the early end, and scores the mean over episodes of ``mean |y − y_sp|/ε`` over each
episode's last :data:`TAIL` of steps (the offset the policy leaves, in ε; worst output).  The
training records carry the curve as ``budget_curve``: ``[{"step", "offset_over_eps"}]``, and
:func:`protocol` as ``budget_protocol``.  The
evaluation draws no random numbers of the learner, so training is the same with or without it.
"""
from __future__ import annotations

from typing import Any, Callable

import numpy as np

from .base import Measurement

__all__ = ["BUDGET_MARKS", "EPISODES", "SEED", "TAIL", "marks_within", "score_policy", "protocol"]

#: environment steps at which a training run scores its policy (those it reaches)
BUDGET_MARKS = (5_000, 12_000, 20_000, 50_000, 150_000, 250_000)
#: the fixed development episodes: how many, from which seed of the training sampler
EPISODES, SEED = 10, 31_415
#: the scored tail of each episode (fraction of its steps)
TAIL = 0.2


def protocol() -> dict[str, Any]:
    """What the curves are scored on (recorded with them as ``budget_protocol``)."""
    return {"episodes": EPISODES, "seed": SEED, "tail": TAIL, "marks": list(BUDGET_MARKS)}


def marks_within(steps: int) -> list[int]:
    """The marks a run of ``steps`` environment steps reaches."""
    return [m for m in BUDGET_MARKS if m <= steps]


def score_policy(case: Any, act: Callable[[Measurement], np.ndarray], reset: Callable[[], None]) -> float:
    """The module docstring's score of the policy ``act`` (``reset()`` before each episode)."""
    from plants.env import ProcessControlEnv

    from .shaping import measurement
    env = ProcessControlEnv(case, mode="train", hold_steps=10 ** 9)
    plant, ny = case.plant, case.plant.ny
    obs, info = env.reset(seed=SEED)
    tails = []
    for _ in range(EPISODES):
        reset()
        errs = []
        done = False
        while not done:
            u = act(measurement(obs, info, ny))
            obs, _, term, trunc, info = env.step(np.clip(u, plant.u_min, plant.u_max))
            errs.append(float(np.max(np.abs(obs[:ny] - obs[ny:2 * ny]) / env.eps)))
            done = term or trunc
        k = max(1, int(round(len(errs) * TAIL)))
        tails.append(float(np.mean(errs[-k:])))
        obs, info = env.reset()
    return float(np.mean(tails))
