"""Plug-ins: modules outside the project that register plants, cases (``plants.register_case``)
or controllers (``controllers.register_controller``) when imported.

Three ways in, all loaded before the CLI's parser is built (so ``--case`` lists their cases):
``--plugin mypkg.module`` (repeatable, any command), the environment variable ``BENCH_PLUGINS``
(comma-separated modules) and the entry-point group ``drlpc_bench.plugins`` of an installed
package (``[project.entry-points."drlpc_bench.plugins"] my_case = "mypkg.module"``).  A run records
the plug-ins it loaded in ``config.json`` (``plugins``); every command that reads the folder loads
them again (:func:`bench.runfolder.read_config`) or stops with one line naming the missing module.
Child processes (the oracle's spawn pool, Ray workers) load them through ``BENCH_PLUGINS``, which
:func:`load` keeps up to date.
"""
from __future__ import annotations

import importlib
import os
from typing import Iterable

__all__ = ["PluginError", "LOADED", "ENV", "GROUP", "load", "from_argv", "load_startup"]

#: the environment variable and the entry-point group plug-ins are read from
ENV, GROUP = "BENCH_PLUGINS", "drlpc_bench.plugins"
#: the modules loaded in this process, in order
LOADED: list[str] = []


class PluginError(ValueError):
    """A plug-in module that cannot be imported (one line)."""


def load(modules: Iterable[str], why: str = "") -> list[str]:
    """Import every module not loaded yet; ``PluginError`` naming the first that fails."""
    for name in modules:
        name = str(name).strip()
        if not name or name in LOADED:
            continue
        try:
            importlib.import_module(name)
        except Exception as exc:   # a missing module or one that fails while registering: one line
            raise PluginError(f"{why}plug-in module {name!r}{', which' if why else ''} cannot be imported "
                              f"({type(exc).__name__}: "
                              f"{str(exc).splitlines()[0] if str(exc) else ''})") from None
        LOADED.append(name)
    os.environ[ENV] = ",".join(LOADED)
    return list(LOADED)


def from_argv(argv: list[str]) -> list[str]:
    """The ``--plugin M`` / ``--plugin=M`` values of a command line (read before parsing)."""
    out = []
    for i, a in enumerate(argv):
        if a == "--plugin" and i + 1 < len(argv):
            out.append(argv[i + 1])
        elif a.startswith("--plugin="):
            out.append(a.split("=", 1)[1])
    return out


def load_startup(argv: list[str] | None = None) -> list[str]:
    """The entry-point group, ``BENCH_PLUGINS`` and the command line's ``--plugin`` modules."""
    from importlib.metadata import entry_points
    names = [ep.value.split(":")[0] for ep in entry_points(group=GROUP)]
    names += [m for m in os.environ.get(ENV, "").split(",") if m.strip()]
    names += from_argv(list(argv or []))
    return load(names)
