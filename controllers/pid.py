"""``pid`` — discrete PI/PID with bounded output, anti-windup and derivative filter (SPEC §3).

The law (:mod:`controllers.pid_law`)
------------------------------------
One loop per input, in the parallel form of Åström & Hägglund (2006, §3.5, §13): proportional on
``b·r − y``, forward-Euler integral with back-calculation anti-windup (tracking time
``T_t = sqrt(T_i·T_d)``, or ``tracking_ratio·T_i`` for a PI), derivative on the measurement with a
first-order filter ``T_d/N`` (backward difference), output clipped to the plant's
``[u_min, u_max]`` — so the raw action is always inside the bounds.  At the first action after
``reset`` every integrator is set to the nominal model's steady input for the measured output
(bumpless start, as if the loop had been in automatic at steady state).  The measured disturbances
of the heating coil enter only through that start; no feedforward is used (the disturbances are
slow random walks that the integral action follows: see the hvac offset in the tests).

The tuning procedure (:func:`controllers.pid_tuning.tune_pid`)
-------------------------------------------------------------
Everything is derived from the case's nominal plant and its training sampler; the evaluation
scenario (segments, setpoints, disturbance record, initial state, plant changes) is never read.

1. *Tuning scenario*: ``tuning_episodes`` (6) draws of ``case.sample_training_episode`` from
   ``numpy.random.default_rng(tuning_seed)``: random setpoint from the case's training range,
   random initial state and, for the heating coil, a fresh disturbance walk starting anywhere in
   the disturbance range; each episode ``tuning_steps`` long (default the case's training episode
   length, 200 samples).
2. *Design model*: the linearisation ``plant.linearize(x_ss, u_ss, d_nominal)`` at the steady state
   holding the median tuning setpoint (exact for the paper machine and the column; for the heating
   coil the local linearisation at T_ao ≈ 33.0 °C, u ≈ 220, nominal disturbances, with the
   default seed).
3. *Pairing* (several loops): the RGA ``Λ = G0 ∘ G0⁻ᵀ`` of the steady-state gain; among the
   pairings with positive elements the one closest to 1 — for the column λ11 ≈ 35.2 > 0 and
   λ12 ≈ −34.2, so L → y_D and V → x_B.
4. *SIMC start* (Skogestad 2003): each paired channel reduced to ``k·e^{−θs}/(τ1 s + 1)`` with
   ``θ = dt/2`` for the zero-order hold (+ half-rule / zero-cancellation terms), then
   ``Kc = τ1/(k(τc + θ))``, ``Ti = min(τ1, 4(τc + θ))``, ``τc = tau_c_factor·θ`` ("tight" SIMC,
   factor 1).  A PID (``Td = τ2``) is used only when the second-order model has ``τ2 > θ``
   (``derivative="auto"``); for the three plants here that rule gives PI everywhere (the paper
   machine and the column are first order; the coil's faster pole is nearly cancelled by its LHP
   zero, SIMC rule T2) — derivative action does not help (forced with ``derivative="on"`` on the
   coil, the tuned PID reaches a tuning cost of 6.27 against the PI's 5.47).
5. *Robustness*: τc is increased from ``tau_c_factor·θ`` (bisection on τc/θ, common to all loops)
   until the unsaturated linear closed loop is stable with sensitivity peak
   ``Ms = max_ω σ̄((I + GC)⁻¹) ≤ ms_max`` (1.7: Åström & Hägglund recommend 1.2–2.0, and
   Ms ≤ 1.7 guarantees a gain margin ≥ Ms/(Ms − 1) ≈ 2.4, so a doubled process gain — case
   ``plant_change`` — stays stable).  For the heating coil the check also covers the
   linearisation at every tuning episode's operating point (setpoint at its mean disturbance):
   its static gain falls by about 1.5× from 30 to 35 °C, and one set of gains satisfies the bound
   over that range, so no gain scheduling is used.
6. *Optimisation*: Nelder–Mead (scipy) on the logarithms of ``(K, Ti[, Td])`` per loop relative to
   the start, minimising on the tuning scenario (simulated with the plant's own ``step``/``output``
   and the same :class:`~controllers.pid_law.PIDLoop` as ``act``)::

       J = IAE/(Σ|setpoint step|·dt) + effort_weight·TV/TV_min   (+ penalty if Ms > ms_max)

   ``IAE/(Σ|step|·dt)`` is the IAE per unit step in samples; ``TV/TV_min`` the total input
   variation over the least a monotone move between the episodes' steady inputs needs.
   ``effort_weight = 0.1`` makes one unit of excess input travel ratio cost as much as 0.1 sample of
   IAE per unit step: small, it only breaks ties towards smoother inputs.  Deterministic: the same
   case and configuration always give the same gains.

Known limitation (``mimo``): the column's RGA of 35 means decentralised loops move the low-gain
direction (inputs L ≈ V together) slowly; with Ms ≤ 1.7 the slowest closed-loop mode has a
spectral radius of ≈ 0.991 (time constant ≈ 110 min), and on the [1, 1] → [3, 2.5] step the L loop
sits at its bound for ≈ 100 min.  The offsets stay within ε, but with little margin.

``prepare()`` runs the procedure and returns ``{"tuning_s", "gains", "method", ...}``; ``reset()``
(and ``act`` without ``reset``) tune on first use if ``prepare`` was not called.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from .base import Controller, Measurement, check_measurement
from .pid_law import DecentralisedPID, LoopGains, PIDLoop, StaticModel
from .pid_tuning import TunedGains, build_law, static_model, tune_pid

__all__ = ["PIDConfig", "PIDController", "TunedGains", "LoopGains", "PIDLoop", "tune_pid"]

_DERIVATIVE_CHOICES = ("auto", "on", "off")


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
      ms_max           bound on the sensitivity peak Ms (1.7, see the module docstring)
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
        if self.derivative not in _DERIVATIVE_CHOICES:
            raise ValueError(f"pid option derivative={self.derivative!r}; allowed: {list(_DERIVATIVE_CHOICES)}")
        if not isinstance(self.tune, bool):
            raise ValueError(f"pid option tune={self.tune!r} must be True or False")


class PIDController(Controller):
    """Decentralised discrete PI/PID for any case (one loop per input, pairing by RGA).

    ``act`` is the fast path: a few float operations per loop, finiteness of every measured value
    checked on plain floats (a NaN/inf anywhere, or a wrong shape, falls back to
    :func:`controllers.base.check_measurement`, which raises ``ValueError``)."""

    name = "pid"
    config_class = PIDConfig

    def __init__(self, case: Any, config: PIDConfig | None = None) -> None:
        super().__init__(case, PIDConfig() if config is None else config)
        self.tuned: TunedGains | None = None
        self._law: DecentralisedPID | None = None
        self._started = False
        self._prepare_record: dict[str, Any] | None = None
        self._ny = self.plant.ny
        self._shape = (self._ny,)
        self._has_d = self.plant.nd > 0

    # --- design ---
    def prepare(self, progress: bool = False) -> dict[str, Any]:
        """Run the tuning procedure (module docstring); JSON-serialisable record."""
        t0 = time.perf_counter()
        self.tuned = tune_pid(self.case, self.config)
        self._law = build_law(self.tuned.loops, self.tuned.pairing, self.plant,
                              self._static(), self.config)
        self._started = False
        record = self.tuned.as_dict()
        self._prepare_record = {"tuning_s": time.perf_counter() - t0, "gains": record["loops"],
                                "method": record["method"], "design": record}
        if progress:
            print(f"pid[{self.case.name}]: tuned in {self._prepare_record['tuning_s']:.2f} s: {record['loops']}")
        return self._prepare_record

    def _static(self) -> StaticModel:
        """The bumpless-start map of the design linearisation (see :class:`StaticModel`)."""
        assert self.tuned is not None
        op = self.tuned.operating_point
        d = np.asarray(op["d"], dtype=float) if self.plant.nd else None
        lm = self.plant.linearize(np.asarray(op["x"]), np.asarray(op["u"]), d)
        return static_model(self.plant, lm)

    def _ensure_tuned(self) -> DecentralisedPID:
        if self._law is None:
            self.prepare()
        assert self._law is not None
        return self._law

    # --- closed loop ---
    def reset(self) -> None:
        """Tune if needed; the loop states are initialised at the next (first) action."""
        self._ensure_tuned()
        self._started = False

    def act(self, m: Measurement) -> np.ndarray:
        """Bounded action, shape (nu,), in the plant's input units."""
        if not self._started:
            return self._first_act(m)
        try:
            y, r = m.y, m.y_sp
            if y.shape != self._shape or r.shape != self._shape:
                check_measurement(m, self._ny)
            ys, rs = y.tolist(), r.tolist()
            s = sum(ys) + sum(rs) + sum(m.x.tolist())
            if self._has_d:
                s += sum(m.d.tolist())
        except AttributeError:  # not numpy arrays: the slow, general check
            check_measurement(m, self._ny)
            ys, rs = np.asarray(m.y, dtype=float).tolist(), np.asarray(m.y_sp, dtype=float).tolist()
            s = 0.0
        if not math.isfinite(s):  # a NaN/inf somewhere (or overflow): the full check raises
            check_measurement(m, self._ny)
        return np.array(self._law.update(rs, ys))  # type: ignore[union-attr]

    def _first_act(self, m: Measurement) -> np.ndarray:
        law = self._ensure_tuned()
        check_measurement(m, self._ny)
        ys = np.asarray(m.y, dtype=float).tolist()
        rs = np.asarray(m.y_sp, dtype=float).tolist()
        law.start(ys, np.asarray(m.d, dtype=float) if self._has_d else None)
        self._started = True
        return np.array(law.update(rs, ys))

    def stats(self) -> dict[str, float]:
        """``saturated_steps``: loop-samples where the PID output was clipped to a bound."""
        return {"saturated_steps": float(self._law.saturated) if self._law is not None else 0.0}

    def describe(self) -> dict[str, Any]:
        """Configuration and the tuned design (tunes first if needed, so the record is complete)."""
        self._ensure_tuned()
        out = super().describe()
        assert self._prepare_record is not None
        out["gains"] = self._prepare_record["gains"]
        out["design"] = self._prepare_record["design"]
        return out

    def __repr__(self) -> str:
        return f"PIDController({self.config!r})"


