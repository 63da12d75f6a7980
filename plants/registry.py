"""The names of this room, in one place: plants, cases and their gymnasium ids (SPEC §6, §7).

Everything else — the controllers, the bench's CLI, tables and figures — reads case and plant
names from here.  A new plant or case joins the whole benchmark by registering once::

    plants.register_plant(MyPlant)                                   # make_plant("my_plant")
    plants.register_case("my_case", build, env_id="ProcessControl/My-v0")   # make_case, bench, gym

``build(seed) -> Case`` builds the case's nominal plant and evaluation scenario.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from .base import Plant
    from .cases import Case

__all__ = ["PLANTS", "CASES", "ENV_IDS", "CaseEntry", "register_plant", "register_case", "unregister_case",
           "make_plant", "make_case", "case_names"]

#: plant name -> class
PLANTS: dict[str, "type[Plant]"] = {}
#: case name -> :class:`CaseEntry` (in registration order: the order of tables and figures)
CASES: dict[str, "CaseEntry"] = {}
#: case name -> gymnasium id (registered with gymnasium at the same time)
ENV_IDS: dict[str, str] = {}


@dataclass(frozen=True)
class CaseEntry:
    """A registered case: ``build(seed) -> Case`` and its gymnasium id (None: no environment)."""

    name: str
    build: "Callable[[int], Case]"
    env_id: str | None = None

    def __call__(self, seed: int = 0) -> "Case":
        return self.build(seed)


def register_plant(cls: "type[Plant]") -> "type[Plant]":
    """Register a :class:`~plants.base.Plant` subclass under its ``name`` (usable as a decorator)."""
    name = getattr(cls, "name", None)
    if not isinstance(name, str) or not name or name == "plant":
        raise ValueError(f"plant class {cls.__name__} needs a class attribute name (a non-empty string)")
    if PLANTS.get(name, cls) is not cls:
        raise ValueError(f"plant name {name!r} is already registered by {PLANTS[name].__name__}")
    PLANTS[name] = cls
    return cls


def register_case(name: str, build: "Callable[[int], Case]", *, env_id: str | None = None,
                  max_episode_steps: int | None = 200, replace: bool = False) -> CaseEntry:
    """Register case ``name`` (``build(seed) -> Case``) and, with ``env_id``, its gymnasium
    environment (``gymnasium.make(env_id)`` then builds ``ProcessControlEnv(case=name,
    time_limit="wrapper")``).  ``max_episode_steps`` goes into the gymnasium spec: the training
    episode length that gymnasium's ``TimeLimit`` wrapper enforces (the paper's 200, §8.1 — give
    the case's ``episode_steps`` when it differs; ``gymnasium.make(env_id, max_episode_steps=N)``
    overrides it, see ``plants.env.ProcessControlEnv``)."""
    if not isinstance(name, str) or not name or "/" in name or "__" in name:
        raise ValueError(f"case name must be a non-empty string without '/' or '__', got {name!r}")
    if name in CASES and not replace:
        raise ValueError(f"case {name!r} is already registered")
    entry = CaseEntry(name, build, env_id)
    CASES[name] = entry
    if env_id is not None:
        import gymnasium as gym
        if env_id in gym.registry and ENV_IDS.get(name) != env_id:
            raise ValueError(f"gymnasium id {env_id!r} is already registered")
        ENV_IDS[name] = env_id
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point="plants.env:ProcessControlEnv", max_episode_steps=max_episode_steps,
                         kwargs={"case": name, "time_limit": "wrapper"})
    return entry


def unregister_case(name: str) -> None:
    """Remove a registered case (and its gymnasium id); for tests and plug-ins."""
    CASES.pop(name, None)
    env_id = ENV_IDS.pop(name, None)
    if env_id is not None:
        import gymnasium as gym
        gym.registry.pop(env_id, None)


def case_names() -> tuple[str, ...]:
    """The registered case names, in registration order."""
    return tuple(CASES)


def make_plant(name: str, **options: float) -> "Plant":
    """Build a plant by name with optional parameter overrides, e.g.
    ``make_plant("paper_machine", gain=0.1)`` or ``make_plant("heating_coil", quadratic="seed")``."""
    if name not in PLANTS:
        raise ValueError(f"unknown plant {name!r}; allowed: {sorted(PLANTS)}")
    return PLANTS[name].from_options(**options)


def make_case(name: str, seed: int = 0) -> "Case":
    """Build a registered case by name (``siso``, ``mimo``, ``hvac``, ``plant_change``, …)."""
    if name not in CASES:
        raise ValueError(f"unknown case {name!r}; allowed: {list(CASES)}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"case seed must be a non-negative integer, got {seed!r}")
    return CASES[name].build(int(seed))
