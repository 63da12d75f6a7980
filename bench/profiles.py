"""Benchmark profiles: which cells run and with which budgets (one place for these choices)."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

__all__ = ["Profile", "PROFILES", "get_profile", "CASE_NAMES", "CONTROLLER_NAMES", "controller_entry",
           "controllers_for_case"]

CASE_NAMES = ("siso", "mimo", "hvac", "plant_change")

#: bench-level controller names -> (registry name, extra config).  ``ddpg_pretrained`` is the
#: paper-case-4 variant pretrained offline on siso that keeps learning online (SPEC §2).
_ENTRIES: dict[str, tuple[str, dict[str, Any]]] = {
    "pid": ("pid", {}),
    "lmpc": ("lmpc", {}),
    "nmpc": ("nmpc", {}),
    "ddpg": ("ddpg", {}),
    "ddpg_pretrained": ("ddpg", {"variant": "pretrained"}),
}
CONTROLLER_NAMES = tuple(_ENTRIES)
#: controllers whose result does not depend on a seed (besides the case's disturbance seed)
DETERMINISTIC = ("pid", "lmpc", "nmpc")


def controller_entry(name: str) -> tuple[str, dict[str, Any]]:
    if name not in _ENTRIES:
        raise ValueError(f"unknown controller {name!r}; allowed: {list(CONTROLLER_NAMES)}")
    reg, extra = _ENTRIES[name]
    return reg, dict(extra)


def controllers_for_case(case: str) -> tuple[str, ...]:
    """``ddpg_pretrained`` only makes sense on plant_change."""
    return tuple(c for c in CONTROLLER_NAMES if c != "ddpg_pretrained" or case == "plant_change")


@dataclass(frozen=True)
class Profile:
    """``seeds``: seeds 0 … seeds−1 per cell; ``ddpg_profile``: the DDPG budget (see
    controllers.ddpg); ``config``: per bench-controller config overrides."""

    name: str
    seeds: int
    ddpg_profile: str
    description: str
    config: dict[str, dict[str, Any]] = field(default_factory=dict)

    def controller_config(self, controller: str, seed: int) -> dict[str, Any]:
        reg, extra = controller_entry(controller)
        cfg = {**extra, **self.config.get(controller, {})}
        if reg == "ddpg":
            cfg.setdefault("profile", self.ddpg_profile)
            cfg["seed"] = seed
        return cfg


PROFILES = {
    "quick": Profile("quick", seeds=1, ddpg_profile="quick",
                     description="CI smoke run: 1 seed, DDPG trained for seconds (does not learn well)"),
    "standard": Profile("standard", seeds=3, ddpg_profile="standard",
                        description="the benchmark: 3 seeds, DDPG trained 60 000 (siso), 150 000 (mimo, minibatch 256, actions along the plant's singular directions), 250 000 (hvac) steps (≈ 45 min in all on 2 cores)"),
    "paper": Profile("paper", seeds=3, ddpg_profile="paper",
                     description="Table 1 of the paper exactly (50 000 warm-up steps; hours on a CPU)"),
}


def get_profile(name: str) -> Profile:
    if name not in PROFILES:
        raise ValueError(f"unknown profile {name!r}; allowed: {sorted(PROFILES)}")
    return PROFILES[name]
