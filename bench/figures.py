"""Figures of a run folder (matplotlib, PNG): responses per case (paper Figs. 7–8, 10–12), DDPG
learning curves (Fig. 6), the plant-change run (Figs. 13–14), action time per controller (log
axis), IAE bars with intervals and the performance profiles of the aggregate score (rliable)."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from .check import with_scenario  # noqa: E402
from .experiment import load_records  # noqa: E402
from .profiles import case_names, controller_names, is_deterministic, label_color, ordered  # noqa: E402
from .runner import Trajectory  # noqa: E402
from .stats import summarise  # noqa: E402

__all__ = ["write_figures", "performance_profile_figure", "PERFORMANCE_PROFILES"]

#: file name of the learning-curves figure (also linked by the paper report)
LEARNING_CURVES = "learning_curves.png"
#: file name of the performance-profile figure (linked by summary.md and the paper report)
PERFORMANCE_PROFILES = "performance_profiles.png"
#: a zoom window around each plant-change event: this many steps before and after it
ZOOM_BEFORE, ZOOM_AFTER = 100, 1600


def _save(fig: Any, out: Path) -> Path:
    """Lay out and write a PNG atomically (a temporary file unique to this process, then rename);
    returns ``out``."""
    from .io import atomic_open
    fig.tight_layout()
    try:
        with atomic_open(out, "wb") as fh:
            fig.savefig(fh, dpi=110, format="png")
    finally:
        plt.close(fig)
    return out


#: ``{run folder: [(case, controller, seed, trajectory path)]}`` of the finished nominal cells,
#: read once per :func:`write_figures` (records and trajectory checksums verified)
_FINISHED: dict[str, list[tuple[str, str, int, Path]]] = {}


def _finished_trajectories(run_dir: Path) -> list[tuple[str, str, int, Path]]:
    key = str(Path(run_dir).resolve())
    if key not in _FINISHED:
        from .runfolder import scan_cells
        _FINISHED[key] = [(st.record["cell"]["case"], st.record["cell"]["controller"], int(st.record["cell"]["seed"]),
                           Path(run_dir) / st.record["trajectory"]["file"])
                          for st in scan_cells(run_dir).values()
                          if st.finished and st.record["cell"].get("scenario", "nominal") == "nominal"]
    return _FINISHED[key]


def _trajectory_files(run_dir: Path, case: str) -> dict[str, dict[int, Path]]:
    """The trajectory files of the finished nominal cells of ``case`` (their records name them and
    their checksums match; a stray or unfinished file in ``trajectories/`` is not read):
    ``{controller: {seed: path}}``, controllers in registry order, seeds ascending."""
    found: dict[str, dict[int, Path]] = {}
    for c, ctrl, seed, path in _finished_trajectories(run_dir):
        if c == case:
            found.setdefault(ctrl, {})[seed] = path
    return {ctrl: dict(sorted(found[ctrl].items())) for ctrl in ordered(found, controller_names())}


def _load_trajs(run_dir: Path, case: str, seed: int = 0) -> dict[str, Trajectory]:
    """The trajectories of ``case`` and ``seed`` in the run, by controller, in registry order."""
    return {ctrl: Trajectory.load(str(by_seed[seed])) for ctrl, by_seed in _trajectory_files(run_dir, case).items()
            if seed in by_seed}


def _labels(case: str) -> tuple[list[str], list[str], str]:
    from plants import make_case
    c = make_case(case)
    p = c.plant
    ys = [f"{n} [{u}]" for n, u in zip(p.output_names, p.output_units)]
    us = [f"{n} [{u}]" for n, u in zip(p.input_names, p.input_units)]
    return ys, us, p.time_unit


def response_figure(run_dir: Path, case: str, out: Path, window: tuple[int, int] | None = None) -> Path | None:
    trajs = _load_trajs(run_dir, case)
    if not trajs:
        return None
    ylab, ulab, tu = _labels(case)
    any_t = next(iter(trajs.values()))
    ny, nu = any_t.y.shape[1], any_t.u.shape[1]
    fig, axes = plt.subplots(ny + nu, 1, figsize=(9, 2.3 * (ny + nu) + 0.6), sharex=True)
    axes = np.atleast_1d(axes)
    sl = slice(*window) if window else slice(None)
    for ctrl, tr in trajs.items():
        t = tr.t[sl]
        label, color = label_color(ctrl)
        for j in range(ny):
            axes[j].plot(t, tr.y[sl, j], color=color, lw=1.2, label=label)
        for j in range(nu):
            axes[ny + j].step(t, tr.u[sl, j], where="post", color=color, lw=1.0, label=label)
    t = any_t.t[sl]
    for j in range(ny):
        axes[j].plot(t, any_t.y_sp[sl, j], "k--", lw=1.0, label="setpoint")
        axes[j].fill_between(t, any_t.y_sp[sl, j] - any_t.eps[j], any_t.y_sp[sl, j] + any_t.eps[j],
                             color="k", alpha=0.08, lw=0)
        axes[j].set_ylabel(ylab[j])
    for j in range(nu):
        ax = axes[ny + j]
        ax.axhline(any_t.u_min[j], color="grey", ls=":", lw=1)
        ax.axhline(any_t.u_max[j], color="grey", ls=":", lw=1)
        ax.set_ylabel(ulab[j])
    for ev in any_t.events:
        for ax in axes:
            ax.axvline(ev * any_t.dt, color="grey", ls="-.", lw=1)
    axes[0].legend(loc="best", fontsize=8, ncol=3)
    axes[-1].set_xlabel(f"time [{tu}]")
    fig.suptitle(f"{case}: outputs and inputs (seed 0; dotted lines are the input bounds)")
    return _save(fig, out)


def _curve(rec: dict[str, Any]) -> np.ndarray | None:
    """``(2, episodes)``: the episode returns of a record's learning curve and the environment
    step at each episode's end (the episode count × 200 where a record has no steps)."""
    curve = (rec.get("prepare") or {}).get("learning_curve") or []
    pts = [(e.get("return"), e.get("step")) if isinstance(e, dict) else (e, None) for e in curve]
    pts = [(r, s) for r, s in pts if r is not None]
    if not pts:
        return None
    steps = [s if s is not None else 200 * (i + 1) for i, (_, s) in enumerate(pts)]
    return np.asarray([[r for r, _ in pts], steps], dtype=float)


def learning_curves_figure(run_dir: Path, out: Path) -> Path | None:
    """Per case, the episode returns of every learning controller trained offline (mean over
    seeds and the min–max band) against environment steps on a log axis, so agents with budgets
    of 12 000 to 250 000 steps share one panel; a case that deploys an agent trained on its
    pretrain case shows that training."""
    by_case: dict[str, dict[str, list[np.ndarray]]] = {}
    for r in load_records(run_dir):
        if r["cell"].get("scenario", "nominal") != "nominal":
            continue
        ctrl = r["cell"]["controller"]
        c = None if is_deterministic(ctrl) else _curve(r)
        if c is not None and c.size:
            by_case.setdefault(r["cell"]["case"], {}).setdefault(ctrl, []).append(c)
    if not by_case:
        return None
    cases = ordered(by_case, case_names())
    fig, axes = plt.subplots(1, len(cases), figsize=(4.2 * len(cases), 3.4), squeeze=False)
    for ax, case in zip(axes[0], cases):
        for ctrl in ordered(by_case[case], controller_names()):
            curves = by_case[case][ctrl]
            label, color = label_color(ctrl)
            n = min(c.shape[1] for c in curves)
            A = np.stack([c[0, :n] for c in curves])
            x = np.mean([c[1, :n] for c in curves], axis=0)   # environment steps (seeds align by episode)
            k = max(1, n // 50)
            if k > 1:  # moving average for readability
                A = np.stack([np.convolve(a, np.ones(k) / k, mode="valid") for a in A])
                x = x[k - 1:]
            ax.plot(x, A.mean(axis=0), color=color, label=f"{label}: mean of {len(curves)} seeds")
            if len(curves) > 1:
                ax.fill_between(x, A.min(axis=0), A.max(axis=0), color=color, alpha=0.2)
        ax.set_title(case)
        ax.set_xscale("log")
        ax.set_xlabel("environment steps (log)")
        ax.set_ylabel("episode return (moving average)")
        ax.legend(fontsize=8)
    fig.suptitle("Learning curves (paper Fig. 6); bands: min–max over seeds")
    return _save(fig, out)


#: running-mean window [steps] of the per-seed error lines of ``seeds_figure``
SEEDS_SMOOTH = 50


def seeds_figure(run_dir: Path, case: str, out: Path) -> Path | None:
    """A case with plant changes, every seed of every learning controller in the run: the error
    max_j |y_j − y_sp,j|/ε_j (running mean over ``SEEDS_SMOOTH`` steps, log axis) over the whole
    run, one line per seed, one panel per controller; dash-dotted: the changes; dots: t_learn and
    t_recover of each seed (metrics of the run)."""
    from .metrics import plant_change_metrics
    files = {ctrl: list(by_seed.values()) for ctrl, by_seed in _trajectory_files(run_dir, case).items()
             if not is_deterministic(ctrl)}
    if not files:
        return None
    ctrls = list(files)
    fig, axes = plt.subplots(len(ctrls), 1, figsize=(9, 2.6 * len(ctrls) + 0.6), sharex=True, squeeze=False)
    cmap = plt.get_cmap("viridis")
    for ax, ctrl in zip(axes[:, 0], ctrls):
        paths = files[ctrl]
        for k, path in enumerate(paths):
            tr = Trajectory.load(str(path))
            e = np.max(np.abs(tr.y - tr.y_sp) / tr.eps, axis=1)
            w = min(SEEDS_SMOOTH, len(e))
            sm = np.concatenate([np.cumsum(e[:w - 1]) / np.arange(1, w), np.convolve(e, np.ones(w) / w, mode="valid")])
            color = cmap(k / max(1, len(paths) - 1) * 0.9)
            ax.plot(tr.t, sm, color=color, lw=1.0, label=f"seed {tr.seed}")
            if tr.events:
                m = plant_change_metrics(tr.y, tr.y_sp, tr.eps, tr.dt, tr.events[0])
                for t_mark in (m["t_learn"], tr.events[0] * tr.dt + m["t_recover"]):
                    if np.isfinite(t_mark):
                        i = min(len(e) - 1, int(round(t_mark / tr.dt)))
                        ax.plot(t_mark, sm[i], "o", color=color, ms=4)
            for ev in tr.events:
                ax.axvline(ev * tr.dt, color="grey", ls="-.", lw=1)
        ax.axhline(1.0, color="k", ls="--", lw=0.8)
        ax.set_yscale("log")
        ax.set_ylabel("|e|/ε (running mean)")
        ax.set_title(f"{label_color(ctrl)[0]}: {len(paths)} seeds", fontsize=9)
        ax.legend(fontsize=7, ncol=min(5, len(paths)), loc="upper right")
    axes[-1, 0].set_xlabel(f"time [{_labels(case)[2]}]")
    fig.suptitle(f"{case}: every seed (dots: t_learn, t_recover; dashed: ε; dash-dotted: the plant change)")
    return _save(fig, out)


def _metric(df: pd.DataFrame, metric: str) -> tuple[pd.DataFrame, list[str]]:
    """The rows of one metric and the cases present, in registry order."""
    sub = df[df.metric == metric]
    return sub, ordered(sub.case, case_names())


def act_time_figure(df: pd.DataFrame, out: Path) -> Path | None:
    sub, cases = _metric(df, "act_us_median")
    if sub.empty:
        return None
    ctrls = ordered(sub.controller, controller_names())
    fig, ax = plt.subplots(figsize=(8, 3.8))
    w = 0.8 / max(1, len(ctrls))
    for i, ctrl in enumerate(ctrls):
        vals = [sub[(sub.case == c) & (sub.controller == ctrl)].value.median() for c in cases]
        label, color = label_color(ctrl)
        ax.bar(np.arange(len(cases)) + i * w, vals, w, label=label, color=color)
    ax.set_yscale("log")
    ax.set_xticks(np.arange(len(cases)) + w * (len(ctrls) - 1) / 2, cases)
    ax.set_ylabel("median action time [µs] (log)")
    ax.legend(fontsize=8, ncol=len(ctrls))
    ax.set_title("Compute time per action")
    return _save(fig, out)


def iae_bars_figure(df: pd.DataFrame, out: Path) -> Path | None:
    sub, cases = _metric(df, "iae_norm")
    if sub.empty:
        return None
    fig, axes = plt.subplots(1, len(cases), figsize=(3.4 * len(cases), 3.4), squeeze=False)
    for ax, case in zip(axes[0], cases):
        cs = sub[sub.case == case]
        ctrls = ordered(cs.controller, controller_names())
        means, lo, hi = [], [], []
        for ctrl in ctrls:
            s = summarise(cs[cs.controller == ctrl].value.to_numpy())
            means.append(s["mean"])
            # ≥ 0: with identical values (a deterministic controller on a noise-free case, every
            # seed alike) the bootstrap bounds can round a few ulps past the mean
            lo.append(max(0.0, s["mean"] - s["ci_low"]))
            hi.append(max(0.0, s["ci_high"] - s["mean"]))
        ax.bar(range(len(ctrls)), means, yerr=[lo, hi], capsize=3, color=[label_color(c)[1] for c in ctrls])
        ax.set_xticks(range(len(ctrls)), [label_color(c)[0] for c in ctrls], rotation=30, fontsize=8)
        ax.set_title(case)
        ax.set_ylabel("IAE / Σ|step|")
        if np.nanmax(means) / max(np.nanmin(means), 1e-12) > 30:
            ax.set_yscale("log")
    fig.suptitle("Normalised IAE, mean and 95 % bootstrap CI over seeds")
    return _save(fig, out)


def robustness_figure(df: pd.DataFrame, case: str, out: Path, metric: str = "offset_over_eps") -> Path | None:
    """Heat map controller × scenario of the mean ``metric`` over seeds on a log colour scale, the
    value written in each cell: offset/ε with the ε and 2ε contours drawn between the cells, or the
    gap to the best possible ``iae_ratio`` = IAE / IAE* (:mod:`bench.oracle`; 1 is the best)."""
    from matplotlib.colors import LogNorm

    from .robustness import HOLD, NOMINAL, _scenarios
    gap = metric == "iae_ratio"
    df = with_scenario(df)
    sub = df[(df.case == case) & (df.metric == metric)]
    if sub.empty or set(sub.scenario) <= {NOMINAL}:
        return None
    scen = _scenarios(sub)
    ctrls = ordered(sub.controller, controller_names())
    M = np.full((len(ctrls), len(scen)), np.nan)
    for i, c in enumerate(ctrls):
        for j, s in enumerate(scen):
            v = sub[(sub.controller == c) & (sub.scenario == s)].value.to_numpy(dtype=float)
            v = v[np.isfinite(v)]
            if v.size:
                M[i, j] = v.mean()
    low = 1.0 if gap else 1e-2
    shown = np.clip(M, low, None)
    fig, ax = plt.subplots(figsize=(1.0 + 0.62 * len(scen), 1.4 + 0.45 * len(ctrls)))
    im = ax.imshow(shown, norm=LogNorm(vmin=low, vmax=max(10.0 if gap else 100.0, np.nanmax(shown))),
                   cmap="viridis_r", aspect="auto")
    if not gap and len(ctrls) > 1 and len(scen) > 1:
        cs = ax.contour(np.arange(len(scen)), np.arange(len(ctrls)), np.nan_to_num(shown, nan=1e3),
                        levels=[1.0, HOLD], colors=["white", "red"], linewidths=[1.0, 1.6])
        ax.clabel(cs, fmt={1.0: "ε", HOLD: f"{HOLD:g}ε"}, fontsize=7)
    for i in range(len(ctrls)):
        for j in range(len(scen)):
            if np.isfinite(M[i, j]):
                ax.text(j, i, f"{M[i, j]:.2g}", ha="center", va="center", fontsize=6.5,
                        color="white" if M[i, j] > (10.0 if gap else 3.0) else "black")
    ax.set_xticks(range(len(scen)), scen, rotation=60, ha="right", fontsize=7)
    ax.set_yticks(range(len(ctrls)), [label_color(c)[0] for c in ctrls], fontsize=8)
    if gap:
        fig.colorbar(im, ax=ax, label="IAE / IAE* (mean over seeds, log)")
        ax.set_title(f"{case}: gap to the best possible per scenario (1: the oracle's IAE)", fontsize=9)
    else:
        fig.colorbar(im, ax=ax, label="offset/ε (mean over seeds, log)")
        ax.set_title(f"{case}: offset/ε per scenario (white: ε, red: {HOLD:g}ε)", fontsize=9)
    return _save(fig, out)


def performance_profile_figure(df: pd.DataFrame, out: Path) -> Path | None:
    """Per task set of :func:`bench.stats.task_sets` (nominal cases; every scenario), the
    run-score performance profile of every controller — the fraction of its runs (seeds × tasks)
    with score (offset/ε capped, :func:`bench.stats.score_table`) ≤ τ, on a log τ axis — with its
    stratified-bootstrap 95 % band (rliable); dashed: ε and the stress suite's "held" line."""
    from .robustness import HOLD
    from .stats import SCORE_CAP, performance_profiles, profile_taus, score_table, task_sets
    scores = score_table(df)
    sets = task_sets(scores) if not scores.empty else []
    if not sets:
        return None
    ctrls = ordered(scores.controller, controller_names())
    fig, axes = plt.subplots(len(sets), 1, figsize=(9.5, 3.3 * len(sets) + 0.5), squeeze=False)
    for ax, (_, title, tasks) in zip(axes[:, 0], sets):
        for ctrl, p in performance_profiles(scores, controllers=ctrls, tasks=tasks).items():
            label, color = label_color(ctrl)
            part = "" if p["tasks"] == len(tasks) else f", {p['tasks']} of {len(tasks)} tasks"
            ax.step(p["taus"], p["profile"], where="post", color=color, lw=1.4,
                    label=f"{label} ({p['seeds']} seeds{part})")
            ax.fill_between(p["taus"], p["low"], p["high"], step="post", color=color, alpha=0.15, lw=0)
        for t in (1.0, HOLD):
            ax.axvline(t, color="grey", ls="--", lw=0.8)
        ax.set_xscale("log")
        ax.set_xlim(profile_taus()[0], SCORE_CAP)
        ax.set_ylim(0, 1.02)
        ax.set_xlabel(f"τ: score = offset/ε capped at {SCORE_CAP:g} (log)")
        ax.set_ylabel("fraction of runs with score ≤ τ")
        ax.set_title(f"{title}: {len(tasks)} tasks", fontsize=9)
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))   # outside: the lines stay visible
    fig.suptitle("Performance profiles (rliable), 95 % stratified-bootstrap bands; dashed: ε and "
                 f"{HOLD:g}ε", fontsize=10)
    return _save(fig, out)


def write_figures(run_dir: str | Path) -> list[Path]:
    """Every figure of the run folder (registers the run's external controllers for their labels)."""
    from plants import make_case

    from .experiment import register_known
    from .runfolder import read_config
    run_dir = Path(run_dir)
    _FINISHED.pop(str(run_dir.resolve()), None)   # this call reads the folder as it is now
    if (run_dir / "config.json").is_file():
        register_known(read_config(run_dir))
    fdir = run_dir / "figures"
    fdir.mkdir(parents=True, exist_ok=True)
    everything = with_scenario(pd.read_csv(run_dir / "metrics.csv"))
    df = everything[everything.scenario == "nominal"]
    cases = ordered(df.case, case_names())
    made = []
    for case in cases:
        made.append(response_figure(run_dir, case, fdir / f"{case}_response.png"))
    for case in cases:
        events = make_case(case).events
        if events:  # the run around its first plant change
            t = events[0].t
            made.append(response_figure(run_dir, case, fdir / f"{case}_zoom.png",
                                        window=(max(0, t - ZOOM_BEFORE), t + ZOOM_AFTER)))
            made.append(seeds_figure(run_dir, case, fdir / f"{case}_seeds.png"))
    made.append(learning_curves_figure(run_dir, fdir / LEARNING_CURVES))
    made.append(act_time_figure(df, fdir / "act_time.png"))
    made.append(iae_bars_figure(df, fdir / "iae_norm.png"))
    for case in ordered(everything.case, case_names()):
        made.append(robustness_figure(everything, case, fdir / f"{case}_robustness.png"))
        made.append(robustness_figure(everything, case, fdir / f"{case}_gap.png", metric="iae_ratio"))
    made.append(performance_profile_figure(everything, fdir / PERFORMANCE_PROFILES))
    from .budgets import BUDGETS_FIGURE
    made.append(budget_figure(load_records(run_dir), fdir / BUDGETS_FIGURE))
    return [p for p in made if p is not None]


def budget_figure(records: list[dict[str, Any]], out: Path) -> Path | None:
    """Per case, offset/ε on the development episodes against environment steps (log–log), one
    line per learner (mean over seeds, min–max band)."""
    from .budgets import budget_frame
    frame = budget_frame(records)
    if frame.empty:
        return None
    cases = ordered(frame.case.unique(), case_names())
    fig, axes = plt.subplots(1, len(cases), figsize=(4.4 * len(cases), 3.6), squeeze=False)
    for ax, case in zip(axes[0], cases):
        f = frame[frame.case == case]
        for ctrl in ordered(f.controller.unique(), controller_names()):
            g = f[f.controller == ctrl].groupby("step").offset_over_eps
            x = np.array(sorted(f[f.controller == ctrl].step.unique()))
            label, color = label_color(ctrl)
            mean, lo, hi = g.mean().reindex(x), g.min().reindex(x), g.max().reindex(x)
            ax.plot(x, mean, "o-", color=color, label=label, ms=3)
            ax.fill_between(x, lo, hi, color=color, alpha=0.15)
        ax.axhline(1.0, color="k", lw=0.6, ls="--")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_title(case)
        ax.set_xlabel("environment steps of training")
        ax.set_ylabel("offset/ε on the development episodes")
        ax.legend(fontsize=7)
    fig.suptitle("Learners at equal environment steps (dashed: ε; bands: min–max over seeds)")
    return _save(fig, out)
