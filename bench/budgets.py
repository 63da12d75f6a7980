"""Learners at equal environment steps: the ``budget_curve`` of every training record
(:mod:`controllers.evaluation`, the fixed development episodes) as a table and a figure.

Pure functions of the run folder's cell records: per case, learner and mark the mean offset/ε over
the seeds whose training reached the mark, with the seeds' min–max.  A learner deployed from
another case (plant_change's siso agents) is shown under the case it trained on.  The episodes
the curves were scored on are what the records say (``budget_protocol``).  The figure:
``bench.figures.budget_figure``."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from .formatting import fmt
from .profiles import case_names, controller_names, ordered

__all__ = ["budget_frame", "budget_table", "budget_lines", "budget_protocol", "BUDGETS_FIGURE"]

BUDGETS_FIGURE = "budgets.png"


def budget_frame(records: list[dict[str, Any]]) -> pd.DataFrame:
    """``case, controller, seed, step, offset_over_eps, trained_steps`` of every nominal cell
    whose training record carries a budget curve (once per training: deployed copies dropped)."""
    rows = []
    for r in records:
        cell, prep = r.get("cell") or {}, r.get("prepare") or {}
        if cell.get("scenario", "nominal") != "nominal" or prep.get("deployed") or prep.get("pretrained_on"):
            continue
        for p in prep.get("budget_curve") or []:
            if isinstance(p, dict) and "step" in p and "offset_over_eps" in p:
                rows.append({"case": cell["case"], "controller": cell["controller"], "seed": int(cell["seed"]),
                             "step": int(p["step"]), "offset_over_eps": float(p["offset_over_eps"]),
                             "trained_steps": int(prep.get("train_steps") or 0)})
    return pd.DataFrame(rows, columns=["case", "controller", "seed", "step", "offset_over_eps", "trained_steps"])


def budget_table(frame: pd.DataFrame, case: str) -> str:
    """Markdown: one row per learner, one column per mark: mean offset/ε [min–max] (n seeds)."""
    f = frame[frame.case == case]
    marks = sorted(f.step.unique())
    lines = ["| learner | trained steps | " + " | ".join(f"{m:,} steps" for m in marks) + " |",
             "|---|---|" + "---|" * len(marks)]
    for ctrl in ordered(f.controller.unique(), controller_names()):
        g = f[f.controller == ctrl]
        trained = sorted(set(g.trained_steps))
        cells = []
        for m in marks:
            v = g[g.step == m].offset_over_eps.to_numpy()
            cells.append(f"{fmt(float(np.mean(v)), 2)} [{fmt(float(v.min()), 2)}–{fmt(float(v.max()), 2)}] (n={v.size})"
                         if v.size else "—")
        lines.append(f"| {ctrl} | {', '.join(f'{t:,}' for t in trained)} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def budget_protocol(records: list[dict[str, Any]]) -> dict[str, Any] | None:
    """The scoring protocol a record with a budget curve names (the first found)."""
    for r in records:
        p = (r.get("prepare") or {}).get("budget_protocol")
        if isinstance(p, dict) and {"episodes", "seed", "tail"} <= set(p):
            return p
    return None


def budget_lines(records: list[dict[str, Any]], figures: str = "figures") -> list[str]:
    """The summary's section (empty when no record has a curve)."""
    frame = budget_frame(records)
    if frame.empty:
        return []
    proto = budget_protocol(records)
    how = (f"the same {proto['episodes']} fixed development episodes (the case's training sampler, seed "
           f"{proto['seed']}, nominal plant, full length): mean |e|/ε over each episode's last "
           f"{float(proto['tail']):.0%}" if proto else "the same fixed development episodes")
    out = ["## Learners at equal environment steps", "",
           f"Each learner's deterministic policy, scored while it trained on {how}, mean over seeds "
           "[min–max]. A learner is "
           "scored only at the marks its budget reaches (—: not trained that long), so a row's last "
           "column is its budget; compare rows column by column.", ""]
    for case in ordered(frame.case.unique(), case_names()):
        out += [f"**{case}**", "", budget_table(frame, case), ""]
    out += [f"![offset at equal environment steps]({figures}/{BUDGETS_FIGURE})", ""]
    return out
