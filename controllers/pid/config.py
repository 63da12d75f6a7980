"""Configuration of the ``pid`` controller (the procedure it parameterises: :mod:`controllers.pid`)."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["PIDConfig", "DERIVATIVE_CHOICES"]

#: allowed values of :attr:`PIDConfig.derivative`
DERIVATIVE_CHOICES = ("auto", "on", "off")


@dataclass(frozen=True)
class PIDConfig:
    """Configuration of the ``pid`` controller (defaults are the documented values).

    Tuning scenario
      tuning_seed      seed of the tuning draws (arbitrary fixed value; the evaluation scenario uses
                       its own case seed and fixed schedule, never these draws)
      tuning_episodes  number of ``sample_training_episode`` draws (6: covers the setpoint range
                       with a few seconds of tuning per case)
      tuning_steps     samples per tuning episode (None: the case's training episode length)
    Design
      tau_c_factor     SIMC closed-loop time constant τc as a multiple of the effective delay θ
                       (1: Skogestad's "tight control" choice τc = θ)
      derivative       "auto" (SIMC: PID only if τ2 > θ), "on" or "off"
      ms_max           bound on the sensitivity peak Ms (1.7, see :mod:`controllers.pid`)
    Optimisation
      tune             False: stop at the detuned SIMC gains
      effort_weight    weight of TV/TV_min against IAE per unit step [samples] (0.1)
      ms_penalty       exterior penalty per unit of Ms above ms_max, in units of the start cost (100)
      max_evals        Nelder–Mead cost evaluations (300; the searches here converge in 100–250)
      simplex_step     initial simplex size in log-gain (0.5: factors 1.65)
      xatol, fatol     Nelder–Mead stopping tolerances: log-gain (1e-3 ≈ 0.1 %) and cost relative
                       to the start cost (1e-5)
    Law
      filter_n         derivative filter T_f = T_d/N (10, the textbook value; A&H: 2–20)
      setpoint_weight  b of the proportional term (1: error feedback as in SIMC)
      tracking_ratio   anti-windup T_t = ratio·T_i for a PI (0.5, inside A&H's T_d < T_t < T_i)
    """

    tuning_seed: int = 12345
    tuning_episodes: int = 6
    tuning_steps: int | None = None
    tau_c_factor: float = 1.0
    derivative: str = "auto"
    ms_max: float = 1.7
    tune: bool = True
    effort_weight: float = 0.1
    ms_penalty: float = 100.0
    max_evals: int = 300
    simplex_step: float = 0.5
    xatol: float = 1e-3
    fatol: float = 1e-5
    filter_n: float = 10.0
    setpoint_weight: float = 1.0
    tracking_ratio: float = 0.5

    def __post_init__(self) -> None:
        def positive(name: str, lo_ok: bool = False) -> None:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0 or (v == 0 and not lo_ok):
                raise ValueError(f"pid option {name}={v!r} must be a {'non-negative' if lo_ok else 'positive'} finite number")

        for name in ("tuning_episodes", "max_evals", "tuning_seed"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < (0 if name != "tuning_episodes" else 1):
                raise ValueError(f"pid option {name}={v!r} must be an integer >= {0 if name != 'tuning_episodes' else 1}")
        if self.tuning_steps is not None and (isinstance(self.tuning_steps, bool)
                                              or not isinstance(self.tuning_steps, (int, np.integer))
                                              or self.tuning_steps < 2):
            raise ValueError(f"pid option tuning_steps={self.tuning_steps!r} must be None or an integer >= 2")
        for name in ("tau_c_factor", "filter_n", "simplex_step", "xatol", "tracking_ratio"):
            positive(name)
        for name in ("effort_weight", "ms_penalty", "fatol", "setpoint_weight"):
            positive(name, lo_ok=True)
        if not (isinstance(self.ms_max, (int, float)) and math.isfinite(self.ms_max) and self.ms_max > 1.0):
            raise ValueError(f"pid option ms_max={self.ms_max!r} must be a finite number > 1")
        if self.derivative not in DERIVATIVE_CHOICES:
            raise ValueError(f"pid option derivative={self.derivative!r}; allowed: {list(DERIVATIVE_CHOICES)}")
        if not isinstance(self.tune, bool):
            raise ValueError(f"pid option tune={self.tune!r} must be True or False")
