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

A cell is *finished* only when its record parses, has metrics, names its trajectory, and the
trajectory's checksum matches the one stored in the record; anything else is rerun, with the
reason printed.  Every file is written to a temporary name unique to the writing process, then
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
           "record_path", "trajectory_path", "clean_temporaries"]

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


def cell_status(out: str | Path, cell_id: str, verify: bool = True) -> CellStatus:
    """Check one cell's record (and, with ``verify``, its trajectory checksum)."""
    out = Path(out)
    rp = record_path(out, cell_id)
    if not rp.exists():
        return CellStatus(cell_id, False, None, None)
    try:
        rec = read_json(rp)
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        return CellStatus(cell_id, False, f"record {rp.name} does not parse ({type(exc).__name__})", None)
    if not isinstance(rec, dict) or not isinstance(rec.get("metrics"), dict) or not isinstance(rec.get("cell"), dict):
        return CellStatus(cell_id, False, f"record {rp.name} lacks its cell or metrics", None)
    traj = rec.get("trajectory")
    if not isinstance(traj, dict) or not isinstance(traj.get("file"), str) or not isinstance(traj.get("sha256"), str):
        return CellStatus(cell_id, False, f"record {rp.name} names no trajectory checksum", rec)
    if verify:
        tp = out / traj["file"]
        if not tp.is_file():
            return CellStatus(cell_id, False, f"trajectory {traj['file']} is missing", rec)
        if sha256_file(tp) != traj["sha256"]:
            return CellStatus(cell_id, False, f"trajectory {traj['file']} does not match its checksum", rec)
    return CellStatus(cell_id, True, None, rec)


def scan_cells(out: str | Path, cell_ids: Iterable[str] | None = None, verify: bool = True) -> dict[str, CellStatus]:
    """Status of the given cells (default: every record in ``cells/``)."""
    out = Path(out)
    if cell_ids is None:
        d = out / "cells"
        cell_ids = sorted(p.stem for p in d.glob("*.json")) if d.is_dir() else []
    return {cid: cell_status(out, cid, verify) for cid in cell_ids}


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


def clean_temporaries(out: str | Path) -> int:
    """Remove temporary files left by a killed writer (call only while holding the lock)."""
    n = 0
    for sub in ("", "cells", "trajectories", "figures"):
        d = Path(out) / sub
        if d.is_dir():
            for p in d.glob(".*.tmp*"):
                with contextlib.suppress(OSError):
                    p.unlink()
                    n += 1
    return n
