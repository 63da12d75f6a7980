"""``python -m bench paper RUN_DIR``: the reproduction report of Spielberg et al. (paper/README.md).

The paper's claims case by case next to what the run measured, its figures beside ours, and the
Section 7 DRL-vs-MPC analogy (7.1 model … 7.5 optimisation) as a table filled with the run's
numbers.  Everything quoted from the paper is in ``CLAIMS``; everything else comes from the run.
"""
from __future__ import annotations

import math
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from .experiment import load_records
from .io import atomic_write_text, read_json
from .report import fmt

__all__ = ["write_paper_report", "CLAIMS"]

#: what the paper says, per case (seed text §6; figures named as in the paper)
CLAIMS = {
    "siso": ("Case 1, paper machine (Figs. 6–8)", "Learned with reward eq. 17; the learned policy tracks "
             "setpoint changes (output and input responses shown, no numbers given)."),
    "mimo": ("Case 2, distillation column (Fig. 10)", "Learned with reward eq. 17; tracks both compositions "
             "(responses shown, no numbers given)."),
    "hvac": ("Case 3, heating coil (Figs. 11–12)", "Eq. 17 gave an offset and did not learn; with the discrete "
             "polar reward eq. 18 the response is smooth and offset-free."),
    "plant_change": ("Case 4, plant change (Figs. 13–14)", "Online learning at setpoint 2: learned by ≈ 2700 s; "
                     "after the gain doubled, re-learned ≈ 1500 s after the change."),
}


def _val(df: pd.DataFrame, case: str, ctrl: str, metric: str, how: str = "mean") -> float:
    v = df[(df.case == case) & (df.controller == ctrl) & (df.metric == metric)].value.to_numpy(dtype=float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return float("nan")
    return float(np.median(v)) if how == "median" else float(v.mean())


def _n_nan(df: pd.DataFrame, case: str, ctrl: str, metric: str) -> tuple[int, int]:
    v = df[(df.case == case) & (df.controller == ctrl) & (df.metric == metric)].value.to_numpy(dtype=float)
    return int(np.sum(~np.isfinite(v))), int(v.size)


def _verdict(df: pd.DataFrame, case: str) -> str:
    off = _val(df, case, "ddpg", "offset_over_eps")
    if math.isnan(off):
        return "not run"
    if case == "plant_change":
        tl_nan, n = _n_nan(df, case, "ddpg", "t_learn")
        tr_nan, _ = _n_nan(df, case, "ddpg", "t_recover")
        parts = []
        for ctrl, label in (("ddpg", "online from scratch"), ("ddpg_pretrained", "pretrained on siso")):
            tl_nan, n = _n_nan(df, case, ctrl, "t_learn")
            tr_nan, _ = _n_nan(df, case, ctrl, "t_recover")
            if n:
                parts.append(f"{label}: t_learn {fmt(_val(df, case, ctrl, 't_learn'), 0)} s ({n - tl_nan}/{n} seeds "
                             f"learned), t_recover {fmt(_val(df, case, ctrl, 't_recover'), 0)} s "
                             f"({n - tr_nan}/{n} recovered)")
        return "; ".join(parts)
    ok = "reproduced" if off <= 2.0 else "not reproduced"
    return f"{ok}: mean offset/ε = {fmt(off, 2)} (criterion ≤ 2)"


def _claims_table(df: pd.DataFrame) -> str:
    rows = ["| case | the paper | DDPG here | best classical here (IAE norm) | DDPG IAE norm |",
            "|---|---|---|---|---|"]
    for case, (title, claim) in CLAIMS.items():
        best = min(((c, _val(df, case, c, "iae_norm")) for c in ("pid", "lmpc", "nmpc")),
                   key=lambda t: (math.isnan(t[1]), t[1]))
        rows.append(f"| {title} | {claim} | {_verdict(df, case)} | {best[0]} {fmt(best[1], 3)} | "
                    f"{fmt(_val(df, case, 'ddpg', 'iae_norm'), 3)} |")
    return "\n".join(rows) + "\n"


def _analogy_table(df: pd.DataFrame, recs: list[dict[str, Any]]) -> str:
    def rec_val(ctrl: str, key: str, case: str | None = None) -> float:
        vals = [float(r["prepare"][key]) for r in recs if r["cell"]["controller"] == ctrl
                and key in r.get("prepare", {}) and (case is None or r["cell"]["case"] == case)]
        return float(np.mean(vals)) if vals else float("nan")

    train_steps = rec_val("ddpg", "train_steps")
    train_s = rec_val("ddpg", "train_s")
    pid_tune = rec_val("pid", "tuning_s")
    bv = {c: sum(_val(df, k, c, "bound_violations") for k in CLAIMS if not math.isnan(_val(df, k, c, "bound_violations")))
          for c in ("pid", "lmpc", "nmpc", "ddpg")}
    fails = {c: sum(_val(df, k, c, "solve_failures") for k in CLAIMS if not math.isnan(_val(df, k, c, "solve_failures")))
             for c in ("lmpc", "nmpc")}
    act = {c: _val(df, "mimo", c, "act_us_median", "median") for c in ("pid", "lmpc", "nmpc", "ddpg")}
    act_h = {c: _val(df, "hvac", c, "act_us_median", "median") for c in ("pid", "lmpc", "nmpc", "ddpg")}
    rec_pc = {c: _val(df, "plant_change", c, "t_recover") for c in ("pid", "lmpc", "nmpc", "ddpg", "ddpg_pretrained")}
    rows = [
        "| §7 | MPC (paper's view) | DRL (paper's view) | measured here |",
        "|---|---|---|---|",
        f"| 7.1 Model | needs an explicit model | learns from interaction, adapts when the plant changes | "
        f"MPC/PID designed from the nominal model in seconds (PID tuning {fmt(pid_tune, 2)} s); DDPG needed "
        f"{fmt(train_steps, 0)} training steps ({fmt(train_s, 0)} s) per case. After the gain doubled, "
        f"t_recover: pid {fmt(rec_pc['pid'], 0)} s, lmpc {fmt(rec_pc['lmpc'], 0)} s, nmpc {fmt(rec_pc['nmpc'], 0)} s, "
        f"ddpg (online) {fmt(rec_pc['ddpg'], 0)} s, ddpg pretrained {fmt(rec_pc['ddpg_pretrained'], 0)} s |",
        f"| 7.2 Constraints | hard constraints in the optimisation | via reward and eq. 21 gradient inversion | "
        f"raw outputs outside the input bounds (steps, summed over cases): lmpc {fmt(bv['lmpc'], 0)}, "
        f"nmpc {fmt(bv['nmpc'], 0)}, pid {fmt(bv['pid'], 0)} (clamped inside), ddpg {fmt(bv['ddpg'], 0)} |",
        f"| 7.3 Prediction | model rolled over a horizon | γ = 0.99 discounting (≈ 100-step look-ahead) | "
        f"mimo IAE/Σ|step|: lmpc {fmt(_val(df, 'mimo', 'lmpc', 'iae_norm'), 2)}, "
        f"nmpc {fmt(_val(df, 'mimo', 'nmpc', 'iae_norm'), 2)}, ddpg {fmt(_val(df, 'mimo', 'ddpg', 'iae_norm'), 2)}, "
        f"pid {fmt(_val(df, 'mimo', 'pid', 'iae_norm'), 2)} |",
        f"| 7.4 Hidden states | needs a state estimator | learns from outputs only | MPCs use an offset-free "
        f"disturbance estimator; hvac (T_wo measured) IAE/Σ|step|: nmpc {fmt(_val(df, 'hvac', 'nmpc', 'iae_norm'), 2)}, "
        f"ddpg {fmt(_val(df, 'hvac', 'ddpg', 'iae_norm'), 2)} |",
        f"| 7.5 Optimisation | solved online every step | learned offline, one forward pass per step | "
        f"median action time mimo: pid {fmt(act['pid'], 1)} µs, lmpc {fmt(act['lmpc'], 1)} µs, nmpc {fmt(act['nmpc'], 0)} µs, "
        f"ddpg {fmt(act['ddpg'], 1)} µs; hvac: nmpc {fmt(act_h['nmpc'], 0)} µs, ddpg {fmt(act_h['ddpg'], 1)} µs; "
        f"MPC solve failures: lmpc {fmt(fails['lmpc'], 0)}, nmpc {fmt(fails['nmpc'], 0)} |",
    ]
    return "\n".join(rows) + "\n"


def _paper_settings_section(paper_run: Path, fig_out: Path) -> list[str]:
    """DDPG with Table 1 exactly (a run of profile ``paper``): per case the verdict, and its curves."""
    df = pd.read_csv(paper_run / "metrics.csv")
    cfg = read_json(paper_run / "config.json")
    rows = ["| case | DDPG, Table 1 settings | IAE norm | training steps | training s |", "|---|---|---|---|---|"]
    for case, (title, _) in CLAIMS.items():
        if math.isnan(_val(df, case, "ddpg", "offset_over_eps")):
            continue
        verdict = _verdict(df, case)
        if case == "plant_change":
            verdict += f"; offset/ε {fmt(_val(df, case, 'ddpg', 'offset_over_eps'), 1)}"
        rows.append(f"| {title} | {verdict} | {fmt(_val(df, case, 'ddpg', 'iae_norm'), 3)} | "
                    f"{_val(df, case, 'ddpg', 'train_steps'):.0f} | {_val(df, case, 'ddpg', 'train_s'):.0f} |")
    seeds = sorted({int(s) for s in df.seed.unique()})
    lines = ["## With the paper's settings (Table 1 exactly)", "",
             f"From `{paper_run}` (profile `{cfg.get('profile')}`, DDPG only, seeds {seeds}); the table above "
             "uses the `standard` profile, whose changes from Table 1 are listed in `controllers/ddpg/config.py`.", "",
             "\n".join(rows), ""]
    src = paper_run / "figures" / "ddpg_learning_curves.png"
    if src.exists():
        shutil.copyfile(src, fig_out / "paper_settings_learning_curves.png")
        lines += ["![learning curves with Table 1 settings](figures/paper_settings_learning_curves.png)", ""]
    return lines


def write_paper_report(run_dir: str | Path, out: str | Path = "paper", paper_run: str | Path | None = None) -> Path:
    """``paper_run``: optionally a run of profile ``paper`` (DDPG with Table 1) reported beside."""
    run_dir, out = Path(run_dir), Path(out)
    df = pd.read_csv(run_dir / "metrics.csv")
    cfg = read_json(run_dir / "config.json")
    recs = load_records(run_dir)
    fig_out = out / "figures"
    fig_out.mkdir(parents=True, exist_ok=True)
    for p in sorted((run_dir / "figures").glob("*.png")):
        shutil.copyfile(p, fig_out / p.name)
    lines = [
        "# Reproduction: Spielberg, Gopaluni & Loewen — Process Control using Deep Reinforcement Learning", "",
        f"Generated by `python -m bench paper {run_dir}` from a run of profile `{cfg.get('profile')}` "
        f"({cfg.get('profile_description', '')}). Do not edit by hand: rerun the command.", "",
        "Plant equations as corrected in SPEC §1 (paper machine in the journal's discrete form; distillation "
        "inputs labelled L, V; heating-coil quadratic coefficient −3.2681e−4 instead of the seed's −0.3681e−4).", "",
        "## The paper's claims next to ours", "", _claims_table(df), "",
        "The paper gives figures but no numbers for cases 1–3; 'reproduced' means the DDPG policy holds every "
        "setpoint of the fixed evaluation scenario within 2ε on average over seeds.", "",
    ]
    figs = [("Fig. 6 (learning curve)", "ddpg_learning_curves.png"), ("Figs. 7–8 (case 1)", "siso_response.png"),
            ("Fig. 10 (case 2)", "mimo_response.png"), ("Figs. 11–12 (case 3)", "hvac_response.png"),
            ("Figs. 13–14 (case 4)", "plant_change_response.png"),
            ("Case 4 around the change", "plant_change_zoom.png")]
    if paper_run is not None:
        lines += _paper_settings_section(Path(paper_run), fig_out)
    lines += ["## Figures (ours, in the paper's order)", ""]
    for title, name in figs:
        if (fig_out / name).exists():
            lines += [f"### {title}", "", f"![{title}](figures/{name})", ""]
    lines += ["## Section 7: DRL controller analogy with MPC, with numbers", "", _analogy_table(df, recs), ""]
    summary = run_dir / "summary.md"
    if summary.exists():
        lines += ["## Full tables", "", "From the run's `summary.md`:", ""]
        body = summary.read_text(encoding="utf-8").split("\n", 1)[1]
        lines += [body.replace("](figures/", "](figures/")]
    path = out / "README.md"
    atomic_write_text(path, "\n".join(lines) + "\n")
    return path
