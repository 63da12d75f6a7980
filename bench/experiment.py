"""Running the benchmark: cells (case, controller, seed), in parallel, resumable.

The run folder's layout and what makes a cell finished are in :mod:`bench.runfolder`: a run
resumes by skipping the cells whose record and trajectory check out, reruns the others (printing
why), and holds the folder's lock so that no second process writes into it.
"""
from __future__ import annotations

import contextlib
import json
import os
import platform
import shutil
import sys
import time
import traceback
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable

import numpy as np
import pandas as pd

from .check import host_cpu
from .io import atomic_write_json, atomic_write_text, read_json, to_jsonable
from .runfolder import (RunFolderError, check_writable, clean_temporaries, config_digest, locked, read_config, record_path,
                        scan_cells, seal_record, set_aside, sha256_file, trajectory_path)
from .profiles import Profile, case_names, controller_entry, controllers_for_case, get_profile
from .protocol import seeds_split, split_label

__all__ = ["Cell", "plan_cells", "run_cell", "run_benchmark", "collect_metrics", "RunFolderError",
           "METRIC_COLUMNS", "folder_split", "estimate_cost"]

METRIC_COLUMNS = ["case", "scenario", "controller", "seed", "metric", "value"]
NOMINAL = "nominal"
#: the suites of ``bench run --suite``: which controllers (by their registry ``suites``) on which
#: scenarios ("nominal": the case itself; "grid": every scenario of the documented grid)
#: suite -> (the registry suites whose controllers it runs, "nominal" or "grid" of scenarios); the
#: DRL rows run the stress grid like the classical ones: their agents are trained once per (case,
#: seed) and deployed on every scenario of the case, as every other controller is
SUITES = {"nominal": (("nominal",), "nominal"), "stress": (("nominal",), "grid"), "drl": (("drl",), "grid")}


@dataclass(frozen=True)
class Cell:
    """One (case, controller, seed) on one scenario of the case (``nominal``: the case itself)."""

    case: str
    controller: str
    seed: int
    scenario: str = NOMINAL

    @property
    def id(self) -> str:
        where = self.case if self.scenario == NOMINAL else f"{self.case}@{self.scenario}"
        return f"{where}__{self.controller}__seed{self.seed}"

    @property
    def scenario_name(self) -> str:
        return f"{self.case}/{self.scenario}"

    @property
    def design(self) -> tuple[str, str, int]:
        """What the controller is built from: cells that share it share one design/training."""
        return (self.case, self.controller, self.seed)


def _suite_parts(suite: str) -> list[tuple[tuple[str, ...], str]]:
    if suite == "all":
        return [SUITES["stress"], SUITES["drl"]]
    if suite not in SUITES:
        raise ValueError(f"unknown suite {suite!r}; allowed: {sorted(SUITES) + ['all']}")
    return [SUITES[suite]]


def plan_cells(profile: Profile, cases: Iterable[str] | None = None, controllers: Iterable[str] | None = None,
               seeds: int | None = None, scenarios: Iterable[str] | None = None,
               suite: str = "nominal") -> list[Cell]:
    """The cells of a selection: the registered cases (or ``cases``) × the suite's controllers that
    apply to each (or ``controllers``: registered names or ``module:Class``) × seeds × the suite's
    scenarios (or ``scenarios``: full names such as ``siso/mismatch-gain-1.3``, each with its
    case's nominal cell, the reference of the relative metrics).  Repeated names count once.

    Seeds: the first ones of the profile's split (:mod:`bench.protocol`), as many per controller
    as :meth:`Profile.seed_count` gives (the reference profile: 10 or 5 by registry role), or
    ``seeds`` for every controller."""
    import plants
    from plants.scenarios import canonical_scenario, make_world, parse_scenario, scenario_names
    from controllers.registry import REGISTRY
    known = case_names()
    if seeds is not None and (isinstance(seeds, bool) or not isinstance(seeds, int) or seeds < 1):
        raise ValueError(f"--seeds must be an integer ≥ 1, got {seeds!r}")
    wanted = None if not controllers else [controller_entry(c).name for c in dict.fromkeys(controllers)]
    chosen: dict[str, list[str]] | None = None
    if scenarios:
        chosen = {}
        # one spelling per scenario (siso/noise-1.0 is siso/noise-1): files and records use the canonical one
        for name in dict.fromkeys(canonical_scenario(n) for n in scenarios):
            case, _, _ = parse_scenario(name)
            make_world(name, 0)  # a level the family refuses (e.g. det K flips) fails here, before anything runs
            tag = name.split("/", 1)[1]
            chosen.setdefault(case, [NOMINAL])
            if tag not in chosen[case]:
                chosen[case].append(tag)
    if cases:
        cases = list(dict.fromkeys(cases))
    else:
        cases = list(chosen) if chosen is not None else list(known)
    for c in cases:
        if c not in known:
            raise ValueError(f"unknown case {c!r}; allowed: {list(known)}")
    cells: list[Cell] = []
    for suites, scen in _suite_parts(suite):
        for case in cases:
            case_obj = plants.make_case(case)
            if wanted is None:
                names = [k for k, e in REGISTRY.items() if set(e.suites) & set(suites) and e.applies_to(case_obj)]
            else:
                names = [c for c in wanted if controller_entry(c).applies_to(case_obj)]
            if chosen is not None:
                tags = chosen.get(case, [])
            elif scen == "grid":
                tags = [s.split("/", 1)[1] for s in scenario_names(case)]
            else:
                tags = [NOMINAL]
            cells.extend(Cell(case, ctrl, s, tag) for ctrl in names for s in profile.seeds_for(ctrl, seeds)
                         for tag in tags)
    cells = list(dict.fromkeys(cells))
    if not cells:
        raise ValueError("no cells to run for that selection (a pretrained variant runs only on cases that name "
                         "a pretraining case, e.g. plant_change)")
    return cells


#: where a run keeps its trained agents (a controller's ``cache_dir`` option): the pretrained
#: plant_change variant then loads the siso agent of the same seed instead of training it again,
#: and a resumed run reloads the agents an interrupted one had finished training.  Not committed.
AGENTS_DIR = "ddpg_agents"


def build_controller(cell: Cell, profile: Profile, out: str | Path | None = None) -> Any:
    import plants
    from controllers import make_controller
    case = plants.make_case(cell.case, seed=cell.seed)
    e = controller_entry(cell.controller)
    config = profile.controller_config(cell.controller, cell.seed)
    if out is not None and "cache_dir" in e.config_fields():
        config.setdefault("cache_dir", str(Path(out) / AGENTS_DIR))
    return case, make_controller(cell.controller, case, **config)


def _cell_order(cell: Cell) -> tuple:
    """Learning controllers first (they train for minutes, so the pool does not end on one
    straggler); a variant pretrained on another case's agent (which it reuses) after that case's
    cells; then by case and seed."""
    e = controller_entry(cell.controller)
    return (e.deterministic, e.needs_pretrain_case, case_names().index(cell.case), cell.seed)


def external_controllers(cells: Iterable[Cell]) -> dict[str, str]:
    """``{name: "module:Class"}`` of the cells' controllers that are not the benchmark's own
    (recorded in config.json and re-registered in workers and by ``report``/``check``)."""
    from controllers.registry import BUILTIN
    out = {}
    for c in cells:
        e = controller_entry(c.controller)
        if e.name not in BUILTIN:  # a user's module:Class, or a family entry such as sb3_ppo (by name)
            out[e.name] = e.target if not e.target.startswith("controllers.") else e.name
    return out


def register_external(targets: dict[str, str]) -> None:
    """Register controllers recorded by :func:`external_controllers` (idempotent)."""
    from controllers.registry import REGISTRY, resolve
    for name, target in targets.items():
        if name not in REGISTRY:
            resolve(target)


def run_cell(cell: Cell, profile_name: "Profile | str", out: str, prepared: tuple[Any, float] | None = None) -> dict[str, Any]:
    """Prepare (tune/train) and evaluate one cell; write its trajectory and record.

    ``prepared``: a controller already prepared for the cell's design (another scenario of the same
    case, controller and seed) and the seconds its preparation took; it is reset, not rebuilt."""
    _single_thread()
    from .metrics import compute_metrics
    from .runner import run_closed_loop
    profile = _as_profile(profile_name)
    t0 = time.perf_counter()
    if prepared is None:
        ctrl, prep_s = prepare_cell(cell, profile, out)
    else:
        ctrl, prep_s = prepared
    prep = ctrl.prepare(progress=False) or {}
    world = _world(cell)
    traj = run_closed_loop(world, ctrl, seed=cell.seed, name=cell.controller)
    metrics = compute_metrics(traj)
    metrics["prepare_s"] = prep_s
    if cell.scenario != NOMINAL:
        metrics["infeasible_segments"] = float(len(getattr(world, "infeasible", ())))
    for k, v in prep.items():  # numeric design/training figures become metrics too
        if isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool):
            metrics[k] = float(v)
    tpath = trajectory_path(Path(out), cell.id)
    traj.save(str(tpath))
    from .versions import code_version
    record = {"cell": cell.__dict__, "metrics": metrics, "prepare": prep, "describe": _describe(ctrl),
              "wall_s": time.perf_counter() - t0, "cpu": host_cpu(),
              "code_version": code_version(cell.controller), "config_hash": cell_config_hash(cell, profile),
              "trajectory": {"file": tpath.relative_to(out).as_posix(), "sha256": sha256_file(tpath)}}
    if cell.scenario != NOMINAL:
        record.update(slim_scenario_record(cell, record))
        record["infeasible_segments"] = list(getattr(world, "infeasible", ()))
    # the cell (its key), code version and configuration hash are inside the record's checksum
    atomic_write_json(record_path(Path(out), cell.id), seal_record(to_jsonable(record)))   # last: finished now
    err = Path(out) / "errors" / f"{cell.id}.txt"
    if err.exists():
        err.unlink()
    return record


def slim_scenario_record(cell: Cell, record: dict[str, Any]) -> dict[str, Any]:
    """A scenario cell's controller is the nominal cell's (same design, same training): its record
    names that cell instead of repeating the design record and learning curve."""
    nominal = Cell(cell.case, cell.controller, cell.seed).id
    return {"prepare": {"same_as": nominal}, "describe": {"same_as": nominal}}


def cell_config_hash(cell: Cell, profile: Profile) -> str:
    """The hash of what configures the cell's controller: its registry target and options and the
    profile's configuration for it (seed included) — :func:`bench.versions.config_hash`."""
    from .versions import config_hash
    e = controller_entry(cell.controller)
    return config_hash({"target": e.target, "options": dict(e.options),
                        "config": profile.controller_config(cell.controller, cell.seed)})


def prepare_cell(cell: Cell, profile: Profile, out: str | Path | None) -> tuple[Any, float]:
    """Build the cell's controller from the nominal case and prepare it; ``(controller, seconds)``."""
    t0 = time.perf_counter()
    _, ctrl = build_controller(cell, profile, out)
    ctrl.prepare(progress=False)
    return ctrl, time.perf_counter() - t0


def _world(cell: Cell) -> Any:
    """What the closed loop simulates: the nominal case, or the scenario's world."""
    import plants
    if cell.scenario == NOMINAL:
        return plants.make_case(cell.case, seed=cell.seed)
    from plants.scenarios import make_world
    return make_world(cell.scenario_name, cell.seed)


def _describe(ctrl: Any) -> Any:
    try:
        return to_jsonable(ctrl.describe())
    except Exception as exc:  # describing must never lose a finished result
        return {"error": repr(exc)}


def _warm_up(cells: Iterable[Cell]) -> None:
    """Call each controller class's optional ``warm_up()`` once here, before the workers start
    (DDPG compiles its kernels, so that parallel workers load numba's cache rather than writing
    it at the same time)."""
    _single_thread()
    classes = {controller_entry(c.controller).cls() for c in cells}
    for cls in sorted(classes, key=lambda k: k.__name__):
        hook = getattr(cls, "warm_up", None)
        if callable(hook):
            hook()


def _single_thread() -> None:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    if "torch" in sys.modules:
        import torch
        torch.set_num_threads(1)


def _worker(cells: list[Cell], profile_name: "Profile | str", out: str,
            external: dict[str, str] | None = None) -> list[tuple[Cell, str | None]]:
    """Run a task: cells that share one design (case, controller, seed), the first one prepares
    the controller and the others reuse it (reset between runs) — unless it learns during the run,
    when each cell gets a freshly prepared one.  A failure is recorded per cell, never lost."""
    results: list[tuple[Cell, str | None]] = []
    prepared = None
    try:
        register_external(external or {})
    except Exception:
        return [(c, traceback.format_exc()) for c in cells]
    profile = _as_profile(profile_name)
    marker = _marker_path(out, os.getpid())
    for cell in cells:
        _write_marker(marker, cell, cells)
        try:
            if prepared is None or getattr(prepared[0], "learns_online", False):
                prepared = prepare_cell(cell, profile, out)
            run_cell(cell, profile_name, out, prepared)
            results.append((cell, None))
        except Exception:
            prepared = None   # its state may be broken: the next cell builds a fresh one
            results.append((cell, traceback.format_exc()))
    with contextlib.suppress(OSError):
        marker.unlink()
    return results


#: ``<run>/.workers/<pid>.json``: the task a worker process is running and its current cell, so
#: that the driver can name the cells of a worker that died or was interrupted (removed at the
#: task's end and by every run's start)
WORKERS_DIR = ".workers"


def _marker_path(out: str | Path, pid: int) -> Path:
    return Path(out) / WORKERS_DIR / f"{pid}.json"


def _write_marker(marker: Path, cell: Cell, task: list[Cell]) -> None:
    with contextlib.suppress(OSError):   # a marker is a help for messages, never a reason to fail
        marker.parent.mkdir(exist_ok=True)
        marker.write_text(json.dumps({"cell": cell.id, "task": [c.id for c in task]}))


def _read_marker(out: str | Path, pid: int) -> dict[str, Any] | None:
    try:
        m = json.loads(_marker_path(out, pid).read_text())
    except (OSError, ValueError):
        return None
    return m if isinstance(m, dict) and isinstance(m.get("task"), list) else None


def _signal_text(exitcode: int | None) -> str:
    import signal
    if exitcode is None:
        return "no exit status"
    if exitcode < 0:
        try:
            return f"signal {signal.Signals(-exitcode).name}"
        except ValueError:
            return f"signal {-exitcode}"
    return f"exit status {exitcode}"


def _stop_processes(procs: dict[int, Any]) -> None:
    """Kill a pool's worker processes at once (every file they write is atomic, so a kill leaves
    the old file or the new one) and reap them."""
    for proc in procs.values():
        with contextlib.suppress(Exception):
            proc.kill()
    for proc in procs.values():
        with contextlib.suppress(Exception):
            proc.join(5)


def _run_pool(tasks: list[list[Cell]], profile: Profile, out: Path, external: dict[str, str], jobs: int,
              tick: Any) -> None:
    """Run ``tasks`` on a process pool of ``jobs`` workers, handing every cell's outcome to
    ``tick(cell, err)``.  A worker that dies (killed by a signal, e.g. the OOM killer) fails the
    unfinished cells of its task, with the signal, and the run goes on with a fresh pool for the
    other tasks.  On an interrupt (SIGINT/SIGTERM) the queued tasks are dropped and the workers
    killed at once; the cells that were running are printed."""
    from concurrent.futures.process import BrokenProcessPool
    remaining = list(tasks)
    while remaining:
        pool = ProcessPoolExecutor(max_workers=jobs, initializer=_die_with_parent, initargs=(os.getpid(),))
        futs = {pool.submit(_worker, t, profile, str(out), external): t for t in remaining}
        procs = pool._processes   # pid -> Process (the exit codes name a dead worker's signal)
        remaining, broken = [], []
        pending = set(futs)
        try:
            while pending:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for fut in done:
                    try:
                        results = fut.result()
                    except BrokenProcessPool:
                        broken.append(futs[fut])
                        continue
                    for cell, err in results:
                        tick(cell, err)
        except BaseException:
            markers = [m for pid in list(procs) if (m := _read_marker(out, pid)) and "cell" in m]
            running = [m["cell"] for m in markers]
            started = {cid for m in markers for cid in m["task"]}
            queued = sum(len(futs[f]) for f in pending if futs[f][0].id not in started)
            for fut in pending:
                fut.cancel()
            _stop_processes(dict(procs))
            pool.shutdown(wait=True, cancel_futures=True)
            print(f"\ninterrupted: {len(running)} running cells stopped ({', '.join(running) or 'none'}), "
                  f"{queued} queued cells not started", file=sys.stderr)
            raise
        pool.shutdown(wait=True)
        if not broken:
            break
        finished = finished_cells(out)
        dead = {pid: proc.exitcode for pid, proc in dict(procs).items()
                if proc.exitcode not in (None, 0) and proc.exitcode != -15}   # -15: the pool's own terminate()
        culprit: set[str] = set()
        for pid, code in dead.items():
            m = _read_marker(out, pid)
            with contextlib.suppress(OSError):
                _marker_path(out, pid).unlink()
            if m is None:
                continue
            culprit |= set(m["task"])
            for task in broken:
                for cell in task:
                    if cell.id in m["task"] and cell.id not in finished:
                        tick(cell, f"worker process {pid} died ({_signal_text(code)}) while running task "
                                   f"{m['task'][0]}… (cell {m.get('cell')}); e.g. killed by the out-of-memory killer\n")
        for task in broken:
            left = [c for c in task if c.id not in finished and c.id not in culprit]
            if not culprit:   # the dead worker is unknown: fail everything rather than loop
                for cell in left:
                    tick(cell, "a worker process of the pool died and its task is unknown\n")
            elif left:
                remaining.append(left)


def _as_profile(profile: Profile | str) -> Profile:
    """Workers get the run's profile itself (with any ``overrides``), or a profile name."""
    return get_profile(profile) if isinstance(profile, str) else profile


def _tasks(cells: list[Cell]) -> list[list[Cell]]:
    """Cells grouped by design (nominal first in each group); the groups in :func:`_cell_order`.
    A controller that learns during the run (on a case with plant changes) is prepared afresh for
    every cell anyway, so its cells are tasks of their own and run in parallel."""
    import plants
    groups: dict[tuple, list[Cell]] = {}
    for c in cells:
        online = controller_entry(c.controller).learns_online and bool(plants.make_case(c.case).events)
        groups.setdefault(c.design + ((c.scenario,) if online else ()), []).append(c)
    tasks = [sorted(g, key=lambda c: c.scenario != NOMINAL) for g in groups.values()]
    return sorted(tasks, key=lambda g: _cell_order(g[0]))


def finished_cells(out: str | Path) -> set[str]:
    """The cells whose record and trajectory check out (:func:`bench.runfolder.cell_status`)."""
    return {cid for cid, st in scan_cells(out).items() if st.finished}


def _die_with_parent(parent: int) -> None:
    """Pool initializer: a worker ends when the bench process does, even after a kill -9 of it
    (Linux: the kernel's parent-death signal; elsewhere a watchdog thread polling the parent)."""
    import ctypes
    import signal
    import threading
    # the driver handles SIGINT/SIGTERM (it kills its workers at once): a worker ignores a Ctrl-C
    # sent to the whole process group, and dies on SIGTERM as a process does by default
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)   # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass
    if os.getppid() != parent:  # the parent died before the signal was armed
        os._exit(1)

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(1.0)
        os._exit(1)

    threading.Thread(target=watch, daemon=True, name="die-with-parent").start()


def _check_folder(out: Path, profile: Profile) -> None:
    cfg_path = out / "config.json"
    if out.exists() and not out.is_dir():
        raise RunFolderError(f"--out {out} exists and is not a folder")
    if cfg_path.exists():
        cfg = read_config(out)
        if cfg.get("profile") != profile.name:
            raise RunFolderError(
                f"{out} holds a run of profile {cfg.get('profile')!r}; use another --out for profile {profile.name!r}")
        if cfg.get("overrides", {}) != profile.overrides:
            raise RunFolderError(f"{out} holds a run with overrides {cfg.get('overrides', {})}; use another --out for "
                                 f"{profile.overrides or 'none'}")
        held = folder_split(out)
        if held not in ("empty", profile.split):
            raise RunFolderError(f"{out} holds cells of the {split_label(held)} split; a run of profile {profile.name!r} "
                                 f"({split_label(profile.split)} split) may not add to it — use another --out")
    elif out.is_dir() and any(not _skeleton(p) for p in out.iterdir()):
        raise RunFolderError(f"--out {out} is a non-empty folder that is not a run folder (no config.json)")


def _skeleton(p: Path) -> bool:
    """What a run leaves before it writes config.json (its lock, an empty ``cells/``, a write
    probe, worker markers): a folder holding only these is a run folder being started, or one
    killed at its start — the lock then says whether a run still holds it."""
    if p.name in (".lock", WORKERS_DIR) or p.name.startswith(".write_probe."):
        return True
    return p.name == "cells" and p.is_dir() and not any(p.iterdir())


def run_benchmark(profile_name: str, out: str | Path, cases: Iterable[str] | None = None,
                  controllers: Iterable[str] | None = None, seeds: int | None = None, jobs: int | None = None,
                  progress: bool = True, scenarios: Iterable[str] | None = None,
                  suite: str = "nominal", executor: str = "local", address: str | None = None,
                  overrides: dict[str, Any] | None = None, on_change: str = "refuse") -> dict[str, Any]:
    """Run (or resume) the selected cells into ``out``; then write metrics.csv.  Returns a summary
    ``{"ran": n, "skipped": n, "failed": [...], "wall_s": s, "changed": n, "interrupted": [...]}``.

    ``on_change``: what to do with finished cells of the selection whose code version or
    configuration hash differs from the current one (:mod:`bench.versions`): ``"refuse"`` (one-line
    ``RunFolderError``, nothing written), ``"rerun"`` (set aside to ``invalid/`` and rerun) or
    ``"keep"`` (kept; the summary lists the versions).  Records without a version (written before
    versions were recorded) are kept and counted as "version unrecorded"."""
    if on_change not in ON_CHANGE:
        raise RunFolderError(f"unknown on_change {on_change!r}; allowed: {list(ON_CHANGE)}")
    profile = get_profile(profile_name)
    if overrides:  # e.g. --budget-scale: a profile of its own, so that the run folder says so
        profile = profile.with_overrides(overrides)
    cells = plan_cells(profile, cases, controllers, seeds, scenarios, suite)
    out = Path(out)
    _check_folder(out, profile)
    check_writable(out, "--out")
    if executor not in ("local", "ray"):
        raise RunFolderError(f"unknown executor {executor!r}; allowed: ['local', 'ray']")
    if executor == "ray":
        from .executors import ray_available
        if not ray_available():
            raise RunFolderError("--executor ray needs Ray: pip install -c constraints.txt -e '.[ray]'")
    elif address is not None:
        raise RunFolderError("--address goes with --executor ray")
    if executor == "ray" and address:
        from .executors import check_ray_address
        check_ray_address(address)
    with locked(out):
        return _run_locked(profile, cells, out, jobs, progress, executor, address, on_change)


#: the choices of ``run_benchmark(on_change=…)`` (``bench run --rerun-changed`` / ``--keep-changed``)
ON_CHANGE = ("refuse", "rerun", "keep")


def changed_cells(cells: list[Cell], status: dict[str, Any], profile: Profile) -> dict[str, str]:
    """``{cell id: why}`` of the finished cells whose record names another code version or
    configuration hash than the current ones (records without a version are not listed)."""
    from .versions import code_version
    out: dict[str, str] = {}
    for c in cells:
        st = status[c.id]
        if not st.finished or "code_version" not in st.record:
            continue
        now, was = code_version(c.controller), st.record.get("code_version")
        if was != now:
            out[c.id] = f"code version {was} (now {now})"
        elif st.record.get("config_hash") != cell_config_hash(c, profile):
            out[c.id] = f"configuration {st.record.get('config_hash')} (now {cell_config_hash(c, profile)})"
    return out


def _changed_line(out: Path, changed: dict[str, str]) -> str:
    per: dict[str, int] = {}
    for cid in changed:
        ctrl = cid.split("__")[1]
        per[ctrl] = per.get(ctrl, 0) + 1
    first = next(iter(changed.items()))
    return (f"{out}: {len(changed)} finished cells were made by other code or configuration than now ("
            + ", ".join(f"{k} {v}" for k, v in sorted(per.items())) + f"; e.g. {first[0]}: {first[1]}); "
            "rerun them with --rerun-changed, keep them with --keep-changed, or use another --out")


def _adopt_unhashed(out: Path) -> dict[str, str]:
    """The records in ``cells/`` from before records carried a checksum that check out now,
    ``{cell id: file SHA-256}`` (listed in config.json once, see :mod:`bench.runfolder`)."""
    from .runfolder import cell_status
    d = out / "cells"
    listed = {}
    for p in sorted(d.glob("*.json")) if d.is_dir() else []:
        st = cell_status(out, p.stem, True, None)
        if st.finished and "record_sha256" not in st.record:
            listed[p.stem] = sha256_file(p)
    return listed


def _plugins(cfg: dict[str, Any]) -> list[str]:
    """The run's plug-in modules: those recorded before and those loaded now (bench/plugins.py)."""
    from .plugins import LOADED
    return list(dict.fromkeys([*(cfg.get("plugins") or []), *LOADED]))


def _run_locked(profile: Profile, cells: list[Cell], out: Path, jobs: int | None, progress: bool,
                executor: str = "local", address: str | None = None, on_change: str = "refuse") -> dict[str, Any]:
    from .versions import code_version
    clean_temporaries(out)
    shutil.rmtree(out / WORKERS_DIR, ignore_errors=True)   # markers of a killed run
    (out / "cells").mkdir(exist_ok=True)
    cfg_path = out / "config.json"
    cfg = read_config(out) if cfg_path.exists() else {"profile": profile.name, "cells": []}
    status = scan_cells(out, [c.id for c in cells])
    changed = changed_cells(cells, status, profile)
    if changed and on_change == "refuse":
        raise RunFolderError(_changed_line(out, changed))
    if "unhashed_records" not in cfg:
        cfg["unhashed_records"] = _adopt_unhashed(out)
    known = {tuple(c) for c in cfg.get("cells", [])}
    cfg["cells"] = sorted(known | {(c.case, c.controller, c.seed) + ((c.scenario,) if c.scenario != NOMINAL else ())
                                   for c in cells})
    external = {**cfg.get("external_controllers", {}), **external_controllers(cells)}
    seeds: dict[str, set[int]] = {}
    for c in cfg["cells"]:
        seeds.setdefault(c[1], set()).add(int(c[2]))
    cfg.update(profile=profile.name, profile_description=profile.description, controller_config=profile.config,
               overrides=profile.overrides, split=profile.split, budgets=profile.budget_profile,
               seeds={k: sorted(v) for k, v in seeds.items()},
               external_controllers=external, plugins=_plugins(cfg), python=sys.version.split()[0],
               platform=platform.platform(),
               versions=_versions(), code_version=_code_version())
    cfg["code_versions"] = {**(cfg.get("code_versions") or {}),
                            **{ctrl: code_version(ctrl) for ctrl in sorted({c.controller for c in cells})}}
    cfg["config_sha256"] = config_digest(cfg)
    atomic_write_json(cfg_path, cfg)

    for cid, st in status.items():
        if not st.finished and st.reason is not None:
            set_aside(out, cid)
            print(f"{cid}: {st.reason}; moved to {out / 'invalid'}/ and rerun", file=sys.stderr)
    if changed and on_change == "rerun":
        for cid, why in changed.items():
            set_aside(out, cid)
            status[cid].finished = False
        print(f"{len(changed)} finished cells made by other code or configuration ("
              f"e.g. {next(iter(changed))}: {next(iter(changed.values()))}); moved to {out / 'invalid'}/ and rerun",
              file=sys.stderr)
    elif changed:
        print(f"{len(changed)} finished cells made by other code or configuration kept (--keep-changed); "
              "summary.md lists the versions", file=sys.stderr)
    todo = [c for c in cells if not status[c.id].finished]
    jobs = max(1, min(jobs or os.cpu_count() or 1, len({c.design for c in todo}) or 1))
    t0 = time.perf_counter()
    failed: list[tuple[str, str]] = []
    bar = _progress(len(cells), len(cells) - len(todo), progress)
    tasks = _tasks(todo)
    if jobs > 1 and executor == "local":
        _warm_up(todo)
    try:
        if executor == "ray":
            from .executors import run_tasks_ray
            run_tasks_ray(_worker, tasks, profile, out, external, AGENTS_DIR, jobs, address,
                          lambda cell, err: _tick(bar, cell, err, failed, out))
        elif jobs == 1:
            for task in tasks:
                for cell, err in _worker(task, profile, str(out), external):
                    _tick(bar, cell, err, failed, out)
        else:
            _run_pool(tasks, profile, out, external, jobs, lambda cell, err: _tick(bar, cell, err, failed, out))
    finally:
        if bar is not None:
            bar.close()
        shutil.rmtree(out / WORKERS_DIR, ignore_errors=True)
        collect_metrics(out)
    return {"ran": len(todo) - len(failed), "skipped": len(cells) - len(todo), "failed": [c for c, _ in failed],
            "wall_s": time.perf_counter() - t0, "changed": len(changed)}


def _progress(total: int, initial: int, enabled: bool) -> Any:
    if not enabled:
        return None
    from tqdm import tqdm
    return tqdm(total=total, initial=initial, desc="cells", unit="cell", file=sys.stderr, dynamic_ncols=True)


def _tick(bar: Any, cell: Cell, err: str | None, failed: list, out: Path) -> None:
    if err is not None:
        failed.append((cell.id, err))
        try:
            atomic_write_text(out / "errors" / f"{cell.id}.txt", err)   # at once: a later kill keeps it
        except OSError as exc:   # e.g. a full disk: the traceback is still printed below
            print(f"\ncould not write {out / 'errors' / (cell.id + '.txt')}: {exc.strerror or exc}", file=sys.stderr)
        print(f"\n{cell.id} failed:\n{err}", file=sys.stderr)
    if bar is not None:
        bar.set_postfix_str(cell.id)
        bar.update(1)


def _code_version() -> str:
    """The git commit of the benchmark code (``+dirty`` with uncommitted changes to it — results,
    the paper report and Markdown files do not count), or "unknown"."""
    import subprocess
    root = Path(__file__).resolve().parents[1]
    try:
        rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True, text=True,
                             timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--", ".", ":!results",
                                ":!paper", ":!*.md"], cwd=root,
                               capture_output=True, text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return (rev + ("+dirty" if dirty else "")) if rev else "unknown"


def _versions() -> dict[str, str]:
    from importlib import metadata
    out = {}
    for pkg in ("numpy", "scipy", "casadi", "osqp", "control", "torch", "gymnasium", "pandas"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = "missing"
    return out


def collect_metrics(out: str | Path) -> pd.DataFrame:
    """Gather every finished cell into the tidy ``metrics.csv`` (written atomically), with each
    cell's oracle figures (:mod:`bench.oracle`, solved once per task and cached in ``oracle/``); it
    can be rebuilt from ``cells/`` at any time (``report`` does)."""
    out = Path(out)
    from .oracle import ensure_oracles, oracle_rows
    rows = []
    finished = [st.record for st in scan_cells(out).values() if st.finished]
    tasks = sorted({(r["cell"]["case"], r["cell"].get("scenario", NOMINAL), int(r["cell"]["seed"])) for r in finished})
    oracles = ensure_oracles(out, tasks)
    for rec in finished:
        c = rec["cell"]
        key = (c["case"], c.get("scenario", NOMINAL), int(c["seed"]))
        values = {**rec["metrics"], **oracle_rows(rec["metrics"], oracles.get(key))}
        for metric, value in sorted(values.items()):
            rows.append((*key[:2], c["controller"], key[2], metric, float(value)))
    df = pd.DataFrame(rows, columns=METRIC_COLUMNS)
    atomic_write_text(out / "metrics.csv", df.to_csv(index=False, float_format="%.10g"))
    return df


def load_records(out: str | Path) -> list[dict[str, Any]]:
    """The records of the finished cells (in cell-id order)."""
    return [st.record for st in scan_cells(out).values() if st.finished]


def missing_cells(out: str | Path) -> tuple[list[str], dict[str, str]]:
    """Planned cells (config.json) without a finished record, and why each known-bad one is not."""
    cfg = run_config(out)
    planned = [Cell(c[0], c[1], int(c[2]), *c[3:]).id for c in cfg.get("cells", [])]
    status = scan_cells(out, planned)
    missing = [cid for cid in planned if not status[cid].finished]
    return missing, {cid: status[cid].reason for cid in missing if status[cid].reason}


def register_known(cfg: dict[str, Any]) -> None:
    """Register a run's external controllers for reporting; one whose module cannot be imported
    any more is reported under its name only (no label, no colour)."""
    for name, target in (cfg.get("external_controllers") or {}).items():
        try:
            register_external({name: target})
        except ValueError:
            pass


def run_config(out: str | Path) -> dict[str, Any]:
    """The run's ``config.json`` (``{}`` when absent)."""
    p = Path(out) / "config.json"
    return read_config(out) if p.is_file() else {}


def folder_split(out: str | Path) -> str:
    """The split of what a run folder holds — its config.json's planned cells (:func:`bench.protocol.config_split`)
    and the seeds of the records in ``cells/``: ``"dev"``, ``"test"``, ``"mixed"``, ``"none"`` (seeds of
    no split) or ``"empty"``."""
    import re
    cfg = run_config(out)
    seeds = {int(c[2]) for c in cfg.get("cells") or []}
    d = Path(out) / "cells"
    if d.is_dir():
        seeds |= {int(m.group(1)) for p in d.glob("*.json") if (m := re.search(r"__seed(\d+)$", p.stem))}
    if not seeds and "split" not in cfg:
        return "empty"
    return seeds_split(seeds, cfg.get("split"))


def is_run_folder(path: str | Path) -> bool:
    p = Path(path)
    return p.is_dir() and (p / "config.json").is_file() and (p / "cells").is_dir()


def _source_costs(costs_from: str | Path) -> dict[tuple[str, str, str], list[tuple[float, float, str]]]:
    """``{(case, controller, scenario): [(prepare_s, wall_s, cpu), …]}`` of a run folder's finished
    cells (one entry per seed)."""
    out: dict[tuple[str, str, str], list[tuple[float, float, str]]] = {}
    for st in scan_cells(costs_from, verify=False).values():   # the records' times; trajectories not needed
        if st.record is None or not isinstance(st.record.get("metrics"), dict):
            continue
        rec = st.record
        c = rec["cell"]
        prep = rec.get("metrics", {}).get("prepare_s")
        out.setdefault((c["case"], c["controller"], c.get("scenario", NOMINAL)), []).append(
            (float(prep) if prep is not None else float("nan"), float(rec.get("wall_s", float("nan"))),
             str(rec.get("cpu", "unknown"))))
    return out


def estimate_cost(cells: list[Cell], costs_from: str | Path) -> pd.DataFrame:
    """What ``cells`` are expected to cost in core-seconds, from the records of a finished run
    (``costs_from``, e.g. ``results/development``; its cells hold ``prepare_s`` — the design or
    training, once per task — and ``wall_s`` — the closed-loop run).  The cells are grouped into
    tasks as a run groups them (:func:`_tasks`: one design per (case, controller, seed), a
    controller that learns online on a case with plant changes prepared per cell); a task costs
    its first cell's preparation plus every cell's run, each the mean over the source's seeds of
    the same (case, controller, scenario) — or, for a scenario the source did not run, of the
    source's cells of that case and controller (``basis`` says which; ``"none"``: no estimate).
    Workers run one thread each, so the wall seconds of a cell are the core-seconds it holds.

    Columns: case, scenario, controller, seed, prepare_s, run_s, core_s, basis, cpu."""
    src = _source_costs(costs_from)
    by_pair: dict[tuple[str, str], list[tuple[str, list]]] = {}
    for (case, ctrl, scen), v in src.items():
        by_pair.setdefault((case, ctrl), []).append((scen, v))

    def lookup(cell: Cell, first: bool) -> tuple[float, float, str, str]:
        key = (cell.case, cell.controller, cell.scenario)
        if key in src:
            v, basis = src[key], "same cell"
        elif (cell.case, cell.controller) in by_pair:
            v, basis = [x for _, vs in by_pair[(cell.case, cell.controller)] for x in vs], "case mean"
        else:
            return float("nan"), float("nan"), "none", ""
        # the task's first cell prepares the design: a nominal cell what the source's nominal cells
        # prepared, a cell of its own task (online learning on plant changes) what that cell did
        prep = float(np.nanmean([p for p, _, _ in v])) if first else 0.0
        run = float(np.nanmean([w for _, w, _ in v]))
        cpus = sorted({c for _, _, c in v})
        return prep, run, basis, "/".join(cpus)

    rows = []
    for task in _tasks(list(cells)):
        for i, cell in enumerate(task):
            prep, run, basis, cpu = lookup(cell, i == 0)
            rows.append((cell.case, cell.scenario, cell.controller, cell.seed, prep, run, prep + run, basis, cpu))
    return pd.DataFrame(rows, columns=["case", "scenario", "controller", "seed", "prepare_s", "run_s", "core_s",
                                       "basis", "cpu"])
