"""Controllers of the benchmark, built by name: ``make_controller(name, case, **config)``.

Names live in :mod:`controllers.registry`; each family is a package of the same shape
(``pid/``, ``mpc/``, ``ddpg/``: config, design or training, the law or solver, the controller) and
no family imports another — what they share lives in :mod:`controllers.base` and :mod:`plants`."""
from __future__ import annotations

import dataclasses
import os
import platform
from typing import Any


def _pin_torch_kernels() -> None:
    """Ask PyTorch for its AVX2 kernels on x86-64 (``ATEN_CPU_CAPABILITY``; a value the user set
    wins).  ATen compiles its CPU kernels once per instruction-set level and the levels do not round
    alike: ``normal_`` on ≥ 16 floats draws with 8-lane Sleef only in the AVX2 build, ``uniform_``
    contracts ``a·b + c`` into an FMA only where the build has one.  Every CPU the benchmark
    supports (x86-64 with AVX2+FMA) has the AVX2 build, so the learners' element-wise torch work
    — network initialisation, SB3's noise, Adam — is the same on an AVX-512 CPU (the products are
    ``controllers/matmul.py``'s).  ATen reads the variable at its first kernel call, so this must
    run before any tensor work; importing ``controllers`` first does that."""
    if platform.machine().lower() in ("x86_64", "amd64"):
        os.environ.setdefault("ATEN_CPU_CAPABILITY", "avx2")


_pin_torch_kernels()

from .base import Controller, Measurement, check_measurement
from .registry import REGISTRY, ControllerEntry, controller_names, entry, register_controller, resolve


def controller_class(name: str) -> type[Controller]:
    """The class of a registered name or of ``module:Class``."""
    return resolve(name).cls()


def make_controller(name: str, case: Any, **config: Any) -> Controller:
    """Build controller ``name`` (a registered name or ``module:Class``) for ``case`` (a
    :class:`plants.Case` or a case name).

    ``config`` overrides fields of the controller's configuration dataclass (after the entry's own
    options, e.g. ``variant="pretrained"``, and those the case declares for this name,
    ``Case.controller_options``); an unknown field raises ``ValueError`` naming the allowed ones.  A config class with a ``for_case(case, **options)`` classmethod resolves its
    per-case defaults there (DDPG's profiles); otherwise it is called with the options."""
    e = resolve(name)
    cls = e.cls()
    if isinstance(case, str):
        import plants
        case = plants.make_case(case)
    options = {**e.options, **(getattr(case, "controller_options", None) or {}).get(e.name, {}), **config}
    cfg_cls = getattr(cls, "config_class", None)
    if cfg_cls is None:
        if options:
            raise ValueError(f"controller {name!r} takes no options, got {sorted(options)}")
        return cls(case, None)
    fields = {f.name for f in dataclasses.fields(cfg_cls)}
    unknown = set(options) - fields
    if unknown:
        raise ValueError(f"unknown option(s) {sorted(unknown)} for controller {name!r}; allowed: {sorted(fields)}")
    for_case = getattr(cfg_cls, "for_case", None)
    try:  # a value of the wrong type (e.g. a string or an int beyond the float range) is a usage error
        cfg = for_case(case, **options) if for_case is not None else cfg_cls(**options)
        return cls(case, cfg)
    except (TypeError, OverflowError) as exc:
        raise ValueError(f"controller {name!r}: bad option value in {options} ({exc})") from None


__all__ = ["Controller", "Measurement", "REGISTRY", "ControllerEntry", "make_controller", "controller_class",
           "check_measurement", "controller_names", "entry", "register_controller", "resolve"]
