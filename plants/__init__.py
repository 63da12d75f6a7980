"""Plants, cases and gymnasium environments of the benchmark (SPEC §1, §2, §6).

    >>> import plants
    >>> plant = plants.make_plant("paper_machine")
    >>> case = plants.make_case("siso")
    >>> import gymnasium; env = gymnasium.make("ProcessControl/PaperMachine-v0")

Names (plants, cases, gymnasium ids) live in :mod:`plants.registry`; a new plant or case joins
with :func:`register_plant` / :func:`register_case`.
"""
from __future__ import annotations

from .base import Plant, fmax, vec
from .cases import Case, PlantChange, Segment, TrainingEpisode
from .distillation import Distillation
from .env import ProcessControlEnv
from .heating_coil import HeatingCoil
from .linear import LinearModel, static_gains, steady_state_for_output
from .paper_machine import PaperMachine
from .registry import (CASES, ENV_IDS, PLANTS, CaseEntry, case_names, make_case, make_plant, register_case,
                       register_plant, unregister_case)
from .rewards import REWARDS, linear_reward, polar_reward, within_band

__all__ = [
    "PLANTS", "CASES", "ENV_IDS", "CaseEntry", "make_plant", "make_case", "case_names", "register_plant",
    "register_case", "unregister_case", "Plant", "LinearModel", "static_gains", "steady_state_for_output",
    "Case", "Segment", "PlantChange", "TrainingEpisode", "ProcessControlEnv", "PaperMachine", "Distillation",
    "HeatingCoil", "REWARDS", "linear_reward", "polar_reward", "within_band", "fmax", "vec",
]
