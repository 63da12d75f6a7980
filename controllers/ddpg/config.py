"""All DDPG hyperparameters in one dataclass (paper Table 1, §4, §5, §8, §9) and the profiles.

``DDPGConfig()`` is Table 1 exactly (the ``paper`` profile).  ``DDPGConfig(profile="standard",
seed=1, train_steps=…)``: the profile's case-independent defaults (``PROFILES``), every other
keyword overrides one field.  ``DDPGConfig.for_case(case, profile="standard", seed=1, …)`` (what
``make_controller`` calls) adds the profile's per-case values (``CASE_PROFILES``) in between;
explicit keywords always win.  An unknown profile or field raises ``ValueError``.  The controller
uses the configuration it is given as it is.  Why the profiles' values are what they are:
``paper/decisions.md``.

Equation / section numbers refer to the seed paper (Spielberg, "Process Control using Deep
Reinforcement Learning").  Every value the paper does not give is marked "ours".
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from ..base import check_field_types

__all__ = ["DDPGConfig", "PROFILES", "CASE_PROFILES", "PROFILE_ALIASES", "BOOKKEEPING", "PRECISIONS", "MATMULS", "VARIANTS",
           "changes_from_table1"]

#: the matrix-product precisions of the update: "fp32"; "bf16" = the nine products in bfloat16
#: (operands rounded to bf16, the CPU's bf16 matrix units, products rounded to bf16), everything
#: else — master weights, gradients, Adam moments, targets, batch norm — in float32
PRECISIONS = ("fp32", "bf16")
#: how the update's fp32 products are computed: "portable" = ``controllers/matmul.py`` (one fused
#: multiply–add chain per element in a fixed order: the same bits on every x86-64 CPU, so a
#: training run depends on the code and the seed only); "mkl" = ``torch.mm`` (MKL picks its kernel,
#: and with it the rounding, by CPU model: host-specific, an opt-in recorded in the cell)
MATMULS = ("portable", "mkl")
#: the variants of a case with plant changes: "online" learns from scratch in the run, "pretrained"
#: trains on the case's pretrain case first (``DDPGController``)
VARIANTS = ("online", "pretrained")


@dataclass(init=False)
class DDPGConfig:
    """Hyperparameters of the DDPG controller (units in brackets).

    Normalisation (ours, §3.1/§3.2 do not say): network inputs are the state mapped affinely from
    the plant's known operating range to [−1, 1] (see ``controllers.ddpg.agent.Scaling``); the
    actor's *linear* output layer is read in normalised action units, ``u = u_mid + u_half·z``,
    so ``z = ±1`` are the input bounds; the critic sees the same normalised action.  The critic's
    output is in reward units (not normalised).
    """

    # --- selection ---------------------------------------------------------------------------
    profile: str = "paper"            # "paper" (Table 1) | "standard" | "quick"; see PROFILES ("reference": standard's)
    seed: int = 0                     # seeds torch.Generator and numpy Generator (ours)
    variant: str = "online"           # cases with plant changes: "online" (from scratch) | "pretrained"
                                      #   (first trained offline on the case's ``pretrain_case``)

    # --- Table 1 -----------------------------------------------------------------------------
    batch_size: int = 32              # Table 1: minibatch size n (Alg. 1 line 13)
    actor_lr: float = 1e-4            # Table 1: policy learning rate, Adam step size (eq. 20)
    critic_lr: float = 1e-4           # Table 1: critic learning rate, Adam step size (eq. 19)
    actor_weight_decay: float = 0.0   # Table 1: policy weight decay
    critic_weight_decay: float = 1e-2  # Table 1: L2 cost for each critic parameter (coupled, g += λθ)
    tau: float = 1e-3                 # Table 1: target update rate τ (Alg. 1 lines 21–24)
    replay_size: int = 100_000        # Table 1: replay memory size RM, older transitions discarded
    noise_sigma: float = 0.2          # Table 1: exploration noise = OU σ in normalised action units
                                      #   (ours: σ_phys = 0.2·(u_max − u_min)/2, as Lillicrap's ±1 actions)
    gamma: float = 0.99               # Table 1: reward discount γ
    warmup_steps: int = 50_000        # Table 1: warm-up time, env steps of random actions before training

    # --- networks (§5; placement of batch norm is ours, after Lillicrap et al. 2016) --------------
    hidden: tuple[int, int] = (400, 300)   # §5: 2 hidden layers, 400 and 300 ReLU units
    bn_momentum: float = 0.01         # ours: running-statistics rate of batch norm (PyTorch convention)
    bn_eps: float = 1e-5              # ours: batch-norm ε
    adam_beta1: float = 0.9           # Adam defaults (Kingma & Ba) — the paper uses Adam [15]
    adam_beta2: float = 0.999
    adam_eps: float = 1e-8
    final_init: float = 3e-3          # Lillicrap: output layers U(±3e−3), hidden U(±1/√fan_in)
    precision: str = "fp32"           # ours: "fp32" | "bf16" — the update's nine matrix products in bfloat16 on
                                      #   the CPU's matrix units (fp32 master weights, Adam, targets;
                                      #   fast implementation only; refused on a CPU without bf16)
    matmul: str = "portable"          # ours: "portable" | "mkl" — the fp32 products (MATMULS); "portable"
                                      #   gives the same training on every CPU model

    # --- exploration (§4, Alg. 1 lines 4, 8) -----------------------------------------------------
    noise_theta: float = 0.15         # OU mean reversion θ (Lillicrap; dt = 1 step)
    noise_sigma_final: float | None = None  # ours: offline training anneals σ linearly from noise_sigma (end of
                                      #   the warm-up) to this value (last step); None: constant σ (Table 1)

    # --- reward (§3.3) -----------------------------------------------------------------------
    reward: str | None = None         # "linear" (eq. 17) | "polar" (eq. 18); None → the case's
    reward_c: float = 1.0             # eq. 17 bonus c > 0 inside ε (ours: 1)

    # --- state (§3.1, §8.4) ------------------------------------------------------------------
    include_disturbances: bool = False  # §8.4: append measured disturbances d to ⟨y, y_sp⟩
    state_error: bool = False         # §3.1: state ⟨y, y − y_sp⟩ (the paper's other example) instead of ⟨y, y_sp⟩
    error_scale: float = 1.0          # ours: half-width of the normalised error y − y_sp, as a fraction of the
                                      #   output range's half-width (with state_error)
    state_clip: float | None = None   # ours: clip the normalised network inputs to [−state_clip, state_clip]
                                      #   (None: unclipped; the plant ranges are then ±1)

    # --- action coordinates (ours) -----------------------------------------------------------
    action_basis: str = "box"         # "box": z_i = normalised u_i, z = ±1 at the bounds (the paper);
                                      #   "svd": z along the right singular vectors of the nominal plant's
                                      #   steady-state gain (``agent.Scaling``), z = ±1 at the box's extent

    # --- training budget (§4, §8.1) ----------------------------------------------------------
    train_steps: int = 300_000        # ours (the paper gives no E): env steps incl. warm-up
    updates_per_step: int = 1         # Alg. 1: one minibatch update per env step

    # --- domain randomisation (ours; the stress suite's variant ``ddpg_dr``) ---------------------
    integral: float | None = None     # the error integral (time constant [samples], anti-windup) and the last input
                                      #   change appended to the state (controllers/shaping.py); None: not
    randomize_gain: float = 0.0       # each training episode's plant: gain parameters × U[1 − r, 1 + r]
    randomize_time: float = 0.0       #   and dynamics parameters (Plant.time_params) × U[1 − r, 1 + r];
                                      #   0: the nominal plant only (Table 1)
    episode_steps: int | None = None  # §8.1: 200 (None → case.episode_steps)
    hold_steps: int | None = None     # §8.1: end after 5 steps within ε (None → case.hold_steps)

    # --- §8.5, §8.6, §8.7 --------------------------------------------------------------------
    replay_filter: bool = True        # §8.5: do not store repeated steady-state tuples
    filter_tol: float = 1e-4          # ours: "repeated" = every normalised entry within this of the last stored
    learning_switch: bool = True      # §8.6: stop learning (and storing, §8.7 noise) once tracking
    switch_statistic: str = "mean"    # §8.6 "running mean of the output and the setpoint": "mean" = |mean(y) − y_sp|,
                                      #   "abs" = mean |y − y_sp| (see agent.LearningSwitch)
    switch_window: int = 100          # ours: window [steps] of the running means
    switch_off: float = 0.5           # ours: learning off when the statistic < switch_off·ε
    switch_on: float = 3.0            # ours: learning back on when mean |y − y_sp| > switch_on·ε
    switch_min_steps: int = 200       # ours: learning steps before the switch may turn learning off
    switch_persist_on: float | None = None  # ours: learning also back on when, learning off (noise off) for
                                      #   switch_persist_window steps, mean |y − y_sp| over them > this·ε
                                      #   (a persistent offset; None: only the switch_on rule, as before)
    switch_persist_window: int = 100  # ours: window [steps] of that rule, counted from the switch-off
    switch_persist_outside: float | None = None  # ours: learning also back on when at least this fraction of
                                      #   that window's steps lie outside ε (needs switch_persist_on; None: off)
    switch_min_on_steps: int = 0      # ours: learning steps after each turn-on before learning may stop again
    switch_probe_every: int | None = None  # ours: after this many learning steps (since a turn-on or the last
                                      #   probe), stop learning and noise to test the deterministic policy
                                      #   (needs switch_persist_on; None: no probes)
    switch_probe_after_off: bool = False  # ours: probes only once learning has turned off a first time
                                      #   (the first learning phase runs uninterrupted)
    switch_keep_best: bool = False    # ours: a probe worse than the best probe since learning (re)started puts the
                                      #   learner (networks, targets, Adam) back to its state at that best probe
    switch_probe_abort: int | None = None  # ours: after this many probe steps, a probe whose mean |y − y_sp|
                                      #   exceeds switch_on·ε ends early (None: probes run their full window)

    # --- online learning (cases with plant changes, paper case 4) -------------------------------
    online_warmup_steps: int = 200    # ours: random-action steps of the online run (≪ 50 000)
    online_updates_per_step: int = 1  # Alg. 1: one update per plant step
    online_noise_sigma: float | None = None  # None → noise_sigma
    online_noise_decay: int | None = None  # ours: the online OU σ falls linearly to online_noise_floor·σ over
                                      #   this many learning steps, counted from the start of the online run
                                      #   and again from each turn-on after a switch-off (§8.7: exploration
                                      #   resumes with learning); None: constant σ
    online_noise_floor: float = 0.2   # ours: that fraction of σ after the decay
    pretrain_steps: int | None = None  # "pretrained" variant: steps on the pretrain case (None → train_steps)
    online_fresh_replay: bool = False  # "pretrained": start the online run with an empty replay memory (ours)
    online_recent: int | None = None  # ours: online minibatches from the last N stored transitions only
                                      #   (None: the whole replay memory, Alg. 1)
    online_recent_since_relearn: int | None = None  # ours: once learning turns back on after a switch-off
                                      #   (not a failed probe), minibatches only from the transitions stored
                                      #   since, or from the last N if fewer (capped by online_recent; None: off)

    # --- bookkeeping -------------------------------------------------------------------------
    checkpoint: str | None = None     # load this checkpoint instead of training (prepare())
    cache_dir: str | None = None      # reuse/save trained agents here, keyed by case, seed and every
                                      #   training-relevant field (a re-run, or the pretrained variant
                                      #   after its pretrain case's run, then loads instead of training again)
    save_checkpoint: str | None = None  # write a checkpoint here after training
    max_train_seconds: float | None = None  # optional wall-clock cap (breaks exact reproducibility)
    select_every: int = 0             # ours: every N env steps after the warm-up, score the deterministic actor on
                                      #   ``select_episodes`` fixed *training* episodes (``train.validate``, never the
                                      #   evaluation scenario) and end training with the best-scoring networks
                                      #   (0: keep the last ones, Alg. 1)
    select_episodes: int = 20         # ours: episodes of that validation
    validate_every: int = 0           # diagnostics: every N steps, deterministic policy on
                                      #   ``validate_episodes`` *training* episodes drawn with ``validate_seed``
                                      #   (never the evaluation scenario)
    validate_episodes: int = 20       # diagnostics: episodes of that validation
    validate_seed: int = 777          # diagnostics: the held-out episodes' seed (paper/decisions.md, "Procedure")

    def __init__(self, profile: str = "paper", **overrides: Any) -> None:
        table = PROFILE_ALIASES.get(profile, profile)
        if table not in PROFILES:
            raise ValueError(f"unknown DDPG profile {profile!r}; allowed: {sorted(PROFILES) + sorted(PROFILE_ALIASES)}")
        names = {f.name for f in dataclasses.fields(self)}
        unknown = set(overrides) - names
        if unknown:
            raise ValueError(f"unknown DDPG option(s) {sorted(unknown)}; allowed: {sorted(names)}")
        for f in dataclasses.fields(self):
            setattr(self, f.name, f.default if f.default is not dataclasses.MISSING else f.default_factory())  # type: ignore[misc]
        for k, v in PROFILES[table].items():
            setattr(self, k, v)
        for k, v in overrides.items():
            setattr(self, k, v)
        self.profile = profile
        if isinstance(self.hidden, list):
            self.hidden = tuple(self.hidden)
        self._validate()

    @classmethod
    def for_case(cls, case: Any, profile: str = "paper", **overrides: Any) -> "DDPGConfig":
        """A new configuration for ``case`` (a ``plants.Case`` or a case name): the profile's
        defaults, then its per-case values (``CASE_PROFILES[profile][case name]``; none for a case
        not listed) with those of the configuration's variant on top (that entry's ``"variants"``),
        then ``overrides``, which always win.  Pure: reads only its arguments and the profile
        tables."""
        name = case if isinstance(case, str) else case.name
        table = PROFILE_ALIASES.get(profile, profile)
        values = dict(CASE_PROFILES.get(table, {}).get(name, {}))
        per_variant = values.pop("variants", {})
        unknown = set(per_variant) - set(VARIANTS)
        if unknown:
            raise ValueError(f"CASE_PROFILES[{profile!r}][{name!r}]['variants']: unknown variant(s) {sorted(unknown)}; "
                             f"allowed: {list(VARIANTS)}")
        variant = overrides.get("variant", values.get("variant", PROFILES.get(table, {}).get("variant", cls.variant)))
        return cls(profile, **{**values, **per_variant.get(variant, {}), **overrides})


    def _validate(self) -> None:
        check_field_types(self)
        for k in ("actor_weight_decay", "critic_weight_decay", "filter_tol", "final_init"):
            if getattr(self, k) < 0:
                raise ValueError(f"{k} must be ≥ 0, got {getattr(self, k)!r}")
        if not 0 < self.bn_momentum <= 1 or not 0 <= self.adam_beta1 < 1 or not 0 <= self.adam_beta2 < 1:
            raise ValueError("need 0 < bn_momentum ≤ 1 and 0 ≤ adam_beta1, adam_beta2 < 1, got "
                             f"{self.bn_momentum}, {self.adam_beta1}, {self.adam_beta2}")
        if self.max_train_seconds is not None and self.max_train_seconds <= 0:
            raise ValueError(f"max_train_seconds must be > 0 or None, got {self.max_train_seconds!r}")
        if self.online_noise_sigma is not None and self.online_noise_sigma < 0:
            raise ValueError(f"online_noise_sigma must be ≥ 0 or None, got {self.online_noise_sigma!r}")
        for k in ("episode_steps", "hold_steps", "pretrain_steps"):
            v = getattr(self, k)
            if v is not None and v < 1:
                raise ValueError(f"{k} must be ≥ 1 or None, got {v!r}")
        if self.variant not in VARIANTS:
            raise ValueError(f"variant={self.variant!r} is unknown; allowed: {list(VARIANTS)}")
        if self.action_basis not in ("box", "svd"):
            raise ValueError(f"action_basis={self.action_basis!r} is unknown; allowed: ['box', 'svd']")
        if self.reward is not None and self.reward not in ("linear", "polar"):
            raise ValueError(f"reward={self.reward!r} is unknown; allowed: ['linear', 'polar', None]")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {self.seed!r}")
        positive_int = ("batch_size", "replay_size", "updates_per_step", "switch_window", "online_updates_per_step",
                        "switch_persist_window",
                        "select_episodes", "validate_episodes")
        for k in positive_int:
            v = getattr(self, k)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{k} must be a positive integer, got {v!r}")
        for k in ("train_steps", "warmup_steps", "online_warmup_steps", "switch_min_steps", "switch_min_on_steps",
                  "validate_every",
                  "select_every", "validate_seed"):
            v = getattr(self, k)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise ValueError(f"{k} must be a non-negative integer, got {v!r}")
        for k in ("actor_lr", "critic_lr", "tau", "gamma", "bn_eps", "adam_eps", "reward_c", "error_scale"):
            v = getattr(self, k)
            if not isinstance(v, (int, float)) or not v > 0:
                raise ValueError(f"{k} must be > 0, got {v!r}")
        if not 0 < self.tau <= 1 or not 0 < self.gamma < 1:
            raise ValueError(f"need 0 < tau ≤ 1 and 0 < gamma < 1, got tau={self.tau}, gamma={self.gamma}")
        if self.noise_sigma_final is not None and not (isinstance(self.noise_sigma_final, (int, float))
                                                       and self.noise_sigma_final >= 0):
            raise ValueError(f"noise_sigma_final must be ≥ 0 or None, got {self.noise_sigma_final!r}")
        if self.noise_sigma < 0 or self.noise_theta < 0:
            raise ValueError(f"noise_sigma and noise_theta must be ≥ 0, got {self.noise_sigma}, {self.noise_theta}")
        if len(self.hidden) != 2 or any(int(h) < 1 for h in self.hidden):
            raise ValueError(f"hidden must be two positive layer sizes, got {self.hidden!r}")
        if self.switch_statistic not in ("mean", "abs"):
            raise ValueError(f"switch_statistic={self.switch_statistic!r} is unknown; allowed: ['abs', 'mean']")
        if self.state_clip is not None and not (isinstance(self.state_clip, (int, float)) and self.state_clip > 0):
            raise ValueError(f"state_clip must be > 0 or None, got {self.state_clip!r}")
        if self.switch_persist_on is not None and not self.switch_persist_on > 0:
            raise ValueError(f"switch_persist_on must be > 0 or None, got {self.switch_persist_on!r}")
        if self.switch_persist_outside is not None and (self.switch_persist_on is None
                                                        or not 0.0 < self.switch_persist_outside <= 1.0):
            raise ValueError(f"switch_persist_outside must lie in (0, 1] and needs switch_persist_on, got "
                             f"{self.switch_persist_outside!r}, {self.switch_persist_on!r}")
        if self.switch_probe_every is not None and (self.switch_probe_every < 1 or self.switch_persist_on is None):
            raise ValueError(f"switch_probe_every must be ≥ 1 and needs switch_persist_on, got "
                             f"{self.switch_probe_every!r}, {self.switch_persist_on!r}")
        if self.switch_keep_best and self.switch_probe_every is None:
            raise ValueError("switch_keep_best needs probes (switch_probe_every)")
        if self.switch_probe_abort is not None and self.switch_probe_abort < 1:
            raise ValueError(f"switch_probe_abort must be ≥ 1 or None, got {self.switch_probe_abort!r}")
        if self.online_noise_decay is not None and (isinstance(self.online_noise_decay, bool)
                                                    or not isinstance(self.online_noise_decay, int)
                                                    or self.online_noise_decay < 1):
            raise ValueError(f"online_noise_decay must be a positive integer or None, got {self.online_noise_decay!r}")
        if not 0.0 <= self.online_noise_floor <= 1.0:
            raise ValueError(f"online_noise_floor must lie in [0, 1], got {self.online_noise_floor!r}")
        if self.online_recent is not None and self.online_recent < 1:
            raise ValueError(f"online_recent must be ≥ 1 or None, got {self.online_recent!r}")
        if self.online_recent_since_relearn is not None and self.online_recent_since_relearn < 1:
            raise ValueError(f"online_recent_since_relearn must be ≥ 1 or None, got {self.online_recent_since_relearn!r}")
        if self.integral is not None and not self.integral >= 1.0:
            raise ValueError(f"integral must be a time constant of at least 1 sample or None, got {self.integral!r}")
        for k in ("randomize_gain", "randomize_time"):
            if not 0.0 <= getattr(self, k) < 0.5:
                raise ValueError(f"{k} must lie in [0, 0.5), got {getattr(self, k)!r}")
        if self.precision not in PRECISIONS:
            raise ValueError(f"precision must be one of {list(PRECISIONS)}, got {self.precision!r}")
        if self.matmul not in MATMULS:
            raise ValueError(f"matmul must be one of {list(MATMULS)}, got {self.matmul!r}")
        if not self.switch_off < self.switch_on:
            raise ValueError(f"need switch_off < switch_on, got {self.switch_off}, {self.switch_on}")

    #: fields that do not change what offline training produces (excluded from ``training_key``)
    NOT_TRAINING = frozenset({"profile", "variant", "checkpoint", "save_checkpoint", "cache_dir", "validate_every",
                              "validate_episodes", "validate_seed", "max_train_seconds", "online_warmup_steps",
                              "online_updates_per_step",
                              "online_noise_sigma", "online_fresh_replay", "pretrain_steps", "learning_switch",
                              "switch_statistic", "switch_window", "switch_off", "switch_on", "switch_min_steps",
                              "switch_persist_on", "switch_persist_window", "switch_min_on_steps", "switch_persist_outside",
                              "switch_probe_every", "switch_probe_after_off", "switch_probe_abort", "switch_keep_best",
                              "online_recent", "online_recent_since_relearn", "online_noise_decay",
                              "online_noise_floor"})

    #: fields added after agents were cached: part of the key only when set, so that the keys of
    #: every configuration without them (and their cached agents) stay what they were
    KEYED_ONLY_IF_SET = frozenset({"randomize_gain", "randomize_time", "precision", "integral"})

    def training_key(self, case: str, steps: int) -> str:
        """A file-name-safe key for the agent offline training produces on ``case`` in ``steps``."""
        import hashlib
        import json
        d = {k: v for k, v in self.to_dict().items() if k not in self.NOT_TRAINING
             and not (k in self.KEYED_ONLY_IF_SET and v == getattr(DDPGConfig, k))}
        d["train_steps"] = steps
        h = hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()[:12]
        return f"ddpg_{case}_seed{self.seed}_{h}"

    def changes_from_table1(self) -> dict[str, tuple[Any, Any]]:
        """:func:`changes_from_table1` of this configuration (for callers that reach the class
        through the controller registry)."""
        return changes_from_table1(self)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["hidden"] = list(self.hidden)
        return d


#: The profiles: field defaults on top of Table 1, for every case.  Why each value, what else was
#: tried and the figures: ``paper/decisions.md`` ("DDPG profiles").
PROFILES: dict[str, dict[str, Any]] = {
    "paper": {},                          # Table 1 exactly (the dataclass defaults)
    "standard": {                         # the benchmark's budget, ≈ 1.5 (siso) to ≈ 17 min (mimo) per (case, seed)
        "warmup_steps": 5_000,            # budget (Table 1: 50 000)
        "train_steps": 60_000,            # budget, warm-up included (the paper gives none)
        "online_updates_per_step": 10,    # online run: updates per plant step (plant_change tuning setpoints)
        "online_noise_sigma": 0.05,       # online run: OU σ (0.2 alone moves the output by ≈ 7ε)
        "online_fresh_replay": True,      # pretrained: empty replay memory when the online run starts
        "state_clip": 2.0,                # network inputs clipped to ±2 (critic stabilisation)
    },
    "quick": {                            # seconds, for CI and smoke tests; not expected to learn
        "warmup_steps": 200,
        "train_steps": 1_000,
        "online_warmup_steps": 50,
    },
}

#: Profile names that use another profile's tables: the bench's ``reference`` profile is the
#: standard one on the sealed test seeds (``bench/profiles.py``, ``bench/protocol.py``).
PROFILE_ALIASES: dict[str, str] = {"reference": "standard"}

#: Per-case values of a profile on top of ``PROFILES`` (tuning data keyed by case name; a case not
#: listed gets the profile's defaults).  ``DDPGConfig.for_case`` applies them; explicit overrides
#: win.  Why each value: ``paper/decisions.md`` ("DDPG profiles", per case).
CASE_PROFILES: dict[str, dict[str, dict[str, Any]]] = {
    "paper": {},
    "standard": {
        "mimo": {
            "gamma": 0.95,                # faster convergence of the critic's value scale
            "train_steps": 150_000,       # budget
            "critic_lr": 1e-3,            # Lillicrap et al.'s value (Table 1: 1e−4)
            "batch_size": 256,            # lower plateau (Table 1: 32)
            "select_every": 10_000,       # checkpoint selection on 20 fixed training episodes
            "action_basis": "svd",        # actions along the singular directions of the nominal gain
        },
        "hvac": {
            "reward": "linear",           # eq. 17 (eq. 18 did not learn)
            "include_disturbances": True,  # §8.4: measured disturbances in the state
            "gamma": 0.95,                # as mimo
            "train_steps": 250_000,       # budget
            "noise_sigma_final": 0.02,    # σ annealed linearly 0.2 → 0.02
        },
        "plant_change": {                 # the online run's learning switch (setting "P", chosen on four
                                          #   plant changes that are not the evaluation scenario):
            "switch_persist_on": 1.0,     # a persistent offset > 1ε over 100 noise-free steps turns learning on,
            "switch_persist_outside": 0.5,  #   and so do ≥ 50 of those steps outside ε (a cycle through the band's edge)
            "switch_min_on_steps": 100,   # ≥ 100 learning steps after each turn-on
            "switch_probe_every": 300,    # a noise-free probe of the policy every 300 learning steps
            "online_recent": 1000,        # online minibatches from the last 1000 transitions
            "variants": {
                "online": {               # from scratch: 20 updates per plant step (30/30 tuning runs recovered, 10: 28/30)
                    "online_updates_per_step": 20,
                },
                "pretrained": {           # pretrained on siso (its replay holds only the first ≈ 250 s online):
                    "online_recent_since_relearn": 32,   # re-learning from the transitions stored since it began
                    "switch_probe_every": 150,           # probes twice as often, with 20 updates per step:
                    "online_updates_per_step": 20,       #   paper/decisions.md "Case 4", session 10
                },
            },
        },
    },
    "quick": {},
}

#: Fields that say which run this is or what it records, not how the agent learns: never reported
#: as a change from Table 1 (``changes_from_table1``).
BOOKKEEPING = frozenset({"profile", "seed", "variant", "checkpoint", "cache_dir", "save_checkpoint",
                         "validate_every", "validate_episodes", "validate_seed"})


def changes_from_table1(cfg: DDPGConfig) -> dict[str, tuple[Any, Any]]:
    """``{field: (Table 1 value, used value)}`` for every field of ``cfg`` that differs from
    ``DDPGConfig()`` (Table 1 and the paper defaults), bookkeeping fields (``BOOKKEEPING``) aside."""
    table1 = DDPGConfig()
    return {f.name: (getattr(table1, f.name), getattr(cfg, f.name)) for f in dataclasses.fields(cfg)
            if f.name not in BOOKKEEPING and getattr(cfg, f.name) != getattr(table1, f.name)}
