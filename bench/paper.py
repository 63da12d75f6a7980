"""``python -m bench paper RUN_DIR``: the reproduction report of Spielberg et al. (paper/README.md).

The paper's claims case by case next to what the run measured, its figures beside ours, and the
Section 7 DRL-vs-MPC analogy (7.1 model … 7.5 optimisation) as a table filled with the run's
numbers.  Everything quoted from the paper is in the cases' ``paper`` attribute
(:mod:`plants.cases`); everything else comes from the run.  The figures are linked from the run
folder, not copied.
"""
from __future__ import annotations

import math
import os
import re
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import pandas as pd

from controllers.registry import PAPER_AGENT, PAPER_AGENT_PRETRAINED, REGISTRY, paper_agent_config

from .check import with_scenario
from .experiment import load_records
from .figures import LEARNING_CURVES, PERFORMANCE_PROFILES
from .io import atomic_write_text, read_json
from .formatting import fmt
from .protocol import describe
from .report import Aggregates, aggregate_note, aggregate_table, aggregates, gap_lines, poi_table
from .robustness import HOLD

__all__ = ["write_paper_report"]

def _paper_cases() -> list[Any]:
    """The registered cases the paper has (``Case.paper`` set), in registry order."""
    import plants
    cases = [plants.make_case(n) for n in plants.case_names()]
    return [c for c in cases if c.paper is not None]


def _pick(cases: list[Any], key: Any) -> str:
    """The name of the case that maximises ``key`` (the paper's examples for a §7 row)."""
    return max(cases, key=key).name


def _classical() -> list[str]:
    """The registered controllers declared deterministic (the classical designs)."""
    return [n for n, e in REGISTRY.items() if e.deterministic]


def _val(df: pd.DataFrame, case: str, ctrl: str, metric: str, how: str = "mean") -> float:
    v = df[(df.case == case) & (df.controller == ctrl) & (df.metric == metric)].value.to_numpy(dtype=float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return float("nan")
    return float(np.median(v)) if how == "median" else float(v.mean())


def _n_nan(df: pd.DataFrame, case: str, ctrl: str, metric: str) -> tuple[int, int]:
    v = df[(df.case == case) & (df.controller == ctrl) & (df.metric == metric)].value.to_numpy(dtype=float)
    return int(np.sum(~np.isfinite(v))), int(v.size)


def _verdict(df: pd.DataFrame, case: Any) -> str:
    name = case.name
    off = _val(df, name, PAPER_AGENT, "offset_over_eps")
    if math.isnan(off):
        return "not run"
    if case.events:
        parts = []
        for ctrl, label in ((PAPER_AGENT, "online from scratch"),
                            (PAPER_AGENT_PRETRAINED, f"pretrained on {case.pretrain_case}")):
            tl_nan, n = _n_nan(df, name, ctrl, "t_learn")
            tr_nan, _ = _n_nan(df, name, ctrl, "t_recover")
            if n:
                parts.append(f"{label}: t_learn {fmt(_val(df, name, ctrl, 't_learn'), 0)} s ({n - tl_nan}/{n} seeds "
                             f"learned), t_recover {fmt(_val(df, name, ctrl, 't_recover'), 0)} s "
                             f"({n - tr_nan}/{n} recovered)")
        return "; ".join(parts)
    ok = "reproduced" if off <= HOLD else "not reproduced"
    return f"{ok}: mean offset/ε = {fmt(off, 2)} (criterion ≤ {HOLD:g})"


class PaperClaim(NamedTuple):
    """One result the paper reports about DDPG on one of its examples, as its text says it.

    ``example``: the paper's "Case N" (§6.N), matched to the registered case whose ``paper`` title
    starts with "Case N"; ``reward``: the reward of that result, ``"linear"`` (eq. 17) or ``"polar"``
    (eq. 18), as ``Case.reward``; ``tracks``: True when the paper reports that DDPG with this reward
    tracks the setpoints, False when it reports an offset (a negative result); ``says``: the claim
    in one clause; ``line``: the line of the paper's text as this project has it (``SEED_TEXT``)
    that says it, ``quote``: its words there (fragments of the line joined by " … ");
    ``t_learn``/``t_recover``: the paper's times [s] on a case with plant changes."""

    example: int
    reward: str
    tracks: bool
    says: str
    line: int
    quote: str
    t_learn: float | None = None
    t_recover: float | None = None


#: The file of the paper's text that ``PaperClaim.line`` counts in (the project's seed text).
SEED_TEXT = "000_fe2f75d4bcbd8125.txt"

PAPER_CLAIMS: tuple[PaperClaim, ...] = (
    PaperClaim(1, "linear", True, "learned with eq. 17, the policy tracks the moisture setpoint (responses shown, "
               "no numbers)", 362,
               "The system is learned using Algorithm 1 with the reward hypothesis given in equation (17)."),
    PaperClaim(2, "linear", True, "learned with eq. 17, the policy tracks both compositions (responses shown, "
               "no numbers)", 389,
               "The system is trained using the learning algorithm with the reward hypothesis given in equation (17)."),
    PaperClaim(3, "linear", False, "eq. 17 leaves an offset and does not learn", 425,
               "The linear reward hypothesis (17) on this system resulted in an offset and is not able to learn "
               "the system."),
    PaperClaim(3, "polar", True, "eq. 18 tracks a setpoint step, smooth and without offset (responses shown, "
               "no numbers)", 425,
               "With discrete polar reward hypothesis, we found the response to be less noisy, smooth and "
               "eliminated offset."),
    PaperClaim(4, "linear", True, "learning online with eq. 17 at setpoint 2, it tracks after ≈ 2700 s and, once "
               "the gain has doubled, again ≈ 1500 s after the change", 441,
               "for setpoint 2 with linear reward hypothesis. … at around 2700 seconds. … We increased the gain by "
               "two times. … after around 1500 seconds once the model was changed.", 2700.0, 1500.0),
)

_EQ = {"linear": "eq. 17", "polar": "eq. 18"}


def _example(case: Any) -> int:
    """The paper's case number of a registered case: its ``paper`` title starts with "Case N"."""
    m = re.match(r"Case (\d+)\b", case.paper[0])
    if m is None:
        raise ValueError(f"the paper title of case {case.name!r} does not start with 'Case N': {case.paper[0]!r}")
    return int(m.group(1))


def _ddpg_config() -> type:
    """The paper's agent's configuration class (``controllers.registry.paper_agent_config``)."""
    return paper_agent_config()


def _run_settings(cfg: dict[str, Any] | None, default: str) -> tuple[str, dict[str, Any]]:
    """The DDPG profile of a run from its ``config.json`` (``ddpg_profile``, else ``budgets`` — the
    profile whose budgets a bench profile gives its controllers —, else ``profile``, else
    ``default``) and the DDPG fields the run set on top (``overrides``, ``controller_config``)."""
    cfg = cfg or {}
    fields = set(_ddpg_config().__dataclass_fields__) - {"profile", "seed"}
    over = {k: v for k, v in (cfg.get("overrides") or {}).items() if k in fields}
    over.update({k: v for k, v in ((cfg.get("controller_config") or {}).get(PAPER_AGENT) or {}).items() if k in fields})
    return str(cfg.get("ddpg_profile") or cfg.get("budgets") or cfg.get("profile") or default), over


def _setting(case: Any, profile: str, overrides: dict[str, Any]) -> tuple[str, dict[str, Any], dict[str, Any]]:
    """The paper's agent on ``case`` under ``profile`` and ``overrides``: the reward it uses, its
    changes from Table 1 (``changes_from_table1``) and those of them not made on every case."""
    DDPGConfig = _ddpg_config()
    cfg = DDPGConfig.for_case(case, profile, **overrides)
    changed, common = cfg.changes_from_table1(), DDPGConfig(profile, **overrides).changes_from_table1()
    return cfg.reward or case.reward, changed, {k: v for k, v in changed.items() if common.get(k) != v}


def _changes(case: Any | None, changes: dict[str, tuple[Any, Any]]) -> str:
    """``"field Table-1 value → used value, …"``; the reward by its equation."""
    def eq(r: str | None) -> str:
        return _EQ.get(r or (case.reward if case is not None else ""), "the case's")
    return ", ".join(f"reward {eq(a)} → {eq(b)}" if k == "reward" else f"{k} {a} → {b}"
                     for k, (a, b) in changes.items())


def _judge(df: pd.DataFrame | None, case: Any, claim: PaperClaim, profile: str,
           overrides: dict[str, Any]) -> tuple[str, str]:
    """(label, cell) of the paper's agent on ``case`` in ``df`` (a run of ``profile``) against
    ``claim``.  The run tracks when its offset/ε on the fixed evaluation scenario, mean over seeds,
    is ≤ ``HOLD``; on a case with plant changes, when every seed learns and recovers and the means
    are within the paper's times.  Label: "agrees" when the run does what the claim says — tracks
    for a positive claim, does not track for a negative one (an offset) — else "disagrees"; "not
    tested" when the run uses the other reward on this case; "not run"."""
    if df is None or math.isnan(_val(df, case.name, PAPER_AGENT, "offset_over_eps")):
        return "not run", "not run"
    reward = _setting(case, profile, overrides)[0]
    if reward != claim.reward:
        return "not tested", f"not tested: uses {_EQ[reward]} on this case"
    ours = df[(df.case == case.name) & (df.controller == PAPER_AGENT)]
    if claim.t_learn is not None:
        tracks, parts = True, []
        for metric, bound in (("t_learn", claim.t_learn), ("t_recover", claim.t_recover)):
            v = ours[ours.metric == metric].value.to_numpy(dtype=float)
            every = v.size > 0 and bool(np.isfinite(v).all())
            ok = every and float(v.mean()) <= bound
            tracks = tracks and ok
            parts.append(f"{metric} {_got_there(v)}" + (f" {'≤' if ok else '>'} {bound:.0f} s" if every else ""))
        what = f"{'within' if tracks else 'not within'} the paper's times: {', '.join(parts)}"
    else:
        off = _val(df, case.name, PAPER_AGENT, "offset_over_eps")
        tracks = off <= HOLD
        what = f"{'tracks' if tracks else 'leaves an offset'}: offset/ε {fmt(off, 2)} {'≤' if tracks else '>'} {HOLD:g}"
    label = "agrees" if tracks == claim.tracks else "disagrees"
    n = ours.seed.nunique()
    return label, f"**{label}** — {_EQ[reward]} {what} ({n} seed{'' if n == 1 else 's'})"


def _why(case: Any, claim: PaperClaim, p_label: str, s_label: str, table1: tuple[str, dict[str, Any]],
         main: tuple[str, dict[str, Any]]) -> str:
    """The settings behind the two labels of ``claim``: the changes from Table 1 of each run that
    tests it (the main run's beyond those it makes on every case), the main run's reward where it
    does not test it, and, where it contradicts a negative result, that the offset is not seen."""
    why = []
    if p_label in ("agrees", "disagrees"):
        changed = _setting(case, *table1)[1]
        why.append("the paper's settings: " + (f"Table 1 with {_changes(case, changed)}" if changed else "Table 1 exactly"))
    if s_label in ("agrees", "disagrees"):
        own = _setting(case, *main)[2]
        why.append(f"`{main[0]}` changes from Table 1 " + (f"for this case {_changes(case, own)}" if own
                                                           else "only what it changes for every case"))
    if s_label == "not tested":
        why.append(f"`{main[0]}` uses {_EQ[_setting(case, *main)[0]]} here (why: `paper/decisions.md`)")
    if not claim.tracks and s_label == "disagrees":
        why.append(f"so the paper's offset with {_EQ[claim.reward]} does not appear with these settings"
                   + ("; the benchmark has no run of Table 1 with this reward here" if p_label == "not tested" else ""))
    return "; ".join(why) or "—"


def _claims_table(df: pd.DataFrame, cfg: dict[str, Any] | None = None, paper: pd.DataFrame | None = None,
                  paper_cfg: dict[str, Any] | None = None) -> str:
    """One row per claim of the paper about DDPG (``PAPER_CLAIMS``, negative results included,
    with the line of the paper's text): the label of a run with the paper's settings (``paper``,
    nominal metrics of a run of profile ``paper``, ``paper_cfg`` its ``config.json``; None: not
    run) and of the main run (``df``, ``cfg``), both from ``_judge``, and why (``_why``)."""
    main, table1 = _run_settings(cfg, "standard"), _run_settings(paper_cfg, "paper")
    rows = [f"| case | the paper claims (line of its text) | this benchmark, paper's settings (`{table1[0]}` profile) "
            f"| this benchmark, `{main[0]}` profile | why |", "|---|---|---|---|---|"]
    for case in _paper_cases():
        for claim in (c for c in PAPER_CLAIMS if c.example == _example(case)):
            (p_label, p_cell), (s_label, s_cell) = _judge(paper, case, claim, *table1), _judge(df, case, claim, *main)
            rows.append(f"| {case.paper[0]} (`{case.name}`) | {claim.says} (l. {claim.line}) | {p_cell} | {s_cell} "
                        f"| {_why(case, claim, p_label, s_label, table1, main)} |")
    common = _ddpg_config()(main[0], **main[1]).changes_from_table1()
    note = (f"Labels: DDPG (`{PAPER_AGENT}`) tracks when its offset/ε on the fixed evaluation scenario, mean over "
            f"seeds, is ≤ {HOLD:g}; on the case with a plant change, when every seed learns and recovers and the mean "
            "times are within the paper's. **agrees**: the run does what the paper reports for that reward — it tracks "
            "where the paper says DDPG tracks, it does not where the paper reports an offset (a negative result); "
            "**disagrees**: the opposite, whatever the settings (the why column names them); **not tested**: the run "
            "uses the other reward on that case. The paper shows responses but gives no numbers except the "
            f"plant-change times. `{main[0]}` changes from Table 1 for every case: {_changes(None, common) or 'nothing'}; "
            "which reward each profile uses per case: `controllers/ddpg/config.py`; why: `paper/decisions.md`.")
    return "\n".join(rows) + "\n\n" + note + "\n"


def _held(everything: pd.DataFrame, families: tuple[str, ...], ctrls: list[str]) -> str:
    """From the stress suite: per controller, how many scenarios of the given families (every
    case) it holds within 2ε — or "" when the run has none."""
    from .robustness import HOLD
    sub = everything[(everything.metric == "offset_over_eps")
                     & everything.scenario.map(lambda s: any(s.startswith(f + "-") for f in families))]
    if sub.empty:
        return ""
    means = sub.groupby(["controller", "case", "scenario"]).value.mean().reset_index()
    parts = []
    for c in ctrls:
        m = means[means.controller == c].value.to_numpy(dtype=float)
        if m.size:
            parts.append(f"{c} {int(np.sum(np.isfinite(m) & (m <= HOLD)))}/{m.size}")
    return (f" Stress suite, {'/'.join(families)} scenarios held within {HOLD:g}ε: " + ", ".join(parts) + ".") \
        if parts else ""


def _analogy_table(df: pd.DataFrame, recs: list[dict[str, Any]], everything: pd.DataFrame | None = None) -> str:
    """Section 7 with numbers.  The example case of each row is chosen by what it has: the most
    outputs (7.3 prediction on the ill-conditioned column), measured disturbances (7.4 hidden
    states), plant-change events (7.1 adaptation)."""
    cases = _paper_cases()
    names = [c.name for c in cases]
    multi = _pick(cases, lambda c: c.plant.ny)
    disturbed = _pick(cases, lambda c: c.plant.nd)
    changing = _pick(cases, lambda c: len(c.events))
    classical = _classical()
    agents = [PAPER_AGENT]
    present = set(df.controller)

    def rec_val(ctrl: str, key: str) -> float:
        vals = [float(r["prepare"][key]) for r in recs if r["cell"]["controller"] == ctrl
                and key in r.get("prepare", {}) and r["cell"]["case"] in names]
        return float(np.mean(vals)) if vals else float("nan")

    def summed(ctrl: str, metric: str) -> float:
        vals = [_val(df, k, ctrl, metric) for k in names]
        return float(sum(v for v in vals if not math.isnan(v)))

    def per(ctrls: list[str], value: Any, decimals: int, unit: str = "") -> str:
        return ", ".join(f"{c} {fmt(value(c), decimals)}{unit}" for c in ctrls if c in present)

    design = per(classical, lambda c: _val(df, names[0], c, "prepare_s"), 2, " s")
    failing = [c for c in classical if c in present and any(
        not math.isnan(_val(df, k, c, "solve_failures")) for k in names)]
    rows = [
        "| §7 | MPC (paper's view) | DRL (paper's view) | measured here |",
        "|---|---|---|---|",
        f"| 7.1 Model | needs an explicit model | learns from interaction, adapts when the plant changes | "
        f"the classical controllers are designed from the nominal model in seconds ({names[0]} design time: "
        f"{design}); {PAPER_AGENT} needed {fmt(rec_val(PAPER_AGENT, 'train_steps'), 0)} training steps "
        f"({fmt(rec_val(PAPER_AGENT, 'train_s'), 0)} s) per case. After the plant change of {changing}, t_recover: "
        f"{per(classical + agents + [PAPER_AGENT_PRETRAINED], lambda c: _val(df, changing, c, 't_recover'), 0, ' s')}."
        f"{_held(everything, ('mismatch', 'change'), classical + agents + [PAPER_AGENT_PRETRAINED]) if everything is not None else ''} |",
        f"| 7.2 Constraints | hard constraints in the optimisation | via reward and eq. 21 gradient inversion | "
        f"raw outputs outside the input bounds (steps, summed over cases): "
        f"{per(classical + agents, lambda c: summed(c, 'bound_violations'), 0)} |",
        f"| 7.3 Prediction | model rolled over a horizon | γ = 0.99 discounting (≈ 100-step look-ahead) | "
        f"{multi} IAE/Σ|step|: {per(classical + agents, lambda c: _val(df, multi, c, 'iae_norm'), 2)} |",
        f"| 7.4 Hidden states | needs a state estimator | learns from outputs only | MPCs use an offset-free "
        f"disturbance estimator; {disturbed} IAE/Σ|step|: "
        f"{per(classical + agents, lambda c: _val(df, disturbed, c, 'iae_norm'), 2)}."
        f"{_held(everything, ('noise', 'input-step', 'input-drift', 'output-step'), classical + agents) if everything is not None else ''} |",
        f"| 7.5 Optimisation | solved online every step | learned offline, one forward pass per step | "
        f"median action time {multi}: "
        f"{per(classical + agents, lambda c: _val(df, multi, c, 'act_us_median', 'median'), 1, ' µs')}; "
        f"{disturbed}: {per(classical + agents, lambda c: _val(df, disturbed, c, 'act_us_median', 'median'), 1, ' µs')}; "
        f"solve failures: {per(failing, lambda c: summed(c, 'solve_failures'), 0) or 'none reported'} |",
    ]
    return "\n".join(rows) + "\n"


def _drl_section(df: pd.DataFrame, recs: list[dict[str, Any]]) -> list[str]:
    """"The paper's DDPG against current DRL": the paper's agent next to every controller of the
    ``drl`` suite present in the run, per case — IAE norm and offset/ε (mean over seeds, 95 %
    bootstrap CI), t_recover where the case has events, training steps and seconds — then, computed
    from the same numbers, where the paper's DDPG is better and where it is worse."""
    from .stats import summarise
    drl = [n for n, e in REGISTRY.items() if "drl" in e.suites and n in set(df.controller)]
    if not drl:
        return []
    agents = [a for a in (PAPER_AGENT, PAPER_AGENT_PRETRAINED) if a in set(df.controller)] + drl
    cases = [c for c in _paper_cases() if c.name in set(df.case)]

    def vals(case: str, ctrl: str, metric: str) -> np.ndarray:
        return df[(df.case == case) & (df.controller == ctrl) & (df.metric == metric)].value.to_numpy(dtype=float)

    def cell(case: str, ctrl: str, metric: str, decimals: int) -> str:
        v = vals(case, ctrl, metric)
        if v.size == 0:
            return "—"
        s = summarise(v)
        n_finite = int(s["n_finite"])
        if metric == "t_recover":
            return _got_there(v)
        ci = "" if n_finite < 2 or s["ci_low"] == s["ci_high"] else \
            f" [{fmt(s['ci_low'], decimals)}, {fmt(s['ci_high'], decimals)}]"
        return f"{fmt(s['mean'], decimals)}{ci}"

    def train(case: str, ctrl: str, key: str) -> str:
        v = [float(r["prepare"][key]) for r in recs if r["cell"]["controller"] == ctrl and r["cell"]["case"] == case
             and isinstance((r.get("prepare") or {}).get(key), (int, float))]
        return f"{float(np.mean(v)):.0f}" if v else "—"

    lines = ["## The paper's DDPG against current DRL", "",
             f"The paper's agent (`{PAPER_AGENT}`, its online variant on cases with plant changes) next to "
             f"Stable-Baselines3's agents of `python -m bench run --suite drl` ({', '.join(f'`{d}`' for d in drl)}: "
             "SB3's defaults except [400, 300] networks and, for TD3/DDPG, σ = 0.1 Gaussian action noise; "
             "trained on the same training episodes, reward and observation; a case with plant changes "
             "deploys the agent trained on its pretrain case without further learning). Mean over seeds "
             "[95 % bootstrap CI]; t_recover: mean of the seeds that recovered (recovered/seeds); training: "
             "environment steps and seconds per seed.", "",
             "| case | agent | IAE norm | offset/ε | t_recover [s] | training steps | training s |",
             "|---|---|---|---|---|---|---|"]
    for case in cases:
        for ctrl in agents:
            if vals(case.name, ctrl, "iae_norm").size == 0:
                continue
            tr = cell(case.name, ctrl, "t_recover", 0) if case.events else "—"
            lines.append(f"| {case.name} | {ctrl} | {cell(case.name, ctrl, 'iae_norm', 2)} | "
                         f"{cell(case.name, ctrl, 'offset_over_eps', 2)} | {tr} | {train(case.name, ctrl, 'train_steps')} | "
                         f"{train(case.name, ctrl, 'train_s')} |")
    better, worse = [], []
    for case in cases:
        ours = _val(df, case.name, PAPER_AGENT, "offset_over_eps")
        for ctrl in drl:
            theirs = _val(df, case.name, ctrl, "offset_over_eps")
            if math.isnan(ours) or math.isnan(theirs):
                continue
            (better if ours < theirs else worse).append(f"{case.name} vs {ctrl} ({fmt(ours, 2)} against {fmt(theirs, 2)})")
    lines += ["", f"Offset/ε, mean over seeds — the paper's DDPG is better on: {'; '.join(better) or 'none'}. "
              f"It is worse on: {'; '.join(worse) or 'none'}.", ""]
    return lines


def _got_there(values: Any) -> str:
    """``"<mean of the finite values> (<finite>/<all>)"``, or ``"never (0/<all>)"`` — how many seeds
    reached a time metric (t_learn, t_recover) and how fast, on average, those that did."""
    v = np.asarray(values, dtype=float)
    fin = v[np.isfinite(v)]
    return f"{fmt(float(fin.mean()), 0)} ({fin.size}/{v.size})" if fin.size else f"never (0/{v.size})"


def _change_section(run_dir: Path, everything: pd.DataFrame, out: Path, change_run: Path | None) -> list[str]:
    """Per case with plant changes: t_learn and t_recover of every seed of the paper's online
    agent and its pretrained variant (from ``change_run``, a run of those cells with more seeds, or
    the main run), the paper's claim beside, the per-seed figure, and from the main run's stress
    suite the other plant changes (the ``change-*`` scenarios): recovered seeds and mean t_recover.
    A seed without a cell of an agent is "n/a" and left out of that agent's count."""
    src = change_run if change_run is not None else run_dir
    sdf = with_scenario(pd.read_csv(src / "metrics.csv")) if change_run is not None else everything
    sdf = sdf[sdf.scenario == "nominal"]
    lines: list[str] = []
    for case in _paper_cases():
        sub = sdf[sdf.case == case.name]
        agents = [a for a in (PAPER_AGENT, PAPER_AGENT_PRETRAINED) if a in set(sub.controller)]
        if not case.events or not agents:
            continue
        seeds = sorted(int(x) for x in sub[sub.controller.isin(agents)].seed.unique())

        def one(ctrl: str, seed: int, metric: str) -> float | None:
            v = sub[(sub.controller == ctrl) & (sub.seed == seed) & (sub.metric == metric)].value.to_numpy(dtype=float)
            return float(v[0]) if v.size else None

        def t(v: float | None) -> str:
            return "n/a" if v is None else "—" if math.isnan(v) else fmt(v, 0)

        head = " | ".join(f"`{a}` t_learn [s] | `{a}` t_recover [s]" for a in agents)
        rows = [f"| seed | {head} |", "|---|" + "---|" * (2 * len(agents))]
        for seed in seeds:
            rows.append(f"| {seed} | " + " | ".join(f"{t(one(a, seed, 't_learn'))} | {t(one(a, seed, 't_recover'))}"
                                                    for a in agents) + " |")
        summary = [_got_there([v for v in (one(a, seed, metric) for seed in seeds) if v is not None])
                   for a in agents for metric in ("t_learn", "t_recover")]
        rows.append("| mean of the seeds that got there (count) | " + " | ".join(summary) + " |")
        title, claim = case.paper
        who = {PAPER_AGENT: f"`{PAPER_AGENT}` learns online from scratch",
               PAPER_AGENT_PRETRAINED: f"`{PAPER_AGENT_PRETRAINED}` is trained on `{case.pretrain_case}` first, "
                                       "then learns online"}
        lines += [f"## {title}: every seed", "",
                  f"From `{src}` ({len(seeds)} seeds). " + "; ".join(who[a] for a in agents) + ". "
                  "t_learn: first time the output stays within ε for the hold steps; t_recover: the same, "
                  "counted from the change; — : never. The paper: " + claim, "", *rows, ""]
        fig = src / "figures" / f"{case.name}_seeds.png"
        if fig.exists():
            lines += [f"![{case.name}: every seed]({_figures_link(src, out)}/{fig.name})", ""]
        ch = everything[(everything.case == case.name) & everything.scenario.str.startswith("change-")
                        & everything.controller.isin(agents) & (everything.metric == "t_recover")]
        if not ch.empty:
            rows = [f"| scenario of the stress suite | " + " | ".join(f"`{a}` t_recover [s] (recovered)" for a in agents) + " |",
                    "|---|" + "---|" * len(agents)]
            for scen in sorted(ch.scenario.unique()):
                rows.append(f"| {scen} | " + " | ".join(
                    _got_there(ch[(ch.scenario == scen) & (ch.controller == a)].value) for a in agents) + " |")
            lines += [f"Other plant changes at the same time (the stress suite's `change-*` scenarios of `{run_dir}`; "
                      "the learning switch was chosen on other changes and setpoints, `paper/decisions.md` "
                      "\"Case 4\"):", "", *rows, ""]
    return lines


def _aggregate_section(agg: Aggregates | None, run_dir: Path, out: Path) -> list[str]:
    """The headline across tasks and seeds (rliable, :mod:`bench.stats`): every controller's IQM
    with its interval, the performance-profile figure, and P(A better than B) for the paper's
    agents against each classical controller and each algorithm-family (SB3) agent."""
    if agg is None:
        return []
    lines = ["## Headline: across tasks and seeds", "", aggregate_note(), "", aggregate_table(agg)]
    if (run_dir / "figures" / PERFORMANCE_PROFILES).exists():
        lines += [f"![performance profiles]({_figures_link(run_dir, out)}/{PERFORMANCE_PROFILES})", ""]
    table = poi_table(agg, keep=lambda a, b: a in (PAPER_AGENT, PAPER_AGENT_PRETRAINED))
    if table:
        lines += [f"P(A better than B) on {agg.sets[-1][1]} for the paper's agents: over the tasks both ran, the "
                  "probability that a random run of A scores lower than one of B (ties half), averaged over the "
                  "tasks, with its 95 % stratified-bootstrap interval (the other pairs: the run's `summary.md`).",
                  "", table]
    return lines


def _figures_link(run_dir: Path, out: Path) -> str:
    """The run's figures folder relative to the report (the report links, never copies)."""
    return Path(os.path.relpath(run_dir.resolve() / "figures", out.resolve())).as_posix()


def _paper_settings_section(paper_run: Path, out: Path) -> list[str]:
    """DDPG with Table 1 exactly (a run of profile ``paper``): per case the verdict, and its curves."""
    df = with_scenario(pd.read_csv(paper_run / "metrics.csv"))
    df = df[df.scenario == "nominal"]
    cfg = read_json(paper_run / "config.json")
    rows = [f"| case | DDPG (`{PAPER_AGENT}`), Table 1 settings | IAE norm | training steps | training s |",
            "|---|---|---|---|---|"]
    for case in _paper_cases():
        name = case.name
        if math.isnan(_val(df, name, PAPER_AGENT, "offset_over_eps")):
            continue
        verdict = _verdict(df, case)
        if case.events:
            verdict += f"; offset/ε {fmt(_val(df, name, PAPER_AGENT, 'offset_over_eps'), 1)}"
        rows.append(f"| {case.paper[0]} | {verdict} | {fmt(_val(df, name, PAPER_AGENT, 'iae_norm'), 3)} | "
                    f"{_val(df, name, PAPER_AGENT, 'train_steps'):.0f} | {_val(df, name, PAPER_AGENT, 'train_s'):.0f} |")
    seeds = sorted({int(s) for s in df.seed.unique()})
    lines = ["## With the paper's settings (Table 1 exactly)", "",
             f"From `{paper_run}` (profile `{cfg.get('profile')}`, DDPG only, seeds {seeds}); the table "
             "above uses the `standard` profile, whose changes from Table 1 are listed in each cell's "
             "`changes_from_table1` and in `paper/decisions.md`.", "",
             "\n".join(rows), ""]
    src = paper_run / "figures" / LEARNING_CURVES
    if src.exists():
        lines += [f"![learning curves with Table 1 settings]({_figures_link(paper_run, out)}/{src.name})", ""]
    return lines


def write_paper_report(run_dir: str | Path, out: str | Path = "paper", paper_run: str | Path | None = None,
                       change_run: str | Path | None = None) -> Path:
    """``paper_run``: optionally a run of profile ``paper`` (DDPG with Table 1) reported beside;
    ``change_run``: optionally a run of the plant-change cells with more seeds (its own section)."""
    run_dir, out = Path(run_dir), Path(out)
    everything = with_scenario(pd.read_csv(run_dir / "metrics.csv"))
    df = everything[everything.scenario == "nominal"]
    cfg = read_json(run_dir / "config.json")
    recs = [r for r in load_records(run_dir) if r["cell"].get("scenario", "nominal") == "nominal"]
    paper_df = paper_cfg = None
    if paper_run is not None:
        paper_df = with_scenario(pd.read_csv(Path(paper_run) / "metrics.csv"))
        paper_df, paper_cfg = paper_df[paper_df.scenario == "nominal"], read_json(Path(paper_run) / "config.json")
    out.mkdir(parents=True, exist_ok=True)
    figures = _figures_link(run_dir, out)
    lines = [
        "# Reproduction: Spielberg, Gopaluni & Loewen — Process Control using Deep Reinforcement Learning", "",
        f"Generated by `python -m bench paper {run_dir}"
        f"{f' --paper-run {paper_run}' if paper_run is not None else ''}"
        f"{f' --change-run {change_run}' if change_run is not None else ''}` from a run of profile `{cfg.get('profile')}` "
        f"({cfg.get('profile_description', '')}). Do not edit by hand: rerun the command.", "",
        describe(cfg), "",
        "Plant equations as corrected in SPEC §1 (paper machine in the journal's discrete form; distillation "
        "inputs labelled L, V; heating-coil quadratic coefficient −3.2681e−4 instead of the seed's −0.3681e−4).", "",
        "## The paper's claims next to ours", "", _claims_table(df, cfg, paper_df, paper_cfg), "",
    ]
    lines += _aggregate_section(aggregates(everything), run_dir, out)
    lines += gap_lines(everything, run_dir, _figures_link(run_dir, out))
    if paper_run is not None:
        lines += _paper_settings_section(Path(paper_run), out)
    lines += ["## Figures (ours, in the paper's order)", ""]
    figs = [("Fig. 6 (learning curves)", LEARNING_CURVES)]
    for case in _paper_cases():
        figs.append((case.paper[0], f"{case.name}_response.png"))
        if case.events:
            figs.append((f"{case.paper[0]}: around the change", f"{case.name}_zoom.png"))
    for title, name in figs:
        if (run_dir / "figures" / name).exists():
            lines += [f"### {title}", "", f"![{title}]({figures}/{name})", ""]
    lines += _change_section(run_dir, everything, out, Path(change_run) if change_run is not None else None)
    lines += ["## Section 7: DRL controller analogy with MPC, with numbers", "", _analogy_table(df, recs, everything), ""]
    lines += _drl_section(df, recs)
    summary = run_dir / "summary.md"
    if summary.exists():
        lines += ["## Full tables", "", "From the run's `summary.md`:", ""]
        body = summary.read_text(encoding="utf-8").split("\n", 1)[1]
        lines += [body.replace("](figures/", f"]({figures}/")]
    path = out / "README.md"
    atomic_write_text(path, "\n".join(lines) + "\n")
    return path
