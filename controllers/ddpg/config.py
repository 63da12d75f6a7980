"""All DDPG hyperparameters in one dataclass (paper Table 1, §4, §5, §8, §9) and the profiles.

``DDPGConfig()`` is Table 1 exactly (the ``paper`` profile).  ``DDPGConfig(profile="standard",
seed=1, train_steps=…)``: the profile selects the defaults, every other keyword overrides one
field.  An unknown profile or field raises ``ValueError``.

Equation / section numbers refer to the seed paper (Spielberg, "Process Control using Deep
Reinforcement Learning").  Every value the paper does not give is marked "ours".
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

__all__ = ["DDPGConfig", "PROFILES", "CASE_PROFILES", "profile_changes"]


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
    profile: str = "paper"            # "paper" (Table 1) | "standard" | "quick"; see PROFILES
    seed: int = 0                     # seeds torch.Generator and numpy Generator (ours)
    variant: str = "online"           # plant_change only: "online" (from scratch) | "pretrained" (on siso)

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

    # --- exploration (§4, Alg. 1 lines 4, 8) -----------------------------------------------------
    noise_theta: float = 0.15         # OU mean reversion θ (Lillicrap; dt = 1 step)
    noise_sigma_final: float | None = None  # ours: offline training anneals σ linearly from noise_sigma (end of
                                      #   the warm-up) to this value (last step); None: constant σ (Table 1)

    # --- reward (§3.3) -----------------------------------------------------------------------
    reward: str | None = None         # "linear" (eq. 17) | "polar" (eq. 18); None → the case's
    reward_c: float = 1.0             # eq. 17 bonus c > 0 inside ε (ours: 1)

    # --- state (§3.1, §8.4) ------------------------------------------------------------------
    include_disturbances: bool = False  # §8.4: append measured disturbances d to ⟨y, y_sp⟩ (hvac)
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

    # --- online learning (plant_change, paper case 4) -------------------------------------------
    online_warmup_steps: int = 200    # ours: random-action steps of the online run (≪ 50 000)
    online_updates_per_step: int = 1  # Alg. 1: one update per plant step
    online_noise_sigma: float | None = None  # None → noise_sigma
    pretrain_steps: int | None = None  # "pretrained" variant: siso training steps (None → train_steps)
    online_fresh_replay: bool = False  # "pretrained": start the online run with an empty replay memory (ours)

    # --- bookkeeping -------------------------------------------------------------------------
    checkpoint: str | None = None     # load this checkpoint instead of training (prepare())
    cache_dir: str | None = None      # reuse/save trained agents here, keyed by case, seed and every
                                      #   training-relevant field (a re-run, or the pretrained variant
                                      #   after the siso run, then loads instead of training again)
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
    validate_episodes: int = 20       # diagnostics (the figures in ``CASE_PROFILES`` before the held-out
    validate_seed: int = 777          #   set used 10 episodes of seed 12345, the selection set)

    def __init__(self, profile: str = "paper", **overrides: Any) -> None:
        if profile not in PROFILES:
            raise ValueError(f"unknown DDPG profile {profile!r}; allowed: {sorted(PROFILES)}")
        names = {f.name for f in dataclasses.fields(self)}
        unknown = set(overrides) - names
        if unknown:
            raise ValueError(f"unknown DDPG option(s) {sorted(unknown)}; allowed: {sorted(names)}")
        for f in dataclasses.fields(self):
            setattr(self, f.name, f.default if f.default is not dataclasses.MISSING else f.default_factory())  # type: ignore[misc]
        for k, v in PROFILES[profile].items():
            setattr(self, k, v)
        for k, v in overrides.items():
            setattr(self, k, v)
        self.profile = profile
        #: fields the caller set explicitly (per-case profile values never override these)
        self._explicit = frozenset(overrides)
        if isinstance(self.hidden, list):
            self.hidden = tuple(self.hidden)
        self._validate()

    def _validate(self) -> None:
        if self.variant not in ("online", "pretrained"):
            raise ValueError(f"variant={self.variant!r} is unknown; allowed: ['online', 'pretrained']")
        if self.action_basis not in ("box", "svd"):
            raise ValueError(f"action_basis={self.action_basis!r} is unknown; allowed: ['box', 'svd']")
        if self.reward is not None and self.reward not in ("linear", "polar"):
            raise ValueError(f"reward={self.reward!r} is unknown; allowed: ['linear', 'polar', None]")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {self.seed!r}")
        positive_int = ("batch_size", "replay_size", "updates_per_step", "switch_window", "online_updates_per_step",
                        "select_episodes", "validate_episodes")
        for k in positive_int:
            v = getattr(self, k)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{k} must be a positive integer, got {v!r}")
        for k in ("train_steps", "warmup_steps", "online_warmup_steps", "switch_min_steps", "validate_every",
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
        if not self.switch_off < self.switch_on:
            raise ValueError(f"need switch_off < switch_on, got {self.switch_off}, {self.switch_on}")

    #: fields that do not change what offline training produces (excluded from ``training_key``)
    NOT_TRAINING = frozenset({"profile", "variant", "checkpoint", "save_checkpoint", "cache_dir", "validate_every",
                              "validate_episodes", "validate_seed", "max_train_seconds", "online_warmup_steps",
                              "online_updates_per_step",
                              "online_noise_sigma", "online_fresh_replay", "pretrain_steps", "learning_switch",
                              "switch_statistic", "switch_window", "switch_off", "switch_on", "switch_min_steps"})

    def training_key(self, case: str, steps: int) -> str:
        """A file-name-safe key for the agent offline training produces on ``case`` in ``steps``."""
        import hashlib
        import json
        d = {k: v for k, v in self.to_dict().items() if k not in self.NOT_TRAINING}
        d["train_steps"] = steps
        h = hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()[:12]
        return f"ddpg_{case}_seed{self.seed}_{h}"

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["hidden"] = list(self.hidden)
        return d


#: The profiles.  ``paper`` is Table 1 (the dataclass defaults) unchanged.
#:
#: ``standard`` — a budget that trains each (case, seed) in ≈ 1.5 (siso) to ≈ 17 min (mimo) on one thread.  Every
#: change from Table 1 / the paper defaults:
#:   * ``warmup_steps`` 50 000 → 5 000 random-action steps before the first update (budget);
#:   * ``train_steps`` 300 000 → 60 000 env steps in total, warm-up included (budget; the paper
#:     gives no number of episodes); mimo 150 000 and hvac 250 000 (``CASE_PROFILES``);
#:   * plant_change online learning: ``online_updates_per_step`` 1 → 10 minibatch updates per plant
#:     step (budget: 6000 s of plant time; chosen on online runs at the tuning setpoints 1, 4, 6, 8 %
#:     with seeds 0, 1 — never the evaluation setpoint 2 — where t_learn was reached in 3/8 runs
#:     with 5, 6/8 with 10 and 5/8 with 20 updates, t_recover in 1/8, 6/8 and 4/8); ``online_noise_sigma`` 0.2 → 0.05 (with 0.2 the
#:     exploration alone moves the moisture by ≈ ±0.7 %, 7ε, so the §8.6 switch can never see
#:     tracking); the pretrained variant starts the online run with an empty replay memory
#:     (``online_fresh_replay``; with the 60 000 siso transitions kept, 3000 s of new-plant data
#:     are 5 % of the memory and the agent does not re-learn);
#:   * ``state_clip`` None → 2: network inputs clipped to ±2 normalised units (critic
#:     stabilisation; mimo: when the actor saturates the outputs reach ≈ ±40, inputs ≈ ±17
#:     normalised, and the critic diverged — Q(s, μ(s)) +1960 at 60 k steps against a discounted
#:     return of −372 and a maximum possible +100 (γ = 0.95: TD error RMS 10³–7·10³); with the
#:     clip Q(s, μ(s)) stays in [−35, −9] and TD RMS in 6–25.  No effect on siso: inputs stay in ±1.5);
#:   * hvac (``CASE_PROFILES``): reward eq. 17 instead of eq. 18, and the measured disturbances
#:     in the state (§8.4) — on the training-episode validation the polar reward did not learn;
#:   * mimo and hvac (``CASE_PROFILES``): γ 0.99 → 0.95 (faster convergence of the critic's value
#:     scale with τ = 1e−3; see there) and longer budgets (150 000 and 250 000 steps);
#:   * mimo: actions along the singular directions of the nominal steady-state gain
#:     (``action_basis="svd"``; the paper: per input); critic Adam rate 1e−4 → 1e−3 (Lillicrap et al.'s value), minibatch n 32 → 256, and
#:     checkpoint selection: every 10 000 steps the actor is scored on 20 fixed training episodes
#:     and training ends with the best networks (``select_every``; Alg. 1 keeps the last);
#:   * hvac: the exploration σ annealed linearly from 0.2 to 0.02 over the training
#:     (``noise_sigma_final``; Table 1 gives σ = 0.2 and no schedule).
#: Each selected on training episodes only (see ``CASE_PROFILES``).  All other Table 1 values —
#: n = 32 (except mimo), Adam 1e−4 (actor; critic too except mimo), L2 1e−2, τ = 1e−3, RM = 1e5,
#: σ = 0.2, γ = 0.99 on siso/plant_change — and the §5 networks are kept.
#:
#: ``quick`` — seconds, for CI and smoke tests; small budgets only, not expected to learn.
PROFILES: dict[str, dict[str, Any]] = {
    "paper": {},
    "standard": {
        "warmup_steps": 5_000,
        "train_steps": 60_000,
        "online_updates_per_step": 10,
        "online_noise_sigma": 0.05,
        "online_fresh_replay": True,
        "state_clip": 2.0,
    },
    "quick": {
        "warmup_steps": 200,
        "train_steps": 1_000,
        "online_warmup_steps": 50,
    },
}

#: Per-case adjustments a profile makes on top of ``PROFILES`` (applied by the controller, unless
#: the caller passed the field explicitly).  Each entry says why.
CASE_PROFILES: dict[str, dict[str, dict[str, Any]]] = {
    "paper": {},
    "standard": {
        # γ 0.99 → 0.95: the critic's value scale converges with time constant ≈ 1/(τ(1 − γ)) updates
        # = 10⁵ at γ = 0.99 (> the 55 000 updates; at 60 k steps Q(s, μ(s)) was −9…−136 against
        # discounted returns −85…−240), 2·10⁴ at 0.95; the 20-step horizon still spans the response
        # the reward sees.  Validation tail error at 60 k steps, seeds 0/1/2: 19.0/27.5/9.3ε → 15.7/19.5/9.7ε
        #
        # critic_lr 1e−4 → 1e−3 (Lillicrap et al.'s value; Table 1 gives 1e−4), minibatch n 32 → 256,
        # Table 1's constant σ, train_steps 150 000, and checkpoint selection (``select_every``
        # 10 000 on 20 fixed training episodes).  Procedure: every variant scored on two fixed sets of
        # 20 *training* episodes (selection set, seed 12345; held-out set, seed 777), never the
        # evaluation scenario; the figure is the held-out mean tail error /ε (seeds 0/1/2).  The
        # package reproduces the procedure: ``select_every=10_000`` scores the selection set and
        # ``validate_every=10_000`` the held-out set (the ``validation`` list of the prepare record):
        #   Table 1 lr, σ annealed 0.2 → 0.02 (the previous profile): 2.70/4.14/– at the end;
        #   critic_lr 1e−3, constant σ: 1.99/3.27/1.83 at the end; the selected checkpoint (steps
        #     140 k/40 k/140 k): 1.73/2.54/1.71; the target (Polyak) actor at the end: 1.94/2.46/1.71;
        #   critic_lr 1e−3 with σ annealed: 8.34/3.19 (the error grows as σ falls), and with both Adam
        #     rates also annealed to 10 % from 30 % of the training: 7.17/3.69;
        #   critic_lr 1e−3, constant σ, 300 000 steps: 3.61/3.23 (plateau from ≈ 50 k steps, ±1ε
        #     between checkpoints 10 k apart, hence the selection).
        # batch_size 32 → 128 (Table 1: 32) on top, adopted first: the selected checkpoint 1.13/1.26 (steps
        #   130 k/150 k) against 1.73/2.54 with n = 32, the end 1.38/1.26; the mean over the checkpoints
        #   from 50 k steps 1.9/1.8 against 2.8/3.0 — the plateau is lower, not only reached sooner.
        #   Cost: ≈ 3.2× per update (606–635 s per seed in the standard run instead of 236–245 s).
        #   The standard run with n = 128 still missed the eval offset (mean 4.26ε over seeds, always
        #   the [3, 2.5] segment, which lies on the edge |y1 − y2| = 0.5 of the training setpoints).
        # batch_size 128 → 256, adopted: the selected checkpoint 0.81/1.00 (steps 110 k/120 k) against
        #   1.13/1.26 with n = 128, the end 1.41/1.53; the mean over the checkpoints from 50 k steps
        #   1.38/1.56 against 1.79/1.76.  Cost: 1170–1180 s per seed (two seeds on two cores).
        # Tried with critic_lr 1e−3, n = 32, not better (end / selected): critic_lr 3e−3 (3.38/4.41 at
        # 80 k, stopped), γ 0.99 (2.93/3.50 / 1.61/2.91), ⟨y, y − y_sp⟩ with error_scale 0.2
        # (2.13/2.79 / 2.13/1.88).
        # Tried with Table 1's critic_lr and the annealed σ, not better: critic L2 0 (6.43/4.14),
        # σ_final 0.005 (3.93/2.88), annealing to 150 k then σ 0.02 held to 300 k (3.06/2.62, 2–9ε
        # between), rewards × 10 (47/77) or × 0.1 (4.28/15.9, faster at first, then unstable).
        # Before (seed 0/1/2 on the 10-episode validation, Table 1 lr): with a constant σ = 0.2 the tail
        # error plateaued at ≈ 3–4ε from 150 k steps on (300 k-step runs, seeds 0/1: 3.94/3.52ε at 150 k,
        # 4.01/4.30ε at 300 k); annealed σ at 150 k: 3.18/5.65/1.54ε; 250 k annealed steps (seed 0:
        # 6.2ε); c = 10 in eq. 17 (4.9ε); Adam rates annealed to 10 % (seeds 0/1: 7.9/7.9ε); 2 updates
        # per step (3.4/4.3ε); the §3.1 state ⟨y, y − y_sp⟩ (``state_error``; seed 1 annealed: 5.75ε);
        # 400-step training episodes (§8.1's advice for slow plants; seeds 0/1/2: 2.87/2.69/5.95ε,
        # mean 3.84 against 3.46), 600-step (seed 1: 6.08ε).
        # action_basis "box" → "svd" on top, adopted (ours; the nominal plant's steady-state gain, the
        #   information the PID's RGA pairing and the MPCs use too).  Why: the standard run with n = 256
        #   (box) missed the eval offset (2.24/4.68/4.22ε), and at the closed-loop steady states of 60
        #   training setpoints the agents' input error lay along the low-gain direction v2 (|δu·v2|
        #   6.0–9.5 against |δu·v1| 0.010–0.017; σ1/σ2 = 142): the applied u1 + u2 followed the needed
        #   one with slope 0.34–0.58 instead of 1.  In the box coordinates both network outputs mix
        #   the two directions, and the v1 gradient (142× larger) dominates each output's Adam
        #   normalisation.  Held-out figures (seeds 0/1): the selected checkpoint 0.31/0.38 (steps
        #   130 k/110 k) against 0.81/1.00 in the box, the end 0.53/0.61, the mean from 50 k steps
        #   0.66/1.00 against 1.38/1.56.  Cost: 1173–1176 s per seed (two seeds on two cores).
        #   The standard run then held the eval scenario within ε: offset/ε 0.62/0.92/0.47 (was
        #   2.24/4.68/4.22), IAE norm 11.8 (was 20.6); the raw action leaves the box in 136–180 of 600
        #   steps after setpoint steps (z = ±1 bound the rotated rectangle round the box; the plant clips).
        # svd with n = 32 instead of 256 (≈ 220 s per seed): selected 1.71/1.15, the mean from 50 k
        #   steps 3.03/2.77 — both changes are needed.
        # Tried with n = 256 (box), not better: γ 0.99 with τ 5e−3 (the same 1/(τ(1 − γ)); selected
        #   1.01/1.03, the mean from 50 k steps 1.81/1.47).
        "mimo": {"gamma": 0.95, "train_steps": 150_000, "critic_lr": 1e-3, "batch_size": 256,
                 "select_every": 10_000, "action_basis": "svd"},
        # eq. 18 did not learn on the training-episode validation (tail error 6–220ε), eq. 17 with
        # d in the state reached ≈ 6ε there; §8.4 allows the extra sensors.  γ 0.99 → 0.95 (as mimo):
        # validation tail error at 60 k steps, seeds 0/1/2: 5.8/11.1/14.2ε → 4.5/7.5/13.6ε
        # train_steps 60 000 → 250 000 and σ annealed 0.2 → 0.02: validation tail error seed 0:
        # 1.75ε at 150 k, 1.09ε at 250 k annealed steps; seed 1: 2.70ε at 150 k.  ``state_error`` with
        # the annealing was worse (seed 0, 150 k: 6.36ε).
        "hvac": {"reward": "linear", "include_disturbances": True, "gamma": 0.95, "train_steps": 250_000,
                 "noise_sigma_final": 0.02},
    },
    "quick": {},
}


def profile_changes(profile: str, case: str | None = None) -> dict[str, tuple[Any, Any]]:
    """``{field: (paper value, profile value)}`` — every change a profile makes from Table 1."""
    paper = DDPGConfig("paper")
    changes = dict(PROFILES[profile])
    if case is not None:
        changes.update(CASE_PROFILES.get(profile, {}).get(case, {}))
    return {k: (getattr(paper, k), v) for k, v in changes.items() if getattr(paper, k) != v}

