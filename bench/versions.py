"""The code version of a cell: what its numbers depend on, and nothing else.

A cell's numbers come from its controller's family (the package of the controller's class, e.g.
``controllers/pid/``, with the shared ``controllers/*.py`` modules the family imports and
``controllers/base.py``), the plants (``plants/``) and the bench modules that simulate and score
it (``bench/runner.py``, ``bench/metrics.py``).  :func:`code_version` is a hash of those sources
as Python syntax trees without docstrings, so a commit elsewhere — a report, the CLI, another
controller family, a comment or a docstring — leaves it unchanged; a change of the family's code or
defaults (e.g. PID's ``tau_c_factor``) changes it.  A controller outside the package (``module:Class``)
is keyed by its module's source file (its package folder for a package).

The version, with the hash of the cell's configuration (:func:`config_hash`), is written into every
new cell record, inside the record's own checksum.  On resume (:func:`bench.experiment.run_benchmark`)
a finished cell whose version or configuration differs from the current one is not mixed silently
with new ones: the run refuses with one line, unless ``on_change="rerun"`` (``bench run
--rerun-changed``: set aside and rerun) or ``"keep"`` (``--keep-changed``: kept, and the report lists
the versions).  A record written before versions were recorded has none: it is accepted as
"version unrecorded" and counted as such in ``summary.md`` (its commit is the one its folder's
``config.json`` names as ``code_version``).
"""
from __future__ import annotations

import ast
import functools
import hashlib
import inspect
import json
import re
import sys
from pathlib import Path
from typing import Any, Iterable

__all__ = ["code_version", "config_hash", "source_files", "UNRECORDED"]

ROOT = Path(__file__).resolve().parents[1]
#: the bench modules a cell's numbers depend on (the closed loop and its metrics)
BENCH_SOURCES = ("bench/runner.py", "bench/metrics.py")
#: what the summary calls a record written before versions were recorded
UNRECORDED = "unrecorded"


def _syntax(path: Path) -> str:
    """The module's syntax tree without docstrings (comments are not in it), or its bytes' hash
    for a file that does not parse."""
    text = path.read_text(encoding="utf-8", errors="replace")
    try:
        tree = ast.parse(text)
    except SyntaxError:
        return "unparsed:" + hashlib.sha256(text.encode()).hexdigest()
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)) and body \
                and isinstance(body[0], ast.Expr) and isinstance(getattr(body[0], "value", None), ast.Constant) \
                and isinstance(body[0].value.value, str):
            node.body = body[1:] or [ast.Pass()]
    return ast.dump(tree, include_attributes=False)


def _py_files(folder: Path) -> list[Path]:
    return sorted(p for p in folder.rglob("*.py") if "__pycache__" not in p.parts)


def source_files(controller: str) -> list[Path]:
    """The source files a cell of ``controller`` depends on (see the module docstring)."""
    from .profiles import controller_entry
    cls = controller_entry(controller).cls()
    module = sys.modules.get(cls.__module__)
    files: list[Path] = []
    ctrl_root = ROOT / "controllers"
    parts = cls.__module__.split(".")
    if parts[0] == "controllers" and len(parts) > 1 and (ctrl_root / parts[1]).is_dir():
        family = _py_files(ctrl_root / parts[1])
        text = "\n".join(p.read_text(encoding="utf-8", errors="replace") for p in family)
        shared = [p for p in sorted(ctrl_root.glob("*.py")) if p.stem not in ("__init__", "registry", "base")
                  and re.search(rf"(\.\.|controllers\.|from \.\. import ){p.stem}\b", text)]
        files = family + shared
    else:
        src = inspect.getsourcefile(module) if module is not None else None
        if src is None:
            raise ValueError(f"controller {controller!r}: the source of {cls.__module__} cannot be found")
        path = Path(src).resolve()
        files = _py_files(path.parent) if path.name == "__init__.py" else [path]
    files += [ctrl_root / "base.py"] + _py_files(ROOT / "plants") + [ROOT / s for s in BENCH_SOURCES]
    return list(dict.fromkeys(files))


def _name(p: Path) -> str:
    try:
        return p.relative_to(ROOT).as_posix()
    except ValueError:
        return p.name


@functools.lru_cache(maxsize=None)
def _digest(files: tuple[tuple[str, Path], ...]) -> str:
    """SHA-256 (16 hex) of ``(name, path)`` pairs: each name with its file's :func:`_syntax`."""
    h = hashlib.sha256()
    for name, p in files:
        h.update(name.encode() + b"\0" + _syntax(p).encode() + b"\0")
    return h.hexdigest()[:16]


def code_version(controller: str) -> str:
    """``src-<16 hex>``: the hash of :func:`source_files` of ``controller`` (cached per process)."""
    return "src-" + _digest(tuple((_name(p), p) for p in source_files(controller)))


def config_hash(config: dict[str, Any]) -> str:
    """SHA-256 (16 hex) of a cell's controller configuration as JSON (sorted keys)."""
    from .io import to_jsonable
    return hashlib.sha256(json.dumps(to_jsonable(config), sort_keys=True, default=str).encode()).hexdigest()[:16]


def count_versions(records: Iterable[dict[str, Any]]) -> dict[tuple[str, str], int]:
    """``{(controller, version): cells}`` of finished records (``unrecorded`` for the old ones)."""
    out: dict[tuple[str, str], int] = {}
    for rec in records:
        key = (str(rec["cell"]["controller"]), str(rec.get("code_version") or UNRECORDED))
        out[key] = out.get(key, 0) + 1
    return out
