"""The stress suite's report: per case, controller × scenario tables (offset/ε, IAE relative to the
controller's own nominal IAE, bound violations, t_recover; mean and 95 % bootstrap CI over seeds),
a heat map of offset/ε, and one headline number per controller — the fraction of scenarios it holds
within 2ε.  Pure functions of the metrics table (``case, scenario, controller, seed, metric, value``).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from .check import with_scenario
from .profiles import case_names, controller_names, ordered
from .formatting import fmt
from .stats import summarise

__all__ = ["with_relative_iae", "robustness_tables", "headline", "HOLD", "summary_lines", "headline_table"]

NOMINAL = "nominal"
#: a scenario is "held" when the mean offset over seeds is within this many ε
HOLD = 2.0


def with_relative_iae(df: pd.DataFrame) -> pd.DataFrame:
    """Adds ``iae_rel_nominal`` rows: a cell's IAE over the same controller's and seed's nominal
    IAE on that case (1 = as good as nominally)."""
    df = with_scenario(df)
    iae = df[df.metric == "iae"]
    nominal = iae[iae.scenario == NOMINAL].set_index(["case", "controller", "seed"]).value
    rows = iae[iae.scenario != NOMINAL].copy()
    if rows.empty:
        return df
    ref = nominal.reindex(pd.MultiIndex.from_frame(rows[["case", "controller", "seed"]])).to_numpy()
    rows["value"] = rows.value.to_numpy() / np.where(ref > 0, ref, np.nan)
    rows["metric"] = "iae_rel_nominal"
    return pd.concat([df, rows], ignore_index=True)


def _scenarios(sub: pd.DataFrame) -> list[str]:
    """Scenario tags of a case in the grid's order (nominal first), unknown ones after."""
    from plants.scenarios import scenario_names
    case = sub.case.iloc[0]
    grid = [s.split("/", 1)[1] for s in scenario_names(case)]
    present = set(sub.scenario)
    return [s for s in grid if s in present] + sorted(present - set(grid))


def _cell(values: np.ndarray, decimals: int) -> str:
    s = summarise(values)
    if s["n_finite"] == 0:
        return "—" if s["n"] == 0 else f"never ({int(s['n'])}/{int(s['n'])})"
    txt = fmt(s["mean"], decimals)
    if s["n_finite"] > 1 and s["ci_high"] > s["ci_low"]:
        txt += f" [{fmt(s['ci_low'], decimals)}, {fmt(s['ci_high'], decimals)}]"
    if s["n_finite"] < s["n"]:
        txt += f" ({int(s['n'] - s['n_finite'])}/{int(s['n'])} never)"
    return txt


#: (metric, table title, decimals, applies when)
TABLES = [
    ("offset_over_eps", "offset/ε (worst segment; ≤ 1: held within the band)", 2),
    ("iae_rel_nominal", "IAE relative to the controller's own nominal IAE", 2),
    ("bound_violations", "bound violations (raw actions outside the input bounds, steps)", 0),
    ("t_recover", "t_recover after the plant change (s)", 0),
]


def robustness_tables(df: pd.DataFrame) -> dict[str, str]:
    """Markdown per case (cases with at least one stress scenario): one table per metric, rows
    scenarios, columns controllers; infeasible segments are flagged in the scenario column."""
    df = with_relative_iae(df)
    out = {}
    for case in ordered(df.case, case_names()):
        sub = df[df.case == case]
        if set(sub.scenario) <= {NOMINAL}:
            continue
        scen = _scenarios(sub)
        ctrls = ordered(sub.controller, controller_names())
        flags = sub[sub.metric == "infeasible_segments"].groupby("scenario").value.max()
        parts = []
        for metric, title, dec in TABLES:
            ms = sub[sub.metric == metric]
            if ms.empty or (metric == "bound_violations" and not np.any(ms.value.to_numpy() > 0)):
                continue
            rows = [f"**{title}**", "", "| scenario | " + " | ".join(ctrls) + " |",
                    "|---|" + "---|" * len(ctrls)]
            for s in scen:
                if metric == "iae_rel_nominal" and s == NOMINAL:
                    continue
                label = s + (f" ⚠ {int(flags[s])} infeasible segment(s)" if flags.get(s, 0) > 0 else "")
                cells = [_cell(ms[(ms.scenario == s) & (ms.controller == c)].value.to_numpy(dtype=float), dec)
                         for c in ctrls]
                rows.append(f"| {label} | " + " | ".join(cells) + " |")
            parts.append("\n".join(rows) + "\n")
        out[case] = "\n".join(parts)
    return out


def headline(df: pd.DataFrame) -> pd.DataFrame:
    """Per controller: scenarios run, scenarios held within ``HOLD``·ε (mean offset/ε over seeds)
    and that fraction, over every stress scenario (nominal excluded) of every case."""
    df = with_scenario(df)
    off = df[(df.metric == "offset_over_eps") & (df.scenario != NOMINAL)]
    means = off.groupby(["controller", "case", "scenario"]).value.mean().reset_index()
    rows = []
    for ctrl in ordered(means.controller, controller_names()):
        m = means[means.controller == ctrl].value.to_numpy(dtype=float)
        held = int(np.sum(np.isfinite(m) & (m <= HOLD)))
        rows.append({"controller": ctrl, "scenarios": len(m), "held": held,
                     "fraction": held / len(m) if len(m) else float("nan")})
    return pd.DataFrame(rows, columns=["controller", "scenarios", "held", "fraction"])


def headline_table(df: pd.DataFrame) -> str:
    h = headline(df)
    if h.empty:
        return ""
    lines = [f"| controller | scenarios held within {HOLD:g}ε | fraction |", "|---|---|---|"]
    lines += [f"| {r.controller} | {r.held} of {r.scenarios} | {r.fraction:.2f} |" for r in h.itertuples()]
    return "\n".join(lines) + "\n"


def summary_lines(df: pd.DataFrame) -> list[str]:
    """The stress section of ``summary.md`` (empty when the run has no stress scenario)."""
    tables = robustness_tables(df)
    if not tables:
        return []
    lines = ["## Robustness (stress suite)", "",
             "Controllers designed or trained on the nominal case only, evaluated on worlds that differ "
             "(`python -m bench scenarios` lists them). Mean over seeds [95 % bootstrap CI].", "",
             headline_table(df), ""]
    for case, text in tables.items():
        lines += [f"### {case}", "", text]
        fig = Path("figures") / f"{case}_robustness.png"
        lines += [f"![{case} robustness]({fig.as_posix()})", ""]
    return lines

