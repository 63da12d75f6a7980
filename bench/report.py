"""``summary.md`` of a run folder: the aggregate over tasks and seeds (rliable: IQM with
stratified-bootstrap CIs, probability of improvement, performance profiles; :mod:`bench.stats`),
per-case tables with mean and 95 % bootstrap CI over seeds (and the IQM for the learners), the
plant-change table and the compute-cost table."""
from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, NamedTuple

import numpy as np
import pandas as pd

from . import robustness
from .budgets import budget_lines
from .check import with_scenario
from .experiment import load_records, missing_cells, register_known
from .io import atomic_write_text
from .runfolder import read_config
from .profiles import case_names, controller_names, is_deterministic, ordered
from .protocol import describe
from .formatting import fmt
from .stats import (BOOT_SEED, N_RESAMPLES, SCORE_CAP, SCORE_METRIC, aggregate_iqm, comparison_pairs, ordered_tasks, task_label,
                    performance_profiles, probability_of_improvement, role, score_table, summarise, task_sets)

__all__ = ["write_summary", "summary_tables", "fmt", "stat_table", "Aggregates", "aggregates", "aggregate_table",
           "poi_table", "aggregate_lines", "gap_tables", "gap_sentences", "gap_note", "gap_lines"]

#: columns of the per-case table (metric, header, decimals)
CASE_METRICS = [
    ("iae_norm", "IAE norm", 3), ("iae", "IAE", 2), ("offset", "offset", 4), ("offset_over_eps", "offset/ε", 2),
    ("settling_time", "settling", 1), ("overshoot", "overshoot %", 1), ("input_tv", "input TV", 1),
    ("bound_violations", "bound viol.", 0), ("act_us_median", "act µs (median)", 1),
]
PLANT_CHANGE_METRICS = [
    ("t_learn", "t_learn", 0), ("t_recover", "t_recover", 0), ("iae_before", "IAE before", 1),
    ("iae_after", "IAE after", 1), ("offset", "offset", 4),
]
COST_METRICS = [
    ("act_us_median", "act µs median", 1), ("act_us_p95", "act µs p95", 1), ("prepare_s", "design/training s", 1),
    ("train_steps", "DDPG train steps", 0), ("train_s", "DDPG train s", 1), ("tuning_s", "PID tuning s", 2),
    ("solve_failures", "MPC solve failures", 0), ("learn_us_median", "online learn µs", 0),
]
#: what the paper reported (case 4), for the plant-change table
PAPER_CASE4 = {"t_learn": 2700.0, "t_recover": 1500.0}


def _has_events(case: str) -> bool:
    from plants import make_case
    return bool(make_case(case).events)



def _cell_text(s: dict[str, float], decimals: int, show_iqm: bool) -> str:
    if s["n_finite"] == 0:
        return "—"
    txt = fmt(s["mean"], decimals)
    if s["n_finite"] > 1 and s["ci_high"] > s["ci_low"]:
        txt += f" [{fmt(s['ci_low'], decimals)}, {fmt(s['ci_high'], decimals)}]"
    if show_iqm and s["n_finite"] > 1:
        txt += f"; IQM {fmt(s['iqm'], decimals)}"
    if s["n_finite"] < s["n"]:
        txt += f" ({int(s['n'] - s['n_finite'])}/{int(s['n'])} n/a)"
    return txt


def stat_table(df: pd.DataFrame, case: str, metrics: list[tuple[str, str, int]], controllers: list[str]) -> str:
    sub = df[df.case == case]
    cols = [m for m in metrics if m[0] in set(sub.metric)]
    if sub.empty or not cols:
        return "_no results_\n"
    head = "| controller | " + " | ".join(h for _, h, _ in cols) + " |\n"
    head += "|---|" + "---|" * len(cols) + "\n"
    rows = []
    for ctrl in controllers:
        cs = sub[sub.controller == ctrl]
        if cs.empty:
            continue
        cells = []
        for metric, _, dec in cols:
            vals = cs[cs.metric == metric].value.to_numpy()
            cells.append(_cell_text(summarise(vals), dec, not is_deterministic(ctrl)) if vals.size else "—")
        n = cs.seed.nunique()
        rows.append(f"| {ctrl} (n={n}) | " + " | ".join(cells) + " |")
    return head + "\n".join(rows) + "\n"


def summary_tables(df: pd.DataFrame) -> dict[str, str]:
    """One table per case (registry order), the adaptation table of every case with plant-change
    events (``<case>_adaptation``) and the compute-cost table."""
    controllers = ordered(df.controller, controller_names())
    cases = ordered(df.case, case_names())
    out = {}
    for case in cases:
        out[case] = stat_table(df, case, CASE_METRICS, controllers)
    for case in cases:
        if _has_events(case):
            out[f"{case}_adaptation"] = stat_table(df, case, PLANT_CHANGE_METRICS, controllers)
    out["cost"] = "\n".join(f"**{case}**\n\n" + stat_table(df, case, COST_METRICS, controllers) for case in cases)
    return out


# --- aggregate over tasks and seeds (rliable) -----------------------------------------------------

#: the thresholds of the performance profile the aggregate table quotes: held within ε, and the
#: stress suite's "held" line
PROFILE_POINTS = (1.0, robustness.HOLD)


class Aggregates(NamedTuple):
    """What the reports show of :mod:`bench.stats` for one metrics table: the task sets
    (``stats.task_sets``), the IQM table of each (``{key: DataFrame}``), the performance profile
    at ``PROFILE_POINTS`` on the widest set (``{controller: profile dict}``) and the probability
    of improvement of every pair of ``stats.comparison_pairs`` on the widest set."""

    sets: list[tuple[str, str, list[tuple[str, str]]]]
    iqm: dict[str, pd.DataFrame]
    held: dict[str, dict[str, Any]]
    poi: pd.DataFrame


def aggregates(metrics: pd.DataFrame) -> Aggregates | None:
    """The aggregates of a metrics table (every scenario; None when it has no score)."""
    scores = score_table(metrics)
    if scores.empty:
        return None
    sets = task_sets(scores)
    ctrls = ordered(scores.controller, controller_names())
    iqm_tables = {key: aggregate_iqm(scores, controllers=ctrls, tasks=tasks) for key, _, tasks in sets}
    widest = sets[-1][2]
    held = performance_profiles(scores, taus=PROFILE_POINTS, controllers=ctrls, tasks=widest)
    poi = probability_of_improvement(scores, comparison_pairs(ctrls), tasks=widest)
    return Aggregates(sets, iqm_tables, held, poi)


def _interval_text(point: float, low: float, high: float, decimals: int, fixed: bool = False) -> str:
    """``point [low, high]`` (no interval when it has zero width); ``fixed``: always ``decimals``
    decimals (probabilities and fractions), else :func:`fmt`."""
    if not np.isfinite(point):
        return "—"
    f = (lambda x: f"{x:.{decimals}f}") if fixed else (lambda x: fmt(x, decimals))
    wide = high - low > 1e-9 * max(abs(float(point)), 1e-12)   # not a zero-width interval up to rounding
    return f(float(point)) + (f" [{f(float(low))}, {f(float(high))}]" if wide else "")


def aggregate_table(agg: Aggregates, controllers: list[str] | None = None) -> str:
    """One row per controller (``controllers``: a subset, default all): its role, seeds, the IQM
    [95 % CI] on each task set ("k of N tasks" where it ran fewer) and the fraction of its runs
    with a score ≤ each of ``PROFILE_POINTS`` on the widest set."""
    first = next(iter(agg.iqm.values()))
    ctrls = [c for c in first.controller if controllers is None or c in controllers]
    head = ("| controller | role | seeds | " + " | ".join(f"IQM, {title.split(' (')[0]} [95 % CI]" for _, title, _ in agg.sets)
            + " | " + " | ".join(f"runs ≤ {'' if t == 1 else f'{t:g}'}ε" for t in PROFILE_POINTS) + " |")
    rows = [head, "|---|---|---|" + "---|" * (len(agg.sets) + len(PROFILE_POINTS))]
    for ctrl in ctrls:
        cells, seeds = [], set()
        for key, _, _ in agg.sets:
            r = agg.iqm[key].set_index("controller").loc[ctrl]
            txt = _interval_text(r.iqm, r.iqm_low, r.iqm_high, 3)
            if 0 < r.tasks < r.tasks_wanted:
                txt += f" ({int(r.tasks)} of {int(r.tasks_wanted)} tasks)"
            elif r.tasks == r.tasks_wanted:
                txt += f" ({int(r.tasks)} tasks)"
            if r.tasks:
                seeds.add(int(r.seeds))
            cells.append(txt)
        p = agg.held.get(ctrl)
        cells += [_interval_text(p["profile"][i], p["low"][i], p["high"][i], 2, fixed=True) if p else "—"
                  for i in range(len(PROFILE_POINTS))]
        rows.append(f"| {ctrl} | {role(ctrl) or '—'} | {', '.join(str(s) for s in sorted(seeds)) or '—'} | "
                    + " | ".join(cells) + " |")
    return "\n".join(rows) + "\n"


def poi_table(agg: Aggregates, keep: Callable[[str, str], bool] | None = None) -> str:
    """P(A better than B) [95 % CI] per pair (``keep(a, b)``: a subset), over the tasks both ran."""
    rows = ["| A | B | tasks both ran | seeds A, B | P(A better than B) [95 % CI] |", "|---|---|---|---|---|"]
    for r in agg.poi.itertuples():
        if keep is not None and not keep(r.a, r.b):
            continue
        p = _interval_text(r.p, r.p_low, r.p_high, 2, fixed=True) if r.tasks else "no common task"
        rows.append(f"| {r.a} | {r.b} | {r.tasks} | {r.seeds_a}, {r.seeds_b} | {p} |")
    return "\n".join(rows) + "\n" if len(rows) > 2 else ""


def aggregate_note() -> str:
    """How the aggregate numbers are made (one paragraph, for every report that shows them)."""
    from importlib.metadata import version
    return (f"Score of a run: {SCORE_METRIC.replace('_over_eps', '/ε')} capped at {SCORE_CAP:g} (a run that never "
            f"settles scores {SCORE_CAP:g}; ≤ 1: every setpoint held within the band; lower is better). A task is "
            "a (case, scenario) pair. IQM: the mean of the middle 50 % of a controller's runs (seeds × tasks); "
            "its 95 % interval is rliable's stratified bootstrap (seeds resampled within each task, "
            f"{N_RESAMPLES} resamples, seed {BOOT_SEED}; rliable {version('rliable')}). A row that ran fewer "
            "tasks than the column (\"k of N tasks\") aggregates a subset and does not compare with the full "
            "rows. `runs ≤ τε`: the performance profile at τ on the widest task set, the fraction of the "
            "controller's runs with a score ≤ τ (the figure: every τ).")


def aggregate_lines(agg: Aggregates | None, run_dir: Path) -> list[str]:
    """The aggregate section of ``summary.md``."""
    if agg is None:
        return []
    from .figures import PERFORMANCE_PROFILES
    widest = agg.sets[-1][1]
    lines = ["## Aggregate over tasks and seeds", "", aggregate_note(), "", aggregate_table(agg)]
    fig = Path("figures") / PERFORMANCE_PROFILES
    if (run_dir / fig).exists():
        lines += [f"![performance profiles]({fig.as_posix()})", ""]
    table = poi_table(agg)
    if table:
        lines += ["### Probability of improvement", "",
                  f"P(A better than B) on {widest}: over the tasks both ran, the probability that a random run "
                  "of A scores lower than a random run of B on the same task (ties count half), averaged over "
                  "the tasks (rliable's probability of improvement); 95 % interval from independent stratified "
                  "bootstraps of each controller's seeds. 0.5: no difference; near 1: A better almost always. "
                  "Pairs: every learning controller against every classical one, then the paper's DDPG against "
                  "each algorithm-family (SB3) agent (roles from the controller registry).", "", table]
    return lines


# --- gap to the best possible (bench/oracle.py) --------------------------------------------------

def gap_tables(everything: pd.DataFrame) -> tuple[str, str, list[str]] | None:
    """The "gap to the best possible" of a metrics table: ``(nominal, scenarios, oracle_lines)`` —
    a table of IAE / IAE* per case on the nominal scenario (mean [95 % CI] over seeds), one of its
    IQM over every task of each case and over every task (rliable, as the aggregate), and one line
    per case on the oracle itself (its IAE*, the full-preview bound, the solver).  None without
    oracle figures."""
    df = with_scenario(everything)
    ratio = df[df.metric == "iae_ratio"]
    if ratio.empty:
        return None
    ctrls = ordered(ratio.controller, controller_names())
    cases = ordered(ratio.case, case_names())
    nominal = ["| controller | " + " | ".join(cases) + " |", "|---|" + "---|" * len(cases)]
    for ctrl in ctrls:
        cells = []
        for case in cases:
            v = ratio[(ratio.controller == ctrl) & (ratio.case == case) & (ratio.scenario == "nominal")].value.to_numpy()
            cells.append(_cell_text(summarise(v), 2, False) + f" (n={v.size})" if v.size else "—")
        nominal.append(f"| {ctrl} | " + " | ".join(cells) + " |")
    scores = score_table(df, metric="iae_ratio", cap=None)
    scores = scores[np.isfinite(scores.score)]
    sets = [(case, [t for t in ordered_tasks(scores) if t[0] == case]) for case in cases]
    sets.append(("every task", ordered_tasks(scores)))
    tables = {name: aggregate_iqm(scores, controllers=ctrls, tasks=tasks).set_index("controller") for name, tasks in sets}
    head = "| controller | " + " | ".join(f"{name} ({len(tasks)} tasks)" for name, tasks in sets) + " |"
    scen = [head, "|---|" + "---|" * len(sets)]
    for ctrl in ctrls:
        cells = []
        for name, tasks in sets:
            r = tables[name].loc[ctrl]
            txt = _interval_text(r.iqm, r.iqm_low, r.iqm_high, 3)
            if 0 < r.tasks < r.tasks_wanted:
                txt += f" ({int(r.tasks)} of {int(r.tasks_wanted)})"
            cells.append(txt)
        scen.append(f"| {ctrl} | " + " | ".join(cells) + " |")
    star = df[df.metric.isin(["iae_oracle", "iae_preview"])].drop_duplicates(["case", "scenario", "seed", "metric"])
    lines = []
    for case in cases:
        s = star[(star.case == case) & (star.scenario == "nominal")]
        o, p = s[s.metric == "iae_oracle"].value.to_numpy(), s[s.metric == "iae_preview"].value.to_numpy()
        if o.size:
            lines.append(f"- **{case}**: IAE* = {fmt(float(np.mean(o)), 3)} on the nominal scenario (mean over "
                         f"{o.size} seeds); with every setpoint known in advance {fmt(float(np.mean(p)), 3)} "
                         f"({fmt(100.0 * (1.0 - float(np.mean(p)) / float(np.mean(o))), 0)} % lower: what setpoint "
                         "preview would be worth).")
    lines += gap_sentences(ratio, tables, ctrls, cases)
    return "\n".join(nominal) + "\n", "\n".join(scen) + "\n", lines


def gap_sentences(ratio: pd.DataFrame, iqm: dict[str, pd.DataFrame], ctrls: list[str], cases: list[str]) -> list[str]:
    """What the gap tables say, from their numbers: per case the controller nearest the best
    possible on the nominal scenario and over the case's scenarios, and over every task the
    ranking of the controllers that ran every task."""
    out = []
    for case in cases:
        nom = ratio[(ratio.case == case) & (ratio.scenario == "nominal")].groupby("controller").value.mean()
        if nom.empty:
            continue
        def nearest(values: pd.Series) -> str:   # the best, and any within 0.1 % of it (a tie)
            low = float(values.min())
            return " and ".join(c for c in ctrls if c in values.index and values[c] <= low * (1.0 + 1e-3))

        t = iqm[case]
        full = t[(t.tasks == t.tasks_wanted) & t.iqm.notna()]
        text = (f"- {case}: nearest the best possible on the nominal scenario: {nearest(nom)} "
                f"({fmt(float(nom.min()), 2)}× the oracle's IAE)")
        if not full.empty:
            text += f"; over its {int(full.tasks.iloc[0])} scenarios {nearest(full.iqm)} (IQM {fmt(float(full.iqm.min()), 2)}×)"
        out.append(text + ".")
    every = iqm["every task"]
    full = every[(every.tasks == every.tasks_wanted) & every.iqm.notna()].sort_values("iqm")
    if len(full) > 1:
        out.append("- Over every task, among the controllers that ran them all: " + ", ".join(
            f"{c} {fmt(float(r.iqm), 2)}×" for c, r in full.iterrows()) + " the oracle's IAE (IQM).")
    return out


def gap_note() -> str:
    """How the gap figures are made (one paragraph, for every report that shows them)."""
    return ("IAE* is the oracle's tracking cost (`bench/oracle.py`): the lowest Σ|e|·dt any controller could "
            "reach within the input bounds, knowing the true (stressed) plant, its changes and every "
            "disturbance in advance, without sensor noise, but learning each setpoint only when its segment "
            "starts (solved segment by segment: an LP with HiGHS for the linear plants, a CasADi/IPOPT NLP for "
            "the heating coil — a local optimum there). IAE / IAE* = 1 is the best possible; 2 means twice "
            "the achievable error. The full-preview bound (every setpoint known from the start) is lower still "
            "and no controller can beat it; a ratio below 1 against the segment-by-segment oracle means the "
            "controller ended a segment in a state that suited the next setpoint better.")


def oracle_cost_line(run_dir: Path) -> str:
    """What the oracle cost in this folder (from the ``oracle/`` records)."""
    from .oracle import read_records
    recs = read_records(run_dir)
    if not recs:
        return ""
    solved = [r for r in recs if not r.get("same_as")]
    by = {}
    for r in solved:
        by.setdefault(r.get("method") or "failed", []).append(float(r["solve_s"]))
    parts = ", ".join(f"{k} {len(v)} problems, {sum(v):.1f} s (max {max(v):.2f} s)" for k, v in sorted(by.items()))
    bad = [r for r in recs if r.get("status") != "ok"]
    text = (f"Oracle cost: {len(recs)} tasks, {len(solved)} distinct problems solved ({parts}); the others are "
            "the same problem as one solved (a noise scenario, a seed that does not change the world).")
    if bad:
        text += (f" **The oracle of {len(bad)} task{'s' if len(bad) > 1 else ''} did not converge or failed** (" +
                 ", ".join(sorted({task_label(r['task']['case'], r['task']['scenario']) for r in bad})[:8]) + "): see oracle/.")
    return text


def gap_lines(everything: pd.DataFrame, run_dir: Path, figures: str = "figures") -> list[str]:
    """The "gap to the best possible" section of ``summary.md`` (and of the paper report, whose
    links to the run's figures are ``figures``)."""
    made = gap_tables(everything)
    if made is None:
        return []
    nominal, scen, oracle = made
    lines = ["## Gap to the best possible", "", gap_note(), "", *oracle, "", oracle_cost_line(run_dir), "",
             "IAE / IAE* on the nominal scenario, mean [95 % bootstrap CI] over seeds:", "", nominal,
             "IAE / IAE* over every scenario of each case (nominal and stress) and over every task: IQM [95 % "
             "stratified-bootstrap CI] (rliable, as the aggregate above):", "", scen]
    for case in ordered(with_scenario(everything).case, case_names()):
        name = f"{case}_gap.png"
        if (run_dir / "figures" / name).exists():
            lines += [f"![{case} gap]({figures}/{name})", ""]
    return lines


def cpu_line(records: list[dict[str, Any]]) -> str:
    """Which CPU models ran the cells, per controller (from each record's ``cpu``), and what that
    means for the timing columns, which compare only within one model."""
    by_cpu: dict[str, dict[str, int]] = {}
    for rec in records:
        ctrl = str(rec.get("cell", {}).get("controller", "?"))
        cpu = str(rec.get("cpu") or "unrecorded")
        by_cpu.setdefault(cpu, {}).setdefault(ctrl, 0)
        by_cpu[cpu][ctrl] += 1
    if not by_cpu:
        return "CPU models: no finished cells."
    if set(by_cpu) == {"unrecorded"}:
        return "CPU model: not recorded in these cells' records."
    if len(by_cpu) == 1:
        (cpu, ctrls), = by_cpu.items()
        return f"CPU model: every cell ran on `{cpu}` ({sum(ctrls.values())} cells); the timings are that model's."
    parts = [f"`{cpu}` {sum(c.values())} cells ({', '.join(f'{k} {v}' for k, v in sorted(c.items()))})"
             for cpu, c in sorted(by_cpu.items(), key=lambda kv: -sum(kv[1].values()))]
    return ("CPU models: " + "; ".join(parts) + ". The cells come from more than one CPU model: a timing "
            "column (act µs, training seconds) compares only rows of one model — `python -m bench perf` "
            "times every controller side by side on one machine.")


def version_line(records: list[dict[str, Any]], cfg: dict[str, Any]) -> str:
    """Which code versions (:mod:`bench.versions`) made the cells, per controller; records from
    before versions were recorded are counted as "version unrecorded" (their commit: the one
    config.json names, if one run made them all)."""
    from .versions import UNRECORDED, count_versions
    counts = count_versions(records)
    if not counts:
        return "Code versions: no finished cells."
    per: dict[str, dict[str, int]] = {}
    for (ctrl, ver), n in counts.items():
        per.setdefault(ctrl, {})[ver] = n
    mixed = sorted(c for c, v in per.items() if len(v) > 1)
    unrec = sum(n for (_, v), n in counts.items() if v == UNRECORDED)
    parts = [f"{ctrl} " + ", ".join(f"`{v}` {n}" if v != UNRECORDED else f"version unrecorded {n}"
                                    for v, n in sorted(vs.items())) for ctrl, vs in sorted(per.items())]
    text = "Code versions of the cells (bench/versions.py): " + "; ".join(parts) + "."
    if unrec:
        text += (f" {unrec} cells were recorded before cells carried their code version (the folder's config.json "
                 f"names commit `{cfg.get('code_version', 'unknown')}` for its last run).")
    if mixed:
        text += (" **Cells of " + ", ".join(mixed) + " come from more than one code version** (kept with "
                 "--keep-changed); compare them with care.")
    return text


def write_summary(run_dir: str | Path) -> Path:
    run_dir = Path(run_dir)
    everything = with_scenario(pd.read_csv(run_dir / "metrics.csv"))
    df = everything[everything.scenario == "nominal"]
    cfg = read_config(run_dir)
    register_known(cfg)
    tables = summary_tables(df)
    lines = [f"# Benchmark summary — profile `{cfg.get('profile')}`", "",
             f"{cfg.get('profile_description', '')} Code version `{cfg.get('code_version', 'unknown')}`.", "",
             describe(cfg), "", cpu_line(load_records(run_dir)), "", version_line(load_records(run_dir), cfg), ""]
    lines += aggregate_lines(aggregates(everything), run_dir)
    lines += gap_lines(everything, run_dir)
    lines += [
             "Tables per case (below): each entry is the mean over seeds [95 % bootstrap CI]; for the learning "
             "controllers also the IQM over seeds. `IAE norm` = IAE / Σ|setpoint steps|. Units: plant time "
             "units (s; min for the distillation column). `offset` is the worst segment's mean |e| over its "
             "last 20 %; `offset/ε` ≤ 1 means every setpoint is held within the tracking band. "
             "`—` means not applicable or never reached.", ""]
    from plants import make_case
    cases = ordered(df.case, case_names())
    for case in cases:
        c = make_case(case)
        lines += [f"## {case}", "", f"{c.description}; ε = {c.eps.tolist()}.", "", tables[case]]
        fig = Path("figures") / f"{case}_response.png"
        if (run_dir / fig).exists():
            lines += [f"![{case}]({fig.as_posix()})", ""]
    for case in cases:
        if f"{case}_adaptation" in tables:
            c = make_case(case)
            change = ", ".join(f"gain × {e.gain_factor:g} at t = {e.t * c.dt:g} {c.plant.time_unit}" for e in c.events)
            lines += [f"## Plant change: {case}", "",
                      f"`t_learn`: first time the output stays within ε for K = 50 steps (from t = 0); "
                      f"`t_recover`: the same after the change ({change}), counted from the change. "
                      f"The paper's case 4 reported ≈ {PAPER_CASE4['t_learn']:.0f} s and "
                      f"≈ {PAPER_CASE4['t_recover']:.0f} s.", "", tables[f"{case}_adaptation"]]
    lines += ["## Compute cost", "", "Action time is measured the same way for every controller "
              "(`perf_counter_ns` around `act`, first 5 calls excluded) during the run, with other cells "
              "running in parallel; `python -m bench perf` measures it alone.", "", tables["cost"]]
    lines += robustness.summary_lines(everything)
    lines += budget_lines(load_records(run_dir))
    missing, reasons = missing_cells(run_dir)
    errs = {p.stem for p in (run_dir / "errors").glob("*.txt")} if (run_dir / "errors").is_dir() else set()
    failed = [cid for cid in missing if cid in errs]
    if failed:
        lines += ["## Failed cells", ""] + [f"- `{cid}` (see errors/{cid}.txt)" for cid in failed] + [""]
    unfinished = [cid for cid in missing if cid not in errs]
    if unfinished:
        lines += ["## Unfinished cells", "", f"{len(unfinished)} of the run's planned cells have no finished "
                  "record (an interrupted run; rerun the same command to resume):", ""]
        lines += [f"- `{cid}`" + (f": {reasons[cid]}" if cid in reasons else "") for cid in unfinished] + [""]
    lines += _training_notes(run_dir)
    path = run_dir / "summary.md"
    atomic_write_text(path, "\n".join(lines) + "\n")
    return path


def _training_notes(run_dir: Path) -> list[str]:
    recs = [r for r in load_records(run_dir) if (r.get("prepare") or {}).get("learning_curve") is not None
            and not is_deterministic(r["cell"]["controller"]) and r["cell"].get("scenario", "nominal") == "nominal"]
    if not recs:
        return []
    out = ["## Training of the learning controllers", "", "| cell | train steps | train s | episodes | final return (mean of last 10) |",
           "|---|---|---|---|---|"]
    for r in recs:
        p: dict[str, Any] = r.get("prepare", {})
        curve = p.get("learning_curve") or []
        rets = [e.get("return") for e in curve if isinstance(e, dict) and e.get("return") is not None]
        last = fmt(float(np.mean(rets[-10:])), 2) if rets else "—"
        c = r["cell"]
        out.append(f"| {c['case']}/{c['controller']}/seed{c['seed']} | {p.get('train_steps', '—')} | "
                   f"{fmt(float(p['train_s']), 1) if 'train_s' in p else '—'} | {len(curve) or '—'} | {last} |")
    return out + [""]
