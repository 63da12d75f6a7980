"""Controllers of the benchmark, built by name: ``make_controller(name, case, **config)``."""
from __future__ import annotations

import dataclasses
import importlib
from typing import Any

from .base import Controller, Measurement, check_measurement

#: name -> "module:Class"; imported lazily so that e.g. torch loads only for ddpg
REGISTRY: dict[str, str] = {
    "pid": "controllers.pid:PIDController",
    "lmpc": "controllers.lmpc:LinearMPC",
    "nmpc": "controllers.nmpc:NonlinearMPC",
    "ddpg": "controllers.ddpg:DDPGController",
}


def controller_class(name: str) -> type[Controller]:
    if name not in REGISTRY:
        raise ValueError(f"unknown controller {name!r}; allowed: {sorted(REGISTRY)}")
    module, cls = REGISTRY[name].split(":")
    return getattr(importlib.import_module(module), cls)


def make_controller(name: str, case: Any, **config: Any) -> Controller:
    """Build controller ``name`` for ``case`` (a :class:`plants.Case` or a case name).

    ``config`` overrides fields of the controller's configuration dataclass; an unknown field
    raises ``ValueError`` naming the allowed ones."""
    cls = controller_class(name)
    if isinstance(case, str):
        import plants
        case = plants.make_case(case)
    cfg_cls = cls.config_class  # type: ignore[attr-defined]
    fields = {f.name for f in dataclasses.fields(cfg_cls)}
    unknown = set(config) - fields
    if unknown:
        raise ValueError(f"unknown option(s) {sorted(unknown)} for controller {name!r}; allowed: {sorted(fields)}")
    return cls(case, cfg_cls(**config))


__all__ = ["Controller", "Measurement", "REGISTRY", "make_controller", "controller_class", "check_measurement"]
