"""Gain scheduling of the tuned PID: multipliers on each loop's gains within a verified stable range.

What an RL agent that *tunes* the PID acts on (the ``td3_pid_gains`` row; Lawrence, Forbes,
Loewen, Gopaluni et al., "Deep reinforcement learning with shallow controllers", Control
Engineering Practice 2022): per loop ``j`` two multipliers on the tuned gains,

    K_j = K_j⁰ · m_p,j        K_j/T_i,j = (K_j⁰/T_i,j⁰) · m_p,j · m_i,j        T_d,j = T_d,j⁰

each ``m = f_up^a`` for an action ``a ∈ [0, 1]`` and ``m = f_down^a`` for ``a ∈ [−1, 0]``: the
gains move at most a factor ``f_down`` down and ``f_up`` up from the tuned ones.  The law stays the ``pid`` row's (:mod:`controllers.pid.law`): its
integrator holds the input in input units, so a gain change moves the proportional and
derivative terms only, never the integral already accumulated — and with any positive
multipliers the loop keeps its integral action, so wherever it is stable it is offset-free.

The range: ``f_down`` is the largest factor ``≤ max_factor`` (bisection on its log, 12 steps) for
which every point of the grid ``{1/f_down, 1}^(2·nu)`` of frozen multipliers gives a stable
unsaturated closed loop with sensitivity peak ``Ms ≤ ms_max`` on every linear model of the PID's
own robustness check (the design linearisation and each tuning episode's operating point,
:func:`controllers.pid.tuning.robustness_models`); then ``f_up`` the same on the grid
``{1/f_down, 1, f_up}^(2·nu)``.  The tuned PID sits at ``Ms ≤ 1.7`` (its own bound), so with the
default ``ms_max = 2`` (gain margin ≥ 2, phase margin ≥ 29°) the gains can rise by less than they
can fall.  A frozen-gain check, as classical gain
scheduling uses: it bounds each fixed setting, not arbitrarily fast switching between them.
"""
from __future__ import annotations

import itertools
import math
from typing import Any, Sequence

import numpy as np

from .law import LoopGains
from .tuning import build_law, loop_analysis, robustness_models, tuning_episodes

__all__ = ["GainSchedule"]


class GainSchedule:
    """Multipliers on the gains of a prepared :class:`controllers.pid.PIDController` (module
    docstring): ``set(a)`` with ``a ∈ [−1, 1]^(2·nu)`` (the first ``nu`` entries scale the
    proportional gains, the last ``nu`` the integral gains) rewrites the loops' coefficients."""

    def __init__(self, pid: Any, max_factor: float = 2.0, ms_max: float = 2.0) -> None:
        if not (math.isfinite(max_factor) and max_factor > 1.0):
            raise ValueError(f"max_factor must be a finite number > 1, got {max_factor!r}")
        if not (math.isfinite(ms_max) and ms_max > 1.0):
            raise ValueError(f"ms_max must be a finite number > 1, got {ms_max!r}")
        pid.prepare()
        self.pid = pid
        self.tuned = pid.tuned
        self.loops = pid._law.loops
        self.base = tuple(loop.gains for loop in self.loops)
        self.nu = len(self.loops)
        self.ms_max = float(ms_max)
        self.factor_down, self.factor_up, self.checked = self._stable_range(float(max_factor))
        self._log_down, self._log_up = math.log(self.factor_down), math.log(self.factor_up)
        self._coef = [(loop.kp, loop.bi, loop.bd) for loop in self.loops]

    def gains(self, mult_p: Sequence[float], mult_i: Sequence[float]) -> list[LoopGains]:
        return [LoopGains(g.kp * mp, g.ti / mi, g.td) for g, mp, mi in zip(self.base, mult_p, mult_i)]

    def _stable_range(self, max_factor: float) -> tuple[float, float, dict[str, Any]]:
        pid, plant = self.pid, self.pid.plant
        op = self.tuned.operating_point
        d = np.asarray(op["d"], dtype=float) if plant.nd else None
        lm = plant.linearize(np.asarray(op["x"]), np.asarray(op["u"]), d)
        models, responses = robustness_models(plant, lm, tuning_episodes(pid.case, pid.config))
        static = pid._law.static

        def worst(levels: tuple[float, ...]) -> tuple[float, float]:
            rho = ms = 0.0
            for corner in itertools.product(levels, repeat=2 * self.nu):
                law = build_law(self.gains(corner[:self.nu], corner[self.nu:]), self.tuned.pairing, plant, static,
                                pid.config)
                r, m = loop_analysis(models, law.loops, self.tuned.pairing, responses)
                rho, ms = max(rho, r), max(ms, m)
            return rho, ms

        def largest(levels_at) -> float:
            def ok(f: float) -> bool:
                rho, ms = worst(levels_at(f))
                return rho < 1.0 and ms <= self.ms_max
            if ok(max_factor):
                return max_factor
            lo, hi = 0.0, math.log(max_factor)     # f = 1 is the tuned PID (Ms ≤ its own ms_max)
            for _ in range(12):
                mid = 0.5 * (lo + hi)
                lo, hi = (mid, hi) if ok(math.exp(mid)) else (lo, mid)
            return math.exp(lo)

        f_down = largest(lambda f: (1.0 / f, 1.0))
        f_up = largest(lambda f: (1.0 / f_down, 1.0, f))
        rho, ms = worst((1.0 / f_down, 1.0, f_up))
        return f_down, f_up, {"factor_down": f_down, "factor_up": f_up, "max_factor": max_factor,
                              "ms_max": self.ms_max, "worst_ms": ms, "worst_spectral_radius": rho,
                              "models": len(models), "grid": 3 ** (2 * self.nu)}

    def multipliers(self, a: np.ndarray) -> np.ndarray:
        """``f_up^a`` where ``a > 0``, ``f_down^a`` elsewhere (``a`` clipped to [−1, 1])."""
        a = np.clip(np.asarray(a, dtype=float), -1.0, 1.0)
        return np.exp(a * np.where(a > 0.0, self._log_up, self._log_down))

    def set(self, a: np.ndarray) -> None:
        """:meth:`multipliers` of ``a`` on the loops' coefficients."""
        m = self.multipliers(a).tolist()
        for j, (loop, (kp, bi, bd)) in enumerate(zip(self.loops, self._coef)):
            mp = m[j]
            loop.kp, loop.bi, loop.bd = kp * mp, bi * mp * m[self.nu + j], bd * mp

    def restore(self) -> None:
        """The tuned gains again."""
        for loop, (kp, bi, bd) in zip(self.loops, self._coef):
            loop.kp, loop.bi, loop.bd = kp, bi, bd
