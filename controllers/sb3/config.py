"""Configuration of the Stable-Baselines3 controllers (``sb3``, ``td3``, ``sac``, ``sb3_ddpg``, ``sb3:ALGO``).

``SB3Config(algo="TD3", profile="standard", seed=0, …)``: SB3's own default hyperparameters for the
algorithm, except the documented changes below (listed per run in the record as
``changes_from_sb3_defaults``), trained for the profile's per-case budget of environment steps.

Changes from SB3's defaults (SB3 2.9.2):

* ``net_arch`` [400, 300] for actor and critic (the paper's network size, §5; SB3's default is
  [400, 300] for TD3 and DDPG already, [256, 256] for SAC, 64–64 for PPO/A2C — for those two
  ``pi`` and ``vf`` both get [400, 300]; activations stay SB3's: ReLU off-policy, tanh on-policy);
* TD3 and DDPG: Gaussian action noise σ = 0.1 in normalised action units (SB3's default is no
  noise, which does not explore; σ = 0.1 is SB3's documented example and Fujimoto et al.'s value).

Nothing else: learning rates, batch sizes (256 off-policy), replay size 10⁶, γ = 0.99, τ = 0.005,
learning starts 100, TD3's policy delay 2 and target smoothing, SAC's automatic entropy, PPO's
2048-step rollouts are SB3's.  The environment is the project's own
(``plants.ProcessControlEnv(case, mode="train", normalize_actions=True)``): the case's training
sampler, episode length (200) and §8.1 early end, eq. 17 with bonus c = 1 and ``⟨y, y_sp⟩`` (plus
the measured disturbances for the heating coil) — the reward and state of the project's DDPG in
its standard profile, which are the environment's defaults (``plants.env.default_reward``,
``default_include_disturbances``).  One difference in bookkeeping, not in data: SB3 treats the
§8.1 early end (5 steps within ε) as a terminal state (no bootstrap), the project's DDPG
bootstraps every transition; the 200-step truncation bootstraps in both.

Actions: the policy acts on the [−1, 1] box of ``normalize_actions=True``.  SB3's TD3, SAC and
DDPG squash to [−1, 1] and rescale to any Box themselves, so for them the environment's map is the
same algorithm with other float rounding — which is enough to move a single seed: TD3 on siso,
seed 0, 20 000 steps gives iae_norm 1.61 / offset 0.26 ε on the physical-unit environment (the
issue-15 figures exactly) and 2.27 / 0.43 ε on the normalised one (seed 1 there: 1.64 / 0.28 ε;
the issue's three seeds span 1.52–2.20 / 0.25–0.43).  ``normalize_actions=False`` trains on physical units.  No checkpoint
selection: the model at the end of ``learn`` is the policy.

Products (``matmul``): by default every linear layer of the SB3 networks runs on the portable
products of ``controllers/matmul.py`` (``controllers/sb3/portable.py``), so training does not
depend on the CPU model's BLAS kernels; ``matmul="mkl"`` keeps torch's ``nn.Linear`` (MKL, another
kernel per CPU model), a host-specific opt-in that is part of the training key and the record.
The cost, measured side by side on a 2-core Zen 3 while other jobs ran (``learn`` chunks of 100
steps alternated between an MKL and a portable model, siso): TD3 1.10×, SAC 1.08×, SB3-DDPG
1.11× MKL's training time (whole runs 1.02–1.16×; single chunks 0.9–1.5× under that load).

Budgets (``BUDGETS``, environment steps per case and profile, × ``budget_scale``).  Rates with
``[400, 300]``, SB3's minibatch 256 and one thread, measured on this 2-core machine while another
benchmark run kept both cores busy (load 4–6): TD3 ≈ 100, DDPG ≈ 105, SAC ≈ 65 steps per
CPU-second over 1 500 steps, TD3 67 per CPU-second over 20 000 (31 steps/s wall while sharing);
PPO ≈ 800 (rollouts of 2048).  Issue 15 measured ≈ 50 (SAC) – 85 (TD3/DDPG) steps/s with the
cores to itself.  The standard budgets — siso 20 000 (the issue's comparison point), mimo and
hvac 12 000 each, plant_change 0 (the siso model of the same seed, loaded) — cost, for td3 + sac +
sb3_ddpg over 3 seeds on 2 cores::

    44 000 steps/seed × 3 seeds × (1/85 + 1/50 + 1/85) s/step = 5 750 core-s → 48 min
    at the per-CPU-second rates above (1/100 + 1/65 + 1/105):   4 610 core-s → 38 min

plus ≈ 1–2 min of model loading and evaluation: the standard DRL suite fits in 60 min.  Per seed
that is ≈ 4 min (TD3/DDPG) and ≈ 7 min (SAC) on siso, ≈ 2.5 and 4 min on mimo and hvac.
``budget_scale = K`` multiplies every budget (the bench's ``--budget-scale K``) and the cost with
it.  ``quick``: 300 steps (seconds; learning starts after 100; does not learn).  ``paper``: the
paper has no SB3 agents, so the standard budgets.
"""
from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
from dataclasses import dataclass
from typing import Any

from ..base import check_field_types

__all__ = ["SB3Config", "BUDGETS", "PROFILE_ALIASES", "DEFAULT_NOISE", "SB3_DEFAULT_NET_ARCH", "algorithm_class", "changes_from_sb3_defaults"]

#: environment steps of training per profile and case (× ``budget_scale``); a case not listed
#: gets the profile's ``"*"`` entry.  Why these numbers: the module docstring.
BUDGETS: dict[str, dict[str, int]] = {
    "quick": {"*": 300},
    "standard": {"siso": 20_000, "mimo": 12_000, "hvac": 12_000, "*": 12_000},
    "paper": {"siso": 20_000, "mimo": 12_000, "hvac": 12_000, "*": 12_000},
}

#: profile names that use another profile's budgets: the bench's ``reference`` profile is the
#: standard one on the sealed test seeds (``bench/profiles.py``, ``bench/protocol.py``)
PROFILE_ALIASES: dict[str, str] = {"reference": "standard"}

#: the Gaussian action-noise σ (normalised units) per algorithm when ``action_noise_sigma`` is None
DEFAULT_NOISE: dict[str, float] = {"TD3": 0.1, "DDPG": 0.1}

#: SB3 2.9.2's default network sizes (for the record of what was changed)
SB3_DEFAULT_NET_ARCH: dict[str, Any] = {"TD3": [400, 300], "DDPG": [400, 300], "SAC": [256, 256],
                                        "PPO": {"pi": [64, 64], "vf": [64, 64]},
                                        "A2C": {"pi": [64, 64], "vf": [64, 64]}}


@functools.lru_cache(maxsize=None)
def _algorithms() -> dict[str, type]:
    """``{upper-case name: class}`` of every algorithm Stable-Baselines3 exports."""
    import stable_baselines3 as sb3
    from stable_baselines3.common.base_class import BaseAlgorithm
    out = {}
    for name in dir(sb3):
        obj = getattr(sb3, name)
        if isinstance(obj, type) and issubclass(obj, BaseAlgorithm):
            out[name.upper()] = obj
    return out


@functools.lru_cache(maxsize=None)
def _box_support(name: str) -> str | None:
    """``None`` if algorithm ``name`` trains on a Box action space, else SB3's reason (probed
    once per process with a tiny network on the paper machine's normalised environment)."""
    from plants.env import ProcessControlEnv
    cls = _algorithms()[name]
    try:
        cls("MlpPolicy", ProcessControlEnv("siso", normalize_actions=True), policy_kwargs={"net_arch": [4]},
            device="cpu", verbose=0)
    except (AssertionError, ValueError, TypeError) as exc:
        return str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    return None


def algorithm_class(algo: str) -> type:
    """The SB3 class of ``algo`` (case-insensitive); ``ValueError`` (one line) for an unknown
    name or an algorithm without Box action support (e.g. DQN)."""
    if not isinstance(algo, str) or not algo:
        raise ValueError(f"algo must be the name of a Stable-Baselines3 algorithm, got {algo!r}")
    algos = _algorithms()
    name = algo.upper()
    if name not in algos:
        box = sorted(n for n in algos if _box_support(n) is None)
        raise ValueError(f"unknown Stable-Baselines3 algorithm {algo!r}; allowed: {box}")
    why = _box_support(name)
    if why is not None:
        box = sorted(n for n in algos if _box_support(n) is None)
        raise ValueError(f"Stable-Baselines3 algorithm {name} has no Box (continuous) action support; allowed: {box}")
    return algos[name]


@dataclass
class SB3Config:
    """Options of an SB3 controller (units in brackets)."""

    algo: str = "TD3"                 # any SB3 algorithm with Box actions: TD3, SAC, DDPG, PPO, A2C (case-insensitive)
    profile: str = "standard"         # "quick" | "standard" | "paper": the budget table (BUDGETS); "reference": standard's
    seed: int = 0                     # SB3's seed (torch, numpy, the environment's episodes, action noise)
    train_steps: int | None = None    # env steps of training; None → BUDGETS[profile][case]; × budget_scale
    budget_scale: float = 1.0         # multiplies the step budget (bench --budget-scale K)
    net_arch: tuple[int, ...] = (400, 300)  # hidden layers of actor and critic (§5; SB3 default differs for SAC/PPO)
    action_noise_sigma: float | None = None  # Gaussian exploration σ [normalised units]; None → 0.1 for TD3/DDPG,
                                      #   none otherwise (SB3's default); off-policy algorithms only
    reward: str | None = None         # "linear" (eq. 17) | "polar" (eq. 18) | "case" | None → the env default (eq. 17)
    reward_c: float = 1.0             # eq. 17 bonus c inside ε
    include_disturbances: bool | None = None  # measured disturbances in the state; None → env default (the coil: yes)
    observe_state: bool = False       # also observe the plant's (measured) states x, after ⟨y, y_sp[, d]⟩ (the
                                      #   environment's include_state); False: the paper's output observation
    episode_steps: int | None = None  # training episode length (None → the case's 200, §8.1)
    hold_steps: int | None = None     # §8.1 early end after this many steps within ε (None → the case's 5)
    normalize_actions: bool = True    # train on the [−1, 1] action box (env normalize_actions); False: physical
                                      #   units (SB3's TD3/SAC/DDPG rescale to the box themselves; same algorithm,
                                      #   different float rounding — see the module docstring)
    matmul: str = "portable"          # the networks' products: "portable" (controllers/matmul.py, the same bits on
                                      #   every x86-64 CPU; controllers/sb3/portable.py) | "mkl" (torch's nn.Linear,
                                      #   MKL's kernel for this CPU model: a host-specific opt-in)
    # offset-free formulations (controllers/shaping.py; at most one of the three):
    residual: float | None = None     # residual RL on the tuned PID: the agent's action is a correction of at most
                                      #   residual × half the input span added to the PID's
    integral: float | None = None     # the error integral (time constant [samples], anti-windup) and the last input
                                      #   change appended to the observation; the agent sets the input
    pid_gains: float | None = None    # RL that tunes the PID: the actions are multipliers on the tuned PID's gains,
                                      #   at most this factor (within the verified stable range)
    randomize_gain: float = 0.0       # domain randomisation: each training episode's plant gain × U[1 ± this]
    randomize_time: float = 0.0       #   and its dynamics (time constants) × U[1 ± this]; 0: the nominal plant
    online: bool = False              # on a case with plant changes: keep learning through SB3's own learn loop
                                      #   during the scored run (controllers/sb3/online.py); False: deployed frozen
    cache_dir: str | None = None      # reuse/save trained models here (SB3 zip + JSON record), keyed by training_key

    def __post_init__(self) -> None:
        if isinstance(self.net_arch, list):
            self.net_arch = tuple(self.net_arch)
        check_field_types(self)
        self.algo = algorithm_class(self.algo).__name__
        if PROFILE_ALIASES.get(self.profile, self.profile) not in BUDGETS:
            raise ValueError(f"unknown SB3 profile {self.profile!r}; allowed: {sorted(BUDGETS) + sorted(PROFILE_ALIASES)}")
        if self.seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {self.seed!r}")
        for k in ("train_steps", "episode_steps", "hold_steps"):
            v = getattr(self, k)
            if v is not None and v < 1:
                raise ValueError(f"{k} must be ≥ 1 or None, got {v!r}")
        if not self.budget_scale > 0:
            raise ValueError(f"budget_scale must be > 0, got {self.budget_scale!r}")
        if not self.net_arch or any(h < 1 for h in self.net_arch):
            raise ValueError(f"net_arch must be one or more positive layer sizes, got {self.net_arch!r}")
        if self.action_noise_sigma is not None:
            if self.action_noise_sigma < 0:
                raise ValueError(f"action_noise_sigma must be ≥ 0 or None, got {self.action_noise_sigma!r}")
            if not self.off_policy:
                raise ValueError(f"action_noise_sigma applies to off-policy algorithms only, not {self.algo}")
        if self.matmul not in ("portable", "mkl"):
            raise ValueError(f"matmul={self.matmul!r} is unknown; allowed: ['mkl', 'portable']")
        if self.residual is not None and not 0.0 < self.residual <= 1.0:
            raise ValueError(f"residual must lie in (0, 1] (a fraction of the half input span) or be None, "
                             f"got {self.residual!r}")
        if self.online and not self.off_policy:
            raise ValueError(f"online=True continues an off-policy learner (replay buffer); {self.algo} is on-policy")
        shaped = [k for k in ("residual", "integral", "pid_gains") if getattr(self, k) is not None]
        if len(shaped) > 1:
            raise ValueError(f"choose at most one of residual, integral and pid_gains, got {shaped}")
        if shaped and not self.normalize_actions:
            raise ValueError(f"{shaped[0]} needs normalize_actions=True (the agent acts in [−1, 1] units)")
        if self.integral is not None and not self.integral >= 1.0:
            raise ValueError(f"integral must be a time constant of at least 1 sample or None, got {self.integral!r}")
        if self.pid_gains is not None and not 1.0 < self.pid_gains < float("inf"):
            raise ValueError(f"pid_gains must be a factor > 1 or None, got {self.pid_gains!r}")
        for k in ("randomize_gain", "randomize_time"):
            if not 0.0 <= getattr(self, k) < 1.0:
                raise ValueError(f"{k} must lie in [0, 1), got {getattr(self, k)!r}")
        if self.reward is not None and self.reward not in ("linear", "polar", "case"):
            raise ValueError(f"reward={self.reward!r} is unknown; allowed: ['case', 'linear', 'polar', None]")


    # --- derived ---------------------------------------------------------------------------
    @property
    def off_policy(self) -> bool:
        from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
        return issubclass(algorithm_class(self.algo), OffPolicyAlgorithm)

    @property
    def noise_sigma(self) -> float | None:
        """The exploration σ actually used (None: no action noise)."""
        if self.action_noise_sigma is not None:
            return float(self.action_noise_sigma) or None
        return DEFAULT_NOISE.get(self.algo)

    def steps_for(self, case: str) -> int:
        """Training env steps on ``case``: ``train_steps`` or the profile's budget, × ``budget_scale``."""
        table = BUDGETS[PROFILE_ALIASES.get(self.profile, self.profile)]
        base = self.train_steps if self.train_steps is not None else table.get(case, table["*"])
        return max(1, int(round(base * self.budget_scale)))

    def budget_source(self, case: str) -> str:
        """Where :meth:`steps_for` took the budget from (recorded with the model)."""
        profile = PROFILE_ALIASES.get(self.profile, self.profile)
        if self.train_steps is not None:
            return "train_steps"
        if case in BUDGETS[profile]:
            return f"BUDGETS[{profile!r}][{case!r}]"
        return f"BUDGETS[{profile!r}]['*'] (case {case!r} is not listed)"

    def policy_kwargs(self) -> dict[str, Any]:
        arch = list(self.net_arch)
        return {"net_arch": arch if self.off_policy else {"pi": arch, "vf": list(arch)}}

    #: fields that do not change what training produces (excluded from ``training_key``)
    NOT_TRAINING = frozenset({"profile", "cache_dir", "train_steps", "budget_scale", "online"})

    #: fields added after models were cached: part of the key only when set, so that the keys of every
    #: configuration without them (and their cached models) stay what they were
    KEYED_ONLY_IF_SET = frozenset({"integral", "pid_gains", "randomize_gain", "randomize_time", "observe_state"})

    def training_key(self, case: str, steps: int, env: dict[str, Any]) -> str:
        """A file-name-safe key for the model that training on ``case`` for ``steps`` env steps with
        the resolved environment settings ``env`` produces (with the SB3 version)."""
        import stable_baselines3
        d = {k: v for k, v in dataclasses.asdict(self).items()
             if k not in self.NOT_TRAINING and not (k in self.KEYED_ONLY_IF_SET and v == getattr(SB3Config, k))}
        d.update(case=case, steps=steps, env=env, noise=self.noise_sigma, sb3=stable_baselines3.__version__,
                 format=1, net_arch=list(self.net_arch))
        h = hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()[:12]
        return f"sb3_{self.algo.lower()}_{case}_seed{self.seed}_{h}"


def changes_from_sb3_defaults(cfg: SB3Config) -> dict[str, list[Any]]:
    """``{setting: [SB3 default, used]}`` for every hyperparameter that is not SB3's default."""
    out: dict[str, list[Any]] = {}
    arch = cfg.policy_kwargs()["net_arch"]
    default_arch = SB3_DEFAULT_NET_ARCH.get(cfg.algo, "SB3 default")
    if arch != default_arch:
        out["policy_kwargs.net_arch"] = [default_arch, arch]
    if cfg.noise_sigma is not None:
        out["action_noise"] = [None, f"NormalActionNoise(mean=0, sigma={cfg.noise_sigma:g})"]
    return out
