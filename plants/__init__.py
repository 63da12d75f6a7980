"""Plants, cases and gymnasium environments of the benchmark (SPEC §1, §2, §6).

    >>> import plants
    >>> plant = plants.make_plant("paper_machine")
    >>> case = plants.make_case("siso")
    >>> import gymnasium; env = gymnasium.make("ProcessControl/PaperMachine-v0")
"""
from __future__ import annotations

from .base import LinearModel, Plant, fmax, vec
from .cases import CASES, Case, PlantChange, Segment, TrainingEpisode, make_case
from .distillation import Distillation
from .env import ENV_IDS, ProcessControlEnv, register_envs
from .heating_coil import HeatingCoil
from .paper_machine import PaperMachine
from .rewards import REWARDS, linear_reward, polar_reward, within_band

PLANTS: dict[str, type[Plant]] = {
    "paper_machine": PaperMachine,
    "distillation": Distillation,
    "heating_coil": HeatingCoil,
}


def make_plant(name: str, **options: float) -> Plant:
    """Build a plant by name with optional parameter overrides, e.g.
    ``make_plant("paper_machine", gain=0.1)`` or ``make_plant("heating_coil", quadratic="seed")``."""
    if name not in PLANTS:
        raise ValueError(f"unknown plant {name!r}; allowed: {sorted(PLANTS)}")
    return PLANTS[name].from_options(**options)


register_envs()

__all__ = [
    "PLANTS", "CASES", "ENV_IDS", "make_plant", "make_case", "Plant", "LinearModel", "Case", "Segment",
    "PlantChange", "TrainingEpisode", "ProcessControlEnv", "PaperMachine", "Distillation", "HeatingCoil",
    "REWARDS", "linear_reward", "polar_reward", "within_band", "fmax", "vec",
]
