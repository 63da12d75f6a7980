"""Benchmark profiles: which cells run and with which budgets (one place for these choices).

Case and controller names are read from their registries (:mod:`plants.registry`,
:mod:`controllers.registry`); nothing here types one."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

__all__ = ["Profile", "PROFILES", "CHECK_SCENARIOS", "CHECK_EXTRA", "get_profile", "case_names", "controller_names", "controller_entry",
           "controllers_for_case", "controller_role", "ROLES", "budget_profile"]


def case_names() -> tuple[str, ...]:
    import plants
    return plants.case_names()


def controller_names() -> tuple[str, ...]:
    from controllers.registry import controller_names as names
    return names()


def controller_entry(name: str) -> Any:
    """The registry entry of a bench controller name or ``module:Class`` (``ValueError`` if unknown)."""
    from controllers.registry import resolve
    return resolve(name)


def controllers_for_case(case: str) -> tuple[str, ...]:
    """The registered controllers that run on ``case`` (a variant pretrained on another case runs
    only where the case names one)."""
    import plants
    from controllers.registry import REGISTRY
    c = plants.make_case(case)
    return tuple(n for n, e in REGISTRY.items() if e.applies_to(c))


#: what a controller is, for the protocol's seed counts (read from the registry, never listed):
#: "classical" (``deterministic``), "paper_agent" (the paper's DDPG, ``controllers.registry.PAPER_AGENT``,
#: in any of its case variants: an entry of the same class whose options only choose the ``variant``),
#: "learner" (every other learning controller: the SB3 rows, ``ddpg_dr``, a later formulation)
ROLES = ("classical", "paper_agent", "learner")


def controller_role(controller: str) -> str:
    """``"classical"``, ``"paper_agent"`` or ``"learner"`` of a bench name or ``module:Class``."""
    from controllers.registry import PAPER_AGENT, REGISTRY
    e = controller_entry(controller)
    if e.deterministic:
        return "classical"
    paper = REGISTRY[PAPER_AGENT]
    if e.target == paper.target and set(e.options) <= {"variant"} and set(paper.options) <= {"variant"}:
        return "paper_agent"
    return "learner"


@dataclass(frozen=True)
class Profile:
    """``seeds``: seeds per cell, the first ones of the profile's ``split`` (:mod:`bench.protocol`:
    ``"dev"`` 0 … seeds−1, ``"test"`` 100 …); ``learner_seeds``: the count for the learners that
    are not the paper's agent (:func:`controller_role` ``"learner"``; None: ``seeds``);
    ``config``: per bench-controller config overrides; ``budgets``: the profile whose budgets the
    controllers get (None: this one — the reference profile is the standard one on test seeds).

    Every controller whose configuration has a ``profile`` field gets the budget profile's name
    there (the DDPG and SB3 budgets are named like the bench profiles), and one with a ``seed``
    field gets the cell's seed."""

    name: str
    seeds: int
    description: str
    config: dict[str, dict[str, Any]] = field(default_factory=dict)

    #: options given to every controller whose configuration has the field (``--budget-scale``)
    overrides: dict[str, Any] = field(default_factory=dict)
    split: str = "dev"
    learner_seeds: int | None = None
    budgets: str | None = None

    def __post_init__(self) -> None:
        from .protocol import seeds_of
        seeds_of(self.split, self.seeds)          # a count the split holds (ProtocolError otherwise)
        if self.learner_seeds is not None:
            seeds_of(self.split, self.learner_seeds)

    @property
    def budget_profile(self) -> str:
        return self.budgets or self.name

    def with_overrides(self, overrides: dict[str, Any]) -> "Profile":
        import dataclasses
        return dataclasses.replace(self, overrides={**self.overrides, **overrides})

    def seed_count(self, controller: str) -> int:
        """How many seeds ``controller`` runs in this profile (from its registry role)."""
        if self.learner_seeds is not None and controller_role(controller) == "learner":
            return self.learner_seeds
        return self.seeds

    def seeds_for(self, controller: str, n: int | None = None) -> list[int]:
        """The seeds of ``controller``: the first ``n`` (default :meth:`seed_count`) of the split."""
        from .protocol import seeds_of
        return seeds_of(self.split, self.seed_count(controller) if n is None else n)

    def controller_config(self, controller: str, seed: int) -> dict[str, Any]:
        fields = controller_entry(controller).config_fields()
        cfg = {k: v for k, v in self.overrides.items() if k in fields}
        cfg.update(self.config.get(controller, {}))
        if "profile" in fields:
            cfg.setdefault("profile", self.budget_profile)
        if "seed" in fields:
            cfg["seed"] = seed
        return cfg


#: the stress-suite slice of the regression check (``bench check`` runs it with the quick profile
#: besides the nominal cells): one scenario of every family, on the cases where it applies
CHECK_SCENARIOS = ("siso/mismatch-gain-1.3", "siso/noise-1", "siso/input-step-0.05", "siso/output-step-10",
                   "siso/setpoints-high", "mimo/mismatch-k11-1.02", "mimo/input-drift-0.05", "hvac/mismatch-ua-0.8",
                   "hvac/noise-1", "plant_change/change-gain-0.5")

#: cells of controllers outside the nominal suite that the regression check runs too (quick profile)
CHECK_EXTRA = (("siso", "td3"), ("siso", "td3_residual"), ("siso", "td3_pid_gains"), ("siso", "ddpg_integral"))

PROFILES = {
    "quick": Profile("quick", seeds=1,
                     description="CI smoke run: 1 seed, DDPG trained for seconds (does not learn well)"),
    "standard": Profile("standard", seeds=3,
                        description="the benchmark: 3 seeds, DDPG trained 60 000 (siso), 150 000 (mimo, minibatch 256, actions along the plant's singular directions), 250 000 (hvac) steps (20–30 min in all on 2 cores of a Zen 5 or Sapphire Rapids; ≈ 1 h on a Zen 3)"),
    "paper": Profile("paper", seeds=3,
                     description="Table 1 of the paper exactly (50 000 warm-up steps; hours on a CPU)"),
    "reference": Profile("reference", seeds=10, learner_seeds=5, split="test", budgets="standard",
                         description="the committed reference: the standard profile's budgets on the sealed test "
                                     "seeds (bench/protocol.py), 100–109 for the classical controllers and the "
                                     "paper's DDPG, 100–104 for every other learner"),
}


def budget_profile(name: str) -> str:
    """The profile whose budgets bench profile ``name`` uses (``reference`` → ``standard``); a
    name that is no bench profile is returned as it is."""
    p = PROFILES.get(name)
    return p.budget_profile if p is not None else name


def get_profile(name: str) -> Profile:
    if name not in PROFILES:
        raise ValueError(f"unknown profile {name!r}; allowed: {sorted(PROFILES)}")
    return PROFILES[name]


def ordered(names: Any, registered: tuple[str, ...]) -> list[str]:
    """``names`` (e.g. the controllers present in a metrics table) in registry order, names that
    are not registered (a user's controller whose module is gone) after them, sorted."""
    present = set(names)
    return [n for n in registered if n in present] + sorted(present - set(registered))


def is_deterministic(controller: str) -> bool:
    """The registry's ``deterministic`` for a bench name; False for a name that is not registered."""
    from controllers.registry import REGISTRY
    e = REGISTRY.get(controller)
    return bool(e is not None and e.deterministic)


#: the colour of a controller that cannot be resolved any more (e.g. a user's module that is gone)
UNKNOWN_COLOR = "tab:gray"


def label_color(controller: str) -> tuple[str, str]:
    """Legend label and colour of a bench name (the name and grey if it is not registered or its
    class cannot be imported any more)."""
    from controllers.registry import REGISTRY, resolve
    e = REGISTRY.get(controller)
    try:
        if e is None:   # a family entry (e.g. sb3_ppo) resolves by its name
            e = resolve(controller)
        return e.display_label, e.display_color
    except (ValueError, ImportError, AttributeError):
        return controller, UNKNOWN_COLOR
