"""``pid`` — discrete PI/PID with bounded output, anti-windup and derivative filter (SPEC §3).

Package layout: :mod:`~controllers.pid.config` (:class:`PIDConfig`), :mod:`~controllers.pid.tuning`
(pairing, SIMC, loop analysis, tuning simulation, :func:`tune_pid`), :mod:`~controllers.pid.law`
(:class:`PIDLoop`, :class:`DecentralisedPID`, :class:`StaticModel`, :class:`LoopGains`) and
:mod:`~controllers.pid.controller` (:class:`PIDController`).

The law (:mod:`controllers.pid.law`)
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

The tuning procedure (:func:`controllers.pid.tuning.tune_pid`)
--------------------------------------------------------------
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
   default seed; the steady state from :func:`plants.linear.steady_state_for_output`).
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
   ``Ms = max_ω σ̄((I + GC)⁻¹) ≤ ms_max`` on 400 log-spaced ω·dt in [1e−5, π] (plant responses
   ``G(e^{jω·dt})`` by python-control, once per linear model) (1.7: Åström & Hägglund recommend 1.2–2.0, and
   Ms ≤ 1.7 guarantees a gain margin ≥ Ms/(Ms − 1) ≈ 2.4, so a doubled process gain — case
   ``plant_change`` — stays stable).  For the heating coil the check also covers the
   linearisation at every tuning episode's operating point (setpoint at its mean disturbance):
   its static gain falls by about 1.5× from 30 to 35 °C, and one set of gains satisfies the bound
   over that range, so no gain scheduling is used.
6. *Optimisation*: Nelder–Mead (scipy) on the logarithms of ``(K, Ti[, Td])`` per loop relative to
   the start, minimising on the tuning scenario (simulated with the plant's own ``step``/``output``
   and the same :class:`~controllers.pid.law.PIDLoop` as ``act``)::

       J = IAE/(Σ|setpoint step|·dt) + effort_weight·TV/TV_min   (+ penalty if Ms > ms_max)

   ``IAE/(Σ|step|·dt)`` is the IAE per unit step in samples; ``TV/TV_min`` the total input
   variation over the least a monotone move between the episodes' steady inputs needs.
   ``effort_weight = 0.1`` makes one unit of excess input travel ratio cost as much as 0.1 sample of
   IAE per unit step: small, it only breaks ties towards smoother inputs.  Deterministic: the same
   case and configuration always give the same gains.
7. *Record*: besides the gains, Ms and the closed-loop spectral radius, the classical margins of
   each tuned loop alone on the design linearisation (``control.stability_margins``).

Known limitation (``mimo``): the column's RGA of 35 means decentralised loops move the low-gain
direction (inputs L ≈ V together) slowly; with Ms ≤ 1.7 the slowest closed-loop mode has a
spectral radius of ≈ 0.991 (time constant ≈ 110 min), and on the [1, 1] → [3, 2.5] step the L loop
sits at its bound for ≈ 100 min.  The offsets stay within ε, but with little margin.

``prepare()`` runs the procedure once and returns ``{"tuning_s", "gains", "method", "design"}``
(later calls return the same record); ``reset()`` only clears run state and, like ``act``, raises
``RuntimeError`` if ``prepare()`` has not run.
"""
from __future__ import annotations

from .config import PIDConfig
from .controller import PIDController
from .law import DecentralisedPID, LoopGains, PIDLoop, StaticModel
from .tuning import TunedGains, tune_pid

__all__ = ["PIDConfig", "PIDController", "TunedGains", "tune_pid", "LoopGains", "PIDLoop", "DecentralisedPID",
           "StaticModel"]
