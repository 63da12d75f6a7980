"""A run folder whose state is what its files say (SPEC §6).

::

    RUN/
      config.json           profile, planned cells, versions
      cells/<id>.json       one finished cell: metrics, the controller's prepare() record, and the
                            name and SHA-256 of its trajectory
      trajectories/<id>.npz closed-loop trajectory of the evaluation scenario
      metrics.csv           tidy table rebuilt from cells/ (at the end of a run, and by report)
      errors/<id>.txt       the traceback of a cell that failed (removed when it later succeeds)
      invalid/              records and trajectories found broken, moved aside (never deleted)
      .lock                 held (flock) by the one process writing the folder

A cell is *finished* only when its record parses, has the expected shape (its ``cell`` — case,
controller, seed, scenario — is the cell its file is named by, its metrics are numbers), matches
its own checksum (``record_sha256``, over everything else in the record: the cell, its code
version and configuration hash, metrics, prepare record), names its trajectory, and the
trajectory's checksum matches the one stored in the record; anything else is rerun, with the
reason printed.  Records written before records carried a checksum (the committed folders) have
none: a folder whose ``config.json`` has no ``unhashed_records`` list accepts them as they are; the
first run of this code in a folder lists them there with their file's SHA-256, and from then on an
unhashed record is accepted only if it is listed and unchanged.  ``config.json`` carries its own
checksum (``config_sha256``) and is validated on reading (:func:`read_config`).  Every file is written to a temporary name unique to the writing process, then
renamed, so a kill at any moment leaves either the old file or the new one.
"""
from __future__ import annotations

import contextlib
import errno
import fcntl
import hashlib
import json
import os
import time
from pathlib import Path
from typing import Any, Iterable, Iterator

from .io import read_json

__all__ = ["RunFolderError", "CellStatus", "cell_status", "scan_cells", "set_aside", "locked", "sha256_file",
           "record_path", "trajectory_path", "clean_temporaries", "record_digest", "seal_record", "read_config",
           "config_digest", "cell_id_of", "check_writable", "RECORD_FORMAT"]

#: 2: records with ``record_sha256``, ``code_version`` and ``config_hash``
RECORD_FORMAT = 2

LOCK = ".lock"


class RunFolderError(ValueError):
    """The folder is not a run folder, is in use, or was made with another profile."""


def record_path(out: Path, cell_id: str) -> Path:
    return Path(out) / "cells" / f"{cell_id}.json"


def trajectory_path(out: Path, cell_id: str) -> Path:
    return Path(out) / "trajectories" / f"{cell_id}.npz"


def sha256_file(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


class CellStatus:
    """``finished``: the record and trajectory are valid; otherwise ``reason`` says why not
    (``None`` for a cell that never started)."""

    __slots__ = ("cell_id", "finished", "reason", "record")

    def __init__(self, cell_id: str, finished: bool, reason: str | None, record: dict[str, Any] | None) -> None:
        self.cell_id, self.finished, self.reason, self.record = cell_id, finished, reason, record


def record_digest(rec: dict[str, Any]) -> str:
    """SHA-256 of a record as JSON (sorted keys, compact), without its ``record_sha256``: the same
    on the dict written and on the dict read back (JSON round-trips Python floats exactly)."""
    from .io import to_jsonable
    body = {k: v for k, v in rec.items() if k != "record_sha256"}
    return hashlib.sha256(json.dumps(to_jsonable(body), sort_keys=True, allow_nan=True,
                                     separators=(",", ":")).encode()).hexdigest()


def seal_record(rec: dict[str, Any]) -> dict[str, Any]:
    """``rec`` with its format and checksum (what :func:`cell_status` verifies)."""
    rec = {**rec, "format": RECORD_FORMAT}
    rec["record_sha256"] = record_digest(rec)
    return rec


def cell_id_of(cell: Any) -> str | None:
    """The cell id a record's ``cell`` names (as :class:`bench.experiment.Cell` spells it), or
    ``None`` when it is not a well-formed cell."""
    if not isinstance(cell, dict):
        return None
    case, ctrl, seed, scen = cell.get("case"), cell.get("controller"), cell.get("seed"), cell.get("scenario", "nominal")
    if not (isinstance(case, str) and isinstance(ctrl, str) and isinstance(scen, str) and case and ctrl and scen
            and isinstance(seed, int) and not isinstance(seed, bool) and seed >= 0):
        return None
    where = case if scen == "nominal" else f"{case}@{scen}"
    return f"{where}__{ctrl}__seed{seed}"


def _shape_problem(rec: Any, cell_id: str) -> str | None:
    """Why a parsed record does not have a record's shape (``None``: it has)."""
    if not isinstance(rec, dict):
        return f"is a JSON {type(rec).__name__}, not a record"
    if not isinstance(rec.get("metrics"), dict) or not isinstance(rec.get("cell"), dict):
        return "lacks its cell or metrics"
    named = cell_id_of(rec["cell"])
    if named is None:
        return "names no well-formed cell (case, controller, seed, scenario)"
    if named != cell_id:
        return f"belongs to cell {named}, not {cell_id}"
    for k, v in rec["metrics"].items():
        if not isinstance(v, (int, float)) or isinstance(v, bool):
            return f"has a metric {k!r} that is not a number"
    return None


def cell_status(out: str | Path, cell_id: str, verify: bool = True,
                unhashed: dict[str, str] | None = None) -> CellStatus:
    """Check one cell's record (and, with ``verify``, its trajectory checksum).  ``unhashed``: the
    folder's list of accepted records without a checksum (``{cell id: file SHA-256}``; ``None``:
    a folder from before records were hashed, whose unhashed records are all accepted)."""
    out = Path(out)
    rp = record_path(out, cell_id)
    if not rp.exists():
        return CellStatus(cell_id, False, None, None)
    try:
        rec = read_json(rp)
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        return CellStatus(cell_id, False, f"record {rp.name} does not parse ({type(exc).__name__})", None)
    why = _shape_problem(rec, cell_id)
    if why is not None:
        return CellStatus(cell_id, False, f"record {rp.name} {why}", None)
    if "record_sha256" in rec:
        if rec["record_sha256"] != record_digest(rec):
            return CellStatus(cell_id, False, f"record {rp.name} does not match its checksum (edited or corrupt)", None)
    elif unhashed is not None:
        listed = unhashed.get(cell_id)
        if listed is None:
            return CellStatus(cell_id, False, f"record {rp.name} has no checksum and is not one of the folder's "
                                              "records from before checksums", None)
        if sha256_file(rp) != listed:
            return CellStatus(cell_id, False, f"record {rp.name} (from before checksums) changed since it was listed "
                                              "in config.json", None)
    traj = rec.get("trajectory")
    if not isinstance(traj, dict) or not isinstance(traj.get("file"), str) or not isinstance(traj.get("sha256"), str):
        return CellStatus(cell_id, False, f"record {rp.name} names no trajectory checksum", rec)
    if verify:
        tp = out / traj["file"]
        if not tp.resolve().is_relative_to(out.resolve()) or not tp.is_file():
            return CellStatus(cell_id, False, f"trajectory {traj['file']} is missing", rec)
        if sha256_file(tp) != traj["sha256"]:
            return CellStatus(cell_id, False, f"trajectory {traj['file']} does not match its checksum", rec)
    return CellStatus(cell_id, True, None, rec)


def scan_cells(out: str | Path, cell_ids: Iterable[str] | None = None, verify: bool = True) -> dict[str, CellStatus]:
    """Status of the given cells (default: every record in ``cells/``)."""
    out = Path(out)
    if cell_ids is None:
        d = out / "cells"
        cell_ids = sorted(p.stem for p in d.glob("*.json") if p.is_file()) if d.is_dir() else []
    unhashed = read_config(out).get("unhashed_records") if (out / "config.json").is_file() else None
    return {cid: cell_status(out, cid, verify, unhashed) for cid in cell_ids}


def config_digest(cfg: dict[str, Any]) -> str:
    """SHA-256 of a run configuration without its ``config_sha256`` (as :func:`record_digest`)."""
    from .io import to_jsonable
    body = {k: v for k, v in cfg.items() if k != "config_sha256"}
    return hashlib.sha256(json.dumps(to_jsonable(body), sort_keys=True, allow_nan=True,
                                     separators=(",", ":")).encode()).hexdigest()


def _config_problem(cfg: Any) -> str | None:
    """Why a parsed config.json is not a run configuration (``None``: it is)."""
    if not isinstance(cfg, dict):
        return f"is a JSON {type(cfg).__name__}, not an object"
    if "config_sha256" in cfg and cfg["config_sha256"] != config_digest(cfg):
        return "does not match its checksum (edited or corrupt)"
    for key, kind in (("profile", str), ("cells", list), ("external_controllers", dict), ("overrides", dict),
                      ("seeds", dict), ("unhashed_records", dict), ("code_versions", dict)):
        if key in cfg and cfg[key] is not None and not isinstance(cfg[key], kind):
            return f"has {key!r} of type {type(cfg[key]).__name__}, expected {kind.__name__}"
    for c in cfg.get("cells") or []:
        if not (isinstance(c, list) and 3 <= len(c) <= 4 and all(isinstance(x, str) for x in c[:2] + c[3:])
                and isinstance(c[2], int) and not isinstance(c[2], bool)):
            return f"plans a cell {str(c)[:60]} that is not [case, controller, seed(, scenario)]"
    for k, v in (cfg.get("external_controllers") or {}).items():
        if not isinstance(v, str):
            return f"names external controller {k!r} by a {type(v).__name__}, not a string"
    plugins = cfg.get("plugins", [])
    if not isinstance(plugins, list) or not all(isinstance(m, str) for m in plugins):
        return "lists its plug-ins as something other than module names"
    for k, v in (cfg.get("unhashed_records") or {}).items():
        if not isinstance(v, str):
            return "lists an unhashed record without its SHA-256"
    return None


def read_config(out: str | Path) -> dict[str, Any]:
    """The folder's ``config.json``, validated (``RunFolderError`` with one line naming the file:
    unreadable, not JSON, not a run configuration, or not matching its checksum), with the run's
    plug-ins loaded (``RunFolderError`` naming a module that cannot be imported)."""
    path = Path(out) / "config.json"
    try:
        cfg = read_json(path)
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        raise RunFolderError(f"{path} is not a readable run configuration: {type(exc).__name__}: "
                             f"{str(exc)[:120]}") from None
    why = _config_problem(cfg)
    if why is not None:
        raise RunFolderError(f"{path} {why}; not a run configuration of this benchmark")
    from .plugins import PluginError, load
    try:   # the run's own cases and controllers (bench/plugins.py)
        load(cfg.get("plugins") or [], why=f"{Path(out)} was run with ")
    except PluginError as exc:
        raise RunFolderError(str(exc)) from None
    return cfg


def set_aside(out: str | Path, cell_id: str) -> list[Path]:
    """Move a broken cell's record and trajectory to ``invalid/`` (stamped), so that it reruns and
    nothing is lost; returns the new paths."""
    out = Path(out)
    dest = out / "invalid"
    dest.mkdir(exist_ok=True)
    stamp = time.strftime("%Y%m%dT%H%M%S")
    moved = []
    for p in (record_path(out, cell_id), trajectory_path(out, cell_id)):
        if p.exists():
            target = dest / f"{p.stem}.{stamp}.{os.getpid()}{p.suffix}"
            os.replace(p, target)
            moved.append(target)
    return moved


@contextlib.contextmanager
def locked(out: str | Path) -> Iterator[None]:
    """Hold the folder's advisory lock for the duration (one writer per run folder).  The kernel
    releases it when the process ends in any way, so a kill -9 leaves no stale lock."""
    path = Path(out) / LOCK
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            if exc.errno not in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
                raise
            try:
                holder = os.pread(fd, 64, 0).decode(errors="replace").strip() or "?"
            except OSError:
                holder = "?"
            raise RunFolderError(f"{out} is in use by another bench run (pid {holder}); wait for it or use "
                                 "another --out") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, str(os.getpid()).encode(), 0)
        try:
            yield
        finally:
            fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)


def check_writable(folder: str | Path, what: str) -> None:
    """Create ``folder`` if needed and write a probe file in it; ``RunFolderError`` with one line
    (naming ``what``) for a path too long, a read-only place or any other file-system error."""
    folder = Path(folder)
    if len(str(folder)) > 4000 or any(len(part) > 255 for part in folder.parts):
        raise RunFolderError(f"{what} {str(folder)[:60]}… is too long a path")
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe = folder / f".write_probe.{os.getpid()}"
        probe.write_text("ok")
        probe.unlink()
    except OSError as exc:
        raise RunFolderError(f"{what} {folder} is not writable: {exc.strerror or exc}") from None


def clean_temporaries(out: str | Path) -> int:
    """Remove temporary files left by a killed writer (call only while holding the lock)."""
    n = 0
    for sub, pattern in (("", ".*.tmp*"), ("cells", ".*.tmp*"), ("trajectories", ".*.tmp*"), ("figures", ".*.tmp*"),
                         ("errors", ".*.tmp*"), ("ddpg_agents", "*.tmp.*")):
        d = Path(out) / sub
        if d.is_dir():
            for p in d.glob(pattern):
                with contextlib.suppress(OSError):
                    p.unlink()
                    n += 1
    return n
