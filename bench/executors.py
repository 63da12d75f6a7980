"""Where the cells of a run execute: the local process pool (default) or Ray tasks on a cluster.

Both take the same tasks (cells that share one design, :func:`bench.experiment._tasks`) and give the
same results; the run folder, its lock, resume and error semantics stay with the driver.  With Ray a
task runs in a scratch folder on whichever node Ray picks — nodes need not share a file system —
and returns its records, trajectories and any agents it trained; the driver writes them into the run
folder (trajectory first, record last, each atomically) and into its agent cache.  Ray is imported
only when it is selected (``pip install -e '.[ray]'``).
"""
from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path
from typing import Any, Callable, Iterable

__all__ = ["EXECUTORS", "run_tasks_ray", "ray_available", "check_ray_address"]

EXECUTORS = ("local", "ray")
#: seconds to wait for a Ray cluster's address to accept a connection
CONNECT_TIMEOUT_S = 10.0


def check_ray_address(address: str, timeout: float = CONNECT_TIMEOUT_S) -> None:
    """Refuse, in one line (``ValueError``), a Ray ``address`` that is not ``HOST:PORT`` (or
    ``auto``/``ray://HOST:PORT``) or does not accept a TCP connection within ``timeout`` seconds —
    ``ray.init`` would otherwise retry for minutes while the run holds its folder's lock."""
    import socket
    if address == "auto":
        return
    hostport = address[len("ray://"):] if address.startswith("ray://") else address
    host, sep, port = hostport.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"--address {address!r} is not HOST:PORT (e.g. 10.0.0.5:6379), ray://HOST:PORT or auto")
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout).close()
    except OSError as exc:
        raise ValueError(f"--address {address}: no Ray cluster reachable within {timeout:g} s "
                         f"({exc.strerror or type(exc).__name__}); start one with `ray start --head` or check the "
                         "address") from None


def ray_available() -> bool:
    try:
        import ray  # noqa: F401
    except ImportError:
        return False
    return True


def _is_agent_file(p: Path) -> bool:
    """A finished agent of the cache (a DDPG checkpoint ``.pt``, an SB3 model ``.zip`` and its
    ``.json`` record) — not a lock, a temporary or a set-aside file."""
    return p.is_file() and p.suffix in (".pt", ".zip", ".json") and ".tmp" not in p.name and ".invalid" not in p.name


def _waves(tasks: list[list]) -> list[list[list]]:
    """Tasks in two waves: first every task that trains on its own case, then those of learners on
    a case that names a pretrain case (they reuse the agent trained there, shipped with the second
    wave's cache snapshot instead of being trained again on a node that lacks it)."""
    import plants
    from .profiles import is_deterministic

    def later(task: list) -> bool:
        c = task[0]
        return not is_deterministic(c.controller) and plants.make_case(c.case).pretrain_case is not None
    first, second = [t for t in tasks if not later(t)], [t for t in tasks if later(t)]
    return [w for w in (first, second) if w]


#: prefix of a Ray task's scratch folder, ``bench-ray-<pid>-<random>`` in the temporary directory
_SCRATCH = "bench-ray-"


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:          # e.g. another user's process: it exists
        return True
    return True


def sweep_stale_scratch(root: Path | None = None) -> list[Path]:
    """Remove the scratch folders of Ray tasks whose process is gone — a killed driver takes its
    workers with it before their ``finally`` runs — and return them.  Run by every Ray task and
    by the driver before it submits."""
    removed = []
    for p in Path(root or tempfile.gettempdir()).glob(f"{_SCRATCH}*-*"):
        try:
            pid = int(p.name[len(_SCRATCH):].split("-", 1)[0])
        except ValueError:
            continue
        if pid != os.getpid() and not _alive(pid):
            shutil.rmtree(p, ignore_errors=True)
            removed.append(p)
    return removed


def _remote_task(worker: Callable, cells: list, profile_name: Any, external: dict[str, str], agents_dir: str,
                 cache: dict[str, bytes]) -> tuple[list, list[tuple[str, bytes, bytes]], dict[str, bytes]]:
    """Run ``cells`` with ``worker`` (the local pool's task function) in a scratch run folder
    seeded with the driver's agent cache; returns the per-cell errors, ``(cell id, trajectory
    bytes, record bytes)`` of the finished cells and the agents trained here."""
    from .runfolder import record_path, trajectory_path
    sweep_stale_scratch()
    tmp = Path(tempfile.mkdtemp(prefix=f"{_SCRATCH}{os.getpid()}-"))
    try:
        (tmp / agents_dir).mkdir()
        for name, blob in cache.items():
            (tmp / agents_dir / name).write_bytes(blob)
        results = worker(cells, profile_name, str(tmp), external)
        done = [(c.id, trajectory_path(tmp, c.id).read_bytes(), record_path(tmp, c.id).read_bytes())
                for c, err in results if err is None]
        trained = {p.name: p.read_bytes() for p in (tmp / agents_dir).iterdir()
                   if p.name not in cache and _is_agent_file(p)}
        return results, done, trained
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def run_tasks_ray(worker: Callable, tasks: Iterable[list], profile_name: Any, out: Path, external: dict[str, str],
                  agents_dir: str, jobs: int | None, address: str | None,
                  on_result: Callable[[Any, str | None], None]) -> None:
    """Submit every task to Ray (a local instance with ``jobs`` CPUs when no ``address`` is given),
    each run by ``worker(cells, profile_name, out, external)``, and hand each cell's outcome to
    ``on_result`` as its task completes."""
    import ray

    from .io import atomic_open
    from .runfolder import record_path, trajectory_path
    sweep_stale_scratch()
    started = not ray.is_initialized()
    if started:
        kw: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False, "configure_logging": False}
        if address:
            kw["address"] = address
        else:
            kw["num_cpus"] = jobs or os.cpu_count() or 1
        ray.init(**kw)
    try:
        cache_dir = out / agents_dir
        remote = ray.remote(num_cpus=1, max_retries=0)(_remote_task)
        for wave in _waves(list(tasks)):
            cache = {p.name: p.read_bytes() for p in cache_dir.iterdir() if _is_agent_file(p)} \
                if cache_dir.is_dir() else {}
            cache_ref = ray.put(cache)
            pending = {remote.remote(worker, t, profile_name, external, agents_dir, cache_ref): t for t in wave}
            while pending:
                ready, _ = ray.wait(list(pending), num_returns=1)
                ref = ready[0]
                task = pending.pop(ref)
                try:
                    results, done, trained = ray.get(ref)
                except Exception as exc:  # the task itself died (node lost, out of memory, …)
                    for cell in task:
                        on_result(cell, f"Ray task failed: {type(exc).__name__}: {exc}")
                    continue
                cache_dir.mkdir(parents=True, exist_ok=True)
                for name, blob in trained.items():
                    if not (cache_dir / name).exists():
                        with atomic_open(cache_dir / name, "wb") as fh:
                            fh.write(blob)
                written = {cid for cid, _, _ in done}
                for cid, traj, rec in done:
                    with atomic_open(trajectory_path(out, cid), "wb") as fh:
                        fh.write(traj)
                    with atomic_open(record_path(out, cid), "wb") as fh:   # last: the cell is finished now
                        fh.write(rec)
                    err = out / "errors" / f"{cid}.txt"
                    if err.exists():
                        err.unlink()
                for cell, err in results:
                    on_result(cell, err if err is not None or cell.id in written else "result not returned")
    finally:
        if started:
            ray.shutdown()
