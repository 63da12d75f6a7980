"""Command line: ``python -m bench {run,plan,perf,check,report,paper,scenarios}`` (SPEC §6).

Exit status: 0 success, 1 a check failed (or cells failed), 2 bad usage (one-line message)."""
from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
from pathlib import Path
from typing import Any

from .profiles import PROFILES, case_names, controller_names
from .runfolder import RunFolderError

__all__ = ["main"]


class UsageError(Exception):
    """Bad usage: printed as one line, exit 2."""


class Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # argparse prints usage + message and exits 2
        self.exit(2, f"{self.prog}: error: {message}\n")


def _parser() -> argparse.ArgumentParser:
    cases, ctrls = case_names(), controller_names()
    p = Parser(prog="python -m bench", description="DDPG vs MPC vs PID process-control benchmark.")
    sub = p.add_subparsers(dest="command", required=True, parser_class=Parser)
    _add = sub.add_parser

    def add_parser(*args, **kwargs):   # every command takes --plugin (read before parsing: bench/plugins.py)
        q = _add(*args, **kwargs)
        q.add_argument("--plugin", action="append", metavar="MODULE",
                       help="import MODULE first: a module that registers plants, cases or controllers "
                            "(repeatable; also BENCH_PLUGINS=m1,m2 or the entry-point group drlpc_bench.plugins)")
        return q
    sub.add_parser = add_parser

    r = sub.add_parser("run", help="run cells (case × controller × seed) into a run folder",
                       description="Run the benchmark, or part of it, into a run folder; resumes: finished "
                                   "cells in --out are skipped. Writes metrics.csv, summary.md, figures/.")
    _selection_args(r, cases, ctrls)
    r.add_argument("--out", default=None, help="run folder (default results/<profile>)")
    r.add_argument("--jobs", type=int, default=None, help="worker processes (default: the cores available)")
    r.add_argument("--budget-scale", type=float, default=None, metavar="K",
                   help="multiply the training budgets of the controllers that have one (the SB3 rows) by K")
    r.add_argument("--executor", choices=["local", "ray"], default="local",
                   help="local: a process pool (default); ray: Ray tasks (a local instance, or --address)")
    r.add_argument("--address", default=None, help="Ray cluster address (e.g. HOST:6379 after `ray start --head`)")
    r.add_argument("--no-report", action="store_true", help="skip summary.md and figures")
    changed = r.add_mutually_exclusive_group()
    changed.add_argument("--rerun-changed", action="store_true",
                         help="set aside and rerun finished cells made by another code version or configuration "
                              "(bench/versions.py; default: refuse to resume such a folder)")
    changed.add_argument("--keep-changed", action="store_true",
                         help="keep finished cells made by another code version or configuration (the summary lists "
                              "the versions)")
    r.add_argument("--quiet", action="store_true", help="no progress bar")

    pl = sub.add_parser("plan", help="list the cells a run would plan, their seeds and estimated CPU-hours",
                        description="The cells `run` would plan for the same selection (nothing runs), per "
                                    "controller: split, seeds, cells and the core-hours they are expected to take, "
                                    "estimated from the cell records of a finished run (--costs-from).")
    _selection_args(pl, cases, ctrls)
    pl.add_argument("--costs-from", default=os.path.join("results", "development"), metavar="RUN_DIR",
                    help="run folder whose cell records give the times (default results/development)")
    pl.add_argument("--cores", type=int, action="append", metavar="N",
                    help="also give the wall time on N cores, by arithmetic (repeatable; default 2 and this machine's)")
    pl.add_argument("--cells", action="store_true", help="list every planned cell id with its estimate")

    pf = sub.add_parser("perf", help="action time of every controller and DDPG update throughput",
                        description="Time act() of every controller on every case (as in the runner, one at a "
                                    "time) and DDPG training updates/s; prints figures and writes perf.csv.")
    pf.add_argument("--out", default="results/perf", help="folder for perf.csv (default results/perf)")
    pf.add_argument("--case", action="append", choices=cases, metavar="CASE")
    pf.add_argument("--controller", action="append", metavar="CTRL", help="a registered name or module:Class")
    pf.add_argument("--ddpg-seconds", type=float, default=3.0, help="duration of the DDPG update benchmark")

    c = sub.add_parser("check", help="compare a run's metrics with the committed baseline",
                       description="Compare a run folder's metrics.csv with a baseline; exit 1 naming every "
                                   "metric outside its tolerance. Without RUN_DIR, runs the quick profile first.")
    c.add_argument("run_dir", nargs="?", default=None, help="run folder (default: run the quick profile now)")
    c.add_argument("--baseline", default=None,
                   help="baseline metrics.csv (default results/baseline/<this CPU>/metrics.csv; on a CPU without "
                        "one, another CPU's, whose learner metrics are listed, not counted)")
    c.add_argument("--jobs", type=int, default=None)
    c.add_argument("--write-baseline", action="store_true",
                   help="run the check's selection and write it as the baseline (--baseline or this CPU's)")

    sc = sub.add_parser("scenarios", help="list the stress scenarios (name and what it changes)",
                        description="Every scenario of the stress suite's documented grid, one line each.")
    sc.add_argument("--case", action="append", choices=cases, metavar="CASE")
    rp = sub.add_parser("report", help="(re)write summary.md and figures of a run folder")
    rp.add_argument("run_dir")
    pp = sub.add_parser("paper", help="write the paper reproduction report from a run folder")
    pp.add_argument("run_dir")
    pp.add_argument("--out", default="paper", help="output folder (default paper/)")
    pp.add_argument("--paper-run", default=None,
                    help="also report a run of profile 'paper' (DDPG with Table 1 exactly), e.g. results/paper_ddpg")
    pp.add_argument("--change-run", default=None,
                    help="a run of the plant-change cells with more seeds for their section, e.g. results/plant_change_seeds")
    return p


def _selection_args(r: argparse.ArgumentParser, cases: tuple[str, ...], ctrls: tuple[str, ...]) -> None:
    """What ``run`` and ``plan`` select: suite, scenarios, cases, controllers, profile, seeds."""
    r.add_argument("--all", action="store_true",
                   help="every controller on every case (= --suite nominal; --case/--controller narrow it)")
    r.add_argument("--suite", choices=["nominal", "stress", "drl", "all"], default=None,
                   help="nominal: every controller on every case; stress: the same on every scenario of "
                        "`python -m bench scenarios`; drl: the modern DRL rows on every case and scenario; all: "
                        "everything")
    r.add_argument("--scenario", action="append", metavar="NAME",
                   help="a scenario to run, e.g. siso/mismatch-gain-1.3 (repeatable; its case's nominal cell "
                        "runs too)")
    r.add_argument("--case", action="append", choices=cases, metavar="CASE",
                   help=f"case to run (repeatable): {', '.join(cases)}")
    r.add_argument("--controller", action="append", metavar="CTRL",
                   help=f"controller to run (repeatable): {', '.join(ctrls)}, or module:Class of your own "
                        "controllers.base.Controller subclass")
    r.add_argument("--profile", default="standard", choices=sorted(PROFILES),
                   help="budget profile (default standard); reference: the standard budgets on the sealed test "
                        "seeds (bench/protocol.py)")
    r.add_argument("--seeds", type=int, default=None,
                   help="the first N seeds of the profile's split for every controller: development 0..N-1 "
                        "(N ≤ 10), test 100..100+N-1 (default: the profile's count per controller)")


def _check_selection(a: argparse.Namespace) -> dict[str, Any]:
    """The selection of ``run``/``plan`` as ``plan_cells`` keywords (``UsageError`` for bad usage)."""
    if not a.all and not a.suite and not a.case and not a.controller and not a.scenario:
        raise UsageError("say what to run: --all, --suite, or --case/--controller/--scenario (repeatable)")
    if a.all and a.suite not in (None, "nominal"):
        raise UsageError(f"--all is --suite nominal; it cannot be combined with --suite {a.suite}")
    if a.seeds is not None and a.seeds < 1:
        raise UsageError(f"--seeds must be ≥ 1, got {a.seeds}")
    _resolve_controllers(a.controller)
    everything = (a.all or a.suite) and not a.case and not a.controller   # --case/--controller narrow --all
    return dict(cases=None if everything else a.case, controllers=None if everything else a.controller,
                seeds=a.seeds, scenarios=a.scenario, suite=a.suite or "nominal")


def _check_split(run_dir: Path) -> None:
    """Refuse a folder whose cells mix the protocol's splits (a report must say which one it is)."""
    from .experiment import folder_split
    held = folder_split(run_dir)
    if held == "mixed":
        raise UsageError(f"{run_dir} holds cells of both the development and the test split (or seeds of no split); "
                         "report each split from its own run folder (bench/protocol.py)")


def _run_folder(path: str) -> Path:
    """A run folder to read, its config.json validated (one line for anything else)."""
    from .experiment import is_run_folder
    from .runfolder import read_config
    p = Path(path)
    if not is_run_folder(p):
        raise UsageError(f"{path} is not a run folder (expected config.json and cells/)")
    try:
        read_config(p)
    except RunFolderError as exc:
        raise UsageError(str(exc)) from None
    return p


def cmd_run(a: argparse.Namespace) -> int:
    from .experiment import run_benchmark
    selection = _check_selection(a)
    if a.jobs is not None and a.jobs < 1:
        raise UsageError(f"--jobs must be ≥ 1, got {a.jobs}")
    if a.out is not None and not a.out.strip():
        raise UsageError("--out must name a folder, got an empty string")
    if a.budget_scale is not None and not (math.isfinite(a.budget_scale) and 0 < a.budget_scale <= 1000):
        raise UsageError(f"--budget-scale must be a number in (0, 1000], got {a.budget_scale}")
    if a.budget_scale == 1:   # the budgets as they are: the same folder as without the option
        a.budget_scale = None
    out = a.out or os.path.join("results", a.profile)
    if any(len(part) > 255 for part in Path(out).parts):
        raise UsageError(f"--out {out[:60]}… is too long a path")
    try:
        res = run_benchmark(a.profile, out, **selection, jobs=a.jobs, progress=not a.quiet,
                            executor=a.executor, address=a.address,
                            overrides={"budget_scale": a.budget_scale} if a.budget_scale is not None else None,
                            on_change="rerun" if a.rerun_changed else "keep" if a.keep_changed else "refuse")
    except ValueError as exc:   # RunFolderError, or a selection that plans no cells
        raise UsageError(str(exc)) from None
    if not a.no_report:
        _report(Path(out))
    print(f"{out}: ran {res['ran']} cells, skipped {res['skipped']} finished, {len(res['failed'])} failed, "
          f"{res['wall_s']:.1f} s")
    if res["failed"]:
        print("failed cells: " + ", ".join(res["failed"]) + f" (tracebacks in {out}/errors/)", file=sys.stderr)
        return 1
    return 0


def _resolve_controllers(names: list[str] | None) -> None:
    """Check every ``--controller`` (a registered name or ``module:Class``, which is registered)."""
    from .profiles import controller_entry
    for n in names or []:
        try:
            controller_entry(n)
        except ValueError as exc:
            raise UsageError(str(exc)) from None


def _refresh_metrics(run_dir: Path) -> None:
    """Rebuild metrics.csv from cells/ (the source of truth), unless a run is writing the folder."""
    from .experiment import collect_metrics
    from .runfolder import locked
    try:
        with locked(run_dir):
            collect_metrics(run_dir)
    except RunFolderError:
        pass  # a run holds the folder: use what metrics.csv holds now
    except OSError as exc:
        if not (run_dir / "metrics.csv").is_file():  # e.g. a read-only folder without metrics
            raise UsageError(f"cannot rebuild {run_dir / 'metrics.csv'}: {exc}") from None
    if not (run_dir / "metrics.csv").is_file():
        raise UsageError(f"{run_dir} has no finished cells yet")


def _report(run_dir: Path) -> None:
    from .figures import write_figures
    from .report import write_summary
    _refresh_metrics(run_dir)
    write_figures(run_dir)
    write_summary(run_dir)


def cmd_plan(a: argparse.Namespace) -> int:
    from .experiment import estimate_cost, is_run_folder, plan_cells
    from .profiles import controller_entry, controller_role, get_profile
    from .protocol import format_seeds, split_label
    selection = _check_selection(a)
    for n in a.cores or []:
        if n < 1:
            raise UsageError(f"--cores must be ≥ 1, got {n}")
    profile = get_profile(a.profile)
    try:
        cells = plan_cells(profile, **selection)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    if not is_run_folder(a.costs_from):
        raise UsageError(f"--costs-from {a.costs_from} is not a run folder (expected config.json and cells/)")
    est = estimate_cost(cells, a.costs_from)
    est["role"] = [controller_role(c) for c in est.controller]
    est["family"] = [controller_entry(c).target.rpartition(":")[2] for c in est.controller]
    print(f"profile {profile.name} ({split_label(profile.split)} split, budgets of {profile.budget_profile}): "
          f"{len(cells)} cells; times from {a.costs_from}")
    if a.cells:
        for r in est.itertuples():
            where = r.case if r.scenario == "nominal" else f"{r.case}@{r.scenario}"
            print(f"  {where}__{r.controller}__seed{r.seed}  {r.core_s:9.1f} core-s  ({r.basis}; {r.cpu or '—'})")
    from .profiles import controller_names, ordered
    rows = []
    for ctrl in ordered(est.controller, controller_names()):
        g = est[est.controller == ctrl]
        rows.append((ctrl, g.role.iloc[0], g.family.iloc[0], format_seeds(g.seed), len(g), g.core_s.sum() / 3600,
                     ", ".join(sorted(set(x for c in g.cpu for x in c.split("/") if x))) or "—",
                     int((g.basis == "none").sum())))
    w = max([len("controller")] + [len(r[0]) for r in rows])
    print(f"  {'controller':<{w}}  {'role':<11}  {'family':<14}  {'seeds':<8}  {'cells':>5}  {'core-h':>7}  times from")
    for ctrl, role, fam, seeds, n, h, cpu, none in rows:
        extra = f" ({none} cells without an estimate)" if none else ""
        print(f"  {ctrl:<{w}}  {role:<11}  {fam:<14}  {seeds:<8}  {n:>5}  {h:7.2f}  {cpu}{extra}")
    for key, title in (("role", "per role"), ("family", "per family (controller class)")):
        parts = [f"{k} {g.core_s.sum() / 3600:.2f}" for k, g in est.groupby(key, sort=False)]
        print(f"  {title}: " + ", ".join(parts) + " core-h")
    total = est.core_s.sum()
    print(f"  total: {total / 3600:.2f} core-h ({int(est.basis.eq('none').sum())} cells without an estimate)")
    for n in a.cores or sorted({2, os.cpu_count() or 2}):
        print(f"  on {n} cores: ≥ {total / 3600 / n:.2f} h wall (the core-hours / {n}, every core busy)")
    return 0


def _writable(folder: Path, what: str) -> None:
    """Refuse, before any work, an output folder that cannot be created or written."""
    from .runfolder import check_writable
    try:
        check_writable(folder, what)
    except RunFolderError as exc:
        raise UsageError(str(exc)) from None


def cmd_report(a: argparse.Namespace) -> int:
    from .experiment import missing_cells
    run_dir = _run_folder(a.run_dir)
    _check_split(run_dir)
    _writable(run_dir, "run folder (report writes summary.md and figures/ into it)")
    _report(run_dir)
    missing, _ = missing_cells(run_dir)
    note = f"; {len(missing)} planned cells not finished (see summary.md)" if missing else ""
    print(f"wrote {run_dir / 'summary.md'} and {run_dir / 'figures'}/{note}")
    return 0


def cmd_perf(a: argparse.Namespace) -> int:
    from .perf import run_perf
    if not (math.isfinite(a.ddpg_seconds) and 0.0 < a.ddpg_seconds <= 3600.0):
        raise UsageError(f"--ddpg-seconds must be a number of seconds in (0, 3600], got {a.ddpg_seconds}")
    if not a.out.strip():
        raise UsageError("--out must name a folder, got an empty string")
    try:
        Path(a.out).mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"--out {a.out} is not writable: {exc}") from None
    _resolve_controllers(a.controller)
    run_perf(a.out, cases=a.case, controllers=a.controller, ddpg_seconds=a.ddpg_seconds)
    return 0


def _read_baseline(path: Path) -> "Any":
    """The baseline table, validated: the five columns, at least one row, integer seeds and
    numeric values (NaN allowed: a metric that is undefined, e.g. a t_recover never reached)."""
    import pandas as pd
    try:
        base = pd.read_csv(path)
    except (OSError, ValueError, UnicodeDecodeError) as exc:
        raise UsageError(f"cannot read baseline {path}: {exc}") from None
    missing = {"case", "controller", "seed", "metric", "value"} - set(base.columns)
    if missing:
        raise UsageError(f"baseline {path} lacks columns {sorted(missing)}")
    if base.empty:
        raise UsageError(f"baseline {path} holds no metrics (header only)")
    for col, kind in (("seed", "an integer"), ("value", "a number")):
        num = pd.to_numeric(base[col], errors="coerce")
        missing = base[col].isna() | base[col].map(lambda v: isinstance(v, str) and v.strip().lower() == "nan")
        bad = num.isna() & (~missing if col == "value" else True)
        if col == "seed":
            bad |= num.notna() & (num != num.round())
        if bad.any():
            i = int(bad.idxmax())
            raise UsageError(f"baseline {path} line {i + 2}: {col} {base[col].iloc[i]!r} is not {kind}")
        base[col] = num.astype(int) if col == "seed" else num.astype(float)
    return base


def run_check_selection(out: Path, jobs: int | None = None) -> dict[str, Any]:
    """What ``bench check`` compares with the baseline: the quick profile's nominal cells and its
    stress slice (``CHECK_SCENARIOS``), into ``out``.  ``python -m bench check --write-baseline``
    regenerates the committed baseline from it."""
    from .experiment import run_benchmark
    from .profiles import CHECK_EXTRA, CHECK_SCENARIOS
    failed = run_benchmark("quick", out, jobs=jobs, progress=False)["failed"]
    failed += run_benchmark("quick", out, jobs=jobs, progress=False, scenarios=CHECK_SCENARIOS, suite="stress")["failed"]
    for case, ctrl in CHECK_EXTRA:
        failed += run_benchmark("quick", out, jobs=jobs, progress=False, cases=[case], controllers=[ctrl])["failed"]
    return {"failed": failed}


def cmd_check(a: argparse.Namespace) -> int:
    import shutil

    import pandas as pd
    from .check import baseline_path, compare, host_cpu, same_cpu_baseline, select_baseline, split_learner_differences
    if a.jobs is not None and a.jobs < 1:
        raise UsageError(f"--jobs must be ≥ 1, got {a.jobs}")
    cpu = host_cpu()
    if a.baseline:
        baseline = Path(a.baseline)
        same_cpu = same_cpu_baseline(baseline, cpu)
    elif a.write_baseline:
        baseline, same_cpu = baseline_path(cpu), True
    else:
        baseline, same_cpu = select_baseline(cpu)
        if baseline is None:
            raise UsageError(f"no baseline committed under {baseline_path(cpu).parent.parent}; "
                             "write one with: python -m bench check --write-baseline")
    if a.write_baseline:
        if a.run_dir is not None:
            raise UsageError("--write-baseline runs the check's own selection; give no RUN_DIR")
        scratch = Path(tempfile.mkdtemp(prefix="bench-baseline-"))
        try:
            res = run_check_selection(scratch, a.jobs)
            if res["failed"]:
                print(f"check: cells failed: {', '.join(res['failed'])}; baseline not written", file=sys.stderr)
                return 1
            from .io import atomic_write_text
            atomic_write_text(baseline, (scratch / "metrics.csv").read_text(encoding="utf-8"))
        finally:
            shutil.rmtree(scratch, ignore_errors=True)
        print(f"wrote {baseline}")
        if not a.baseline:     # one committed baseline: those recorded on other CPU models go
            from .check import BASELINE_DIR
            for old in sorted(BASELINE_DIR.glob("*/metrics.csv")):
                if old.resolve() != baseline.resolve():
                    old.unlink()
                    print(f"removed {old} (recorded on another CPU model)")
        return 0
    if not baseline.is_file():
        raise UsageError(f"baseline {baseline} not found")
    base = _read_baseline(baseline)
    scratch = None
    try:
        if a.run_dir is None:
            run_dir = scratch = Path(tempfile.mkdtemp(prefix="bench-check-"))
            res = run_check_selection(run_dir, a.jobs)
            if res["failed"]:
                print(f"check: cells failed: {', '.join(res['failed'])}", file=sys.stderr)
                return 1
        else:
            run_dir = _run_folder(a.run_dir)
            _refresh_metrics(run_dir)
        try:
            run = pd.read_csv(run_dir / "metrics.csv")
        except (OSError, ValueError) as exc:
            raise UsageError(f"cannot read metrics: {exc}") from None
        from .experiment import register_external, run_config
        try:
            register_external(run_config(run_dir).get("external_controllers", {}))
            failures = compare(run, base)
        except ValueError as exc:
            raise UsageError(f"cannot check {run_dir}: {exc}") from None
        n = len(base)
        shown = "a quick-profile run" if scratch is not None else str(run_dir)
        from .check import bound_failures
        below, carried = bound_failures(run)
        for f in carried:
            print(f"  (oracle, not counted) {f}")
        if below:
            print(f"check: {len(below)} cells beat the oracle's full-preview bound:")
        failures = failures + below
        listed: list = []
        if not same_cpu:
            failures, listed = split_learner_differences(failures)
            print(f"check: {baseline} was recorded on {baseline.parent.name}, this CPU is {cpu}: deterministic "
                  "and CPU-independent controllers checked; the other learners' values listed, not "
                  f"counted ({len(listed)} outside tolerance)")
            for f in listed:
                print(f"  (learner, not counted) {f}")
        if failures:
            print(f"check FAILED: {len(failures)} of {n} baseline metrics of {shown} outside tolerance:")
            for f in failures:
                print(f"  {f}")
            return 1
        if listed:
            print(f"check passed for the deterministic and CPU-independent controllers: {shown} against "
                  f"{baseline} ({n} metrics; {len(listed)} values of CPU-dependent learners differ, listed above; "
                  "wall times not checked)")
        else:
            print(f"check passed: {shown} matches {baseline} ({n} metrics; wall times not checked)")
        return 0
    finally:
        if scratch is not None:
            shutil.rmtree(scratch, ignore_errors=True)


def cmd_paper(a: argparse.Namespace) -> int:
    from .paper import write_paper_report
    run_dir = _run_folder(a.run_dir)
    paper_run = _run_folder(a.paper_run) if a.paper_run else None
    change_run = _run_folder(a.change_run) if a.change_run else None
    _writable(Path(a.out), "--out")
    for folder in (run_dir, paper_run, change_run):
        if folder is not None:
            _check_split(folder)
            _refresh_metrics(folder)
    path = write_paper_report(run_dir, Path(a.out), paper_run=paper_run, change_run=change_run)
    print(f"wrote {path}")
    return 0


def cmd_scenarios(a: argparse.Namespace) -> int:
    from plants.scenarios import describe_scenario, scenario_names
    names = [n for c in (a.case or case_names()) for n in scenario_names(c)]
    width = max(map(len, names))
    for n in names:
        print(f"{n:<{width}}  {describe_scenario(n)}")
    print(f"{len(names)} scenarios ({len([n for n in names if not n.endswith('/nominal')])} stressed)")
    return 0


COMMANDS = {"scenarios": cmd_scenarios, "run": cmd_run, "plan": cmd_plan, "perf": cmd_perf, "check": cmd_check, "report": cmd_report, "paper": cmd_paper}


def main(argv: list[str] | None = None) -> int:
    from .plugins import PluginError, load_startup
    argv = sys.argv[1:] if argv is None else list(argv)
    try:   # before the parser: the plug-ins' cases and controllers become choices
        load_startup(argv)
    except PluginError as exc:
        print(f"python -m bench: error: {exc}", file=sys.stderr)
        return 2
    try:
        args = _parser().parse_args(argv)
    except SystemExit as exc:  # --help (0) or an argparse usage error (2, one line already printed)
        return int(exc.code or 0)
    try:
        return COMMANDS[args.command](args)
    except UsageError as exc:
        print(f"python -m bench {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:   # a full disk, a file-size limit, a read-only folder, …: one line naming the path
        where = exc.filename if exc.filename is not None else "a file"
        print(f"python -m bench {args.command}: error: {where}: {exc.strerror or exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        if args.command == "run":
            print("\ninterrupted; finished cells are kept — rerun the same command to resume", file=sys.stderr)
        elif args.command == "check" and args.run_dir is None:
            print("\ninterrupted; the check's scratch run folder is removed — rerun `bench check` to start over",
                  file=sys.stderr)
        else:
            print("\ninterrupted", file=sys.stderr)
        return 130


def _sigterm(signum, frame):  # pragma: no cover - turn SIGTERM into the SIGINT path
    raise KeyboardInterrupt
