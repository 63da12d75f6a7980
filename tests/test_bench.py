"""The bench: resumable runs, tidy metrics, reports, regression check and CLI exit codes.

These use a small fixed-gain controller (tests/fakes.py) in place of the real ones, so they test
the bench's mechanics in seconds; the real controllers are run end to end in test_end_to_end.py."""
from __future__ import annotations

import dataclasses
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import controllers
from bench.check import compare, tolerance_for
from bench.cli import main
from bench.experiment import METRIC_COLUMNS, run_benchmark

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def fake_registry(monkeypatch):
    for k, e in list(controllers.REGISTRY.items()):
        fake = "fakes:FakeFixedPI" if e.deterministic else "fakes:FakePI"
        monkeypatch.setitem(controllers.REGISTRY, k, dataclasses.replace(e, target=fake))


@pytest.fixture
def run_dir(tmp_path, fake_registry):
    out = tmp_path / "run"
    res = run_benchmark("quick", out, jobs=1, progress=False)
    assert res["failed"] == [] and res["ran"] == 17
    return out


def test_run_folder_is_complete_and_tidy(run_dir):
    df = pd.read_csv(run_dir / "metrics.csv")
    assert list(df.columns) == METRIC_COLUMNS
    assert set(df.case) == {"siso", "mimo", "hvac", "plant_change"}
    assert set(df.controller) == {"pid", "lmpc", "nmpc", "ddpg", "ddpg_pretrained"}
    for m in ("iae", "ise", "iae_norm", "offset", "settling_time", "overshoot", "input_tv", "bound_violations",
              "act_us_median", "act_us_p95", "act_us_max"):
        assert m in set(df.metric), m
    pc = df[df.case == "plant_change"]
    assert {"t_learn", "t_recover", "iae_before", "iae_after"} <= set(pc.metric)
    assert len(list((run_dir / "trajectories").glob("*.npz"))) == 17
    assert (run_dir / "config.json").exists()
    import json

    from bench.check import host_cpu
    assert json.loads((run_dir / "cells" / "siso__pid__seed0.json").read_text())["cpu"] == host_cpu()


def test_resume_skips_finished_cells_and_gives_the_same_metrics(tmp_path, fake_registry, run_dir):
    out = tmp_path / "partial"
    run_benchmark("quick", out, cases=["siso"], jobs=1, progress=False)
    before = (out / "cells" / "siso__pid__seed0.json").stat().st_mtime_ns
    res = run_benchmark("quick", out, jobs=2, progress=False)
    assert res["skipped"] == 4 and res["ran"] == 13
    assert (out / "cells" / "siso__pid__seed0.json").stat().st_mtime_ns == before
    a, b = pd.read_csv(out / "metrics.csv"), pd.read_csv(run_dir / "metrics.csv")
    keep = lambda d: d[~d.metric.str.contains("_us_|_s$", regex=True)].reset_index(drop=True)  # noqa: E731
    pd.testing.assert_frame_equal(keep(a), keep(b))


def test_check_passes_unperturbed_and_fails_naming_perturbed_metrics(run_dir, capsys):
    base = run_dir / "metrics.csv"
    assert main(["check", str(run_dir), "--baseline", str(base)]) == 0
    df = pd.read_csv(base)
    i = df.index[(df.case == "mimo") & (df.controller == "lmpc") & (df.metric == "iae")][0]
    df.loc[i, "value"] *= 1.01
    j = df.index[(df.case == "siso") & (df.controller == "ddpg") & (df.metric == "offset")][0]
    df.loc[j, "value"] += 1.0
    k = df.index[(df.case == "siso") & (df.controller == "pid") & (df.metric == "act_us_median")][0]
    df.loc[k, "value"] *= 100  # wall times are not checked
    perturbed = run_dir.parent / "perturbed.csv"
    df.to_csv(perturbed, index=False)
    capsys.readouterr()
    assert main(["check", str(run_dir), "--baseline", str(perturbed)]) == 1
    out = capsys.readouterr().out
    assert "mimo/lmpc/seed0 iae" in out and "siso/ddpg/seed0 offset" in out
    assert "act_us_median" not in out and "2 of" in out


def test_check_picks_this_cpus_baseline_and_elsewhere_counts_only_deterministic_failures(
        run_dir, tmp_path, monkeypatch, capsys):
    import bench.check as check
    df = pd.read_csv(run_dir / "metrics.csv")
    j = df.index[(df.case == "siso") & (df.controller == "ddpg") & (df.metric == "offset")][0]
    df.loc[j, "value"] += 1.0                                  # a learner outside its tolerance
    (tmp_path / "othercpu").mkdir()
    df.to_csv(tmp_path / "othercpu" / "metrics.csv", index=False)
    monkeypatch.setattr(check, "BASELINE_DIR", tmp_path)
    monkeypatch.setattr(check, "host_cpu", lambda: "thiscpu")
    assert check.select_baseline("thiscpu", tmp_path) == (tmp_path / "othercpu" / "metrics.csv", False)
    assert check.select_baseline("othercpu", tmp_path) == (tmp_path / "othercpu" / "metrics.csv", True)
    assert check.select_baseline("x", tmp_path / "empty") == (None, False)
    capsys.readouterr()
    assert main(["check", str(run_dir)]) == 0                  # another CPU's baseline: listed, not counted
    out = capsys.readouterr().out
    assert "recorded on othercpu, this CPU is thiscpu" in out
    assert "(learner, not counted) siso/ddpg/seed0 offset" in out and "1 outside tolerance" in out
    i = df.index[(df.case == "mimo") & (df.controller == "lmpc") & (df.metric == "iae")][0]
    df.loc[i, "value"] *= 1.01                                 # a deterministic controller: still a failure
    df.to_csv(tmp_path / "othercpu" / "metrics.csv", index=False)
    assert main(["check", str(run_dir)]) == 1
    out = capsys.readouterr().out
    assert "check FAILED: 1 of" in out and "mimo/lmpc/seed0 iae" in out
    (tmp_path / "thiscpu").mkdir()                             # this CPU's own baseline: every metric counts
    df.to_csv(tmp_path / "thiscpu" / "metrics.csv", index=False)
    assert main(["check", str(run_dir)]) == 1
    out = capsys.readouterr().out
    assert "check FAILED: 2 of" in out and "not counted" not in out
    assert check.host_cpu() and isinstance(check.host_cpu(), str)
    # an explicit --baseline: a committed one of another CPU counts as another CPU's, a user's file as this one's
    assert not check.same_cpu_baseline(tmp_path / "othercpu" / "metrics.csv", "thiscpu", tmp_path)
    assert check.same_cpu_baseline(tmp_path / "thiscpu" / "metrics.csv", "thiscpu", tmp_path)
    assert check.same_cpu_baseline(run_dir / "metrics.csv", "thiscpu", tmp_path / "othercpu")  # not under the root
    # a CPU that LLVM cannot name never has a baseline of its own
    (tmp_path / "generic-x86_64").mkdir()
    df.to_csv(tmp_path / "generic-x86_64" / "metrics.csv", index=False)
    assert check.select_baseline("generic-x86_64", tmp_path)[1] is False
    assert not check.same_cpu_baseline(tmp_path / "generic-x86_64" / "metrics.csv", "generic-x86_64", tmp_path)
    # a learner's missing metric still counts on another CPU
    fails = check.compare(pd.read_csv(run_dir / "metrics.csv").query("not (controller == 'ddpg' and metric == 'iae')"),
                          pd.read_csv(tmp_path / "othercpu" / "metrics.csv"))
    counted, listed = check.split_learner_differences(fails)
    assert any(f.metric == "iae" and f.controller == "ddpg" for f in counted)
    assert all(f.why.startswith("outside tolerance") for f in listed)
    run_nan = pd.read_csv(run_dir / "metrics.csv")                 # a learner's NaN (never settled): listed
    run_nan.loc[(run_nan.controller == "ddpg") & (run_nan.metric == "iae"), "value"] = float("nan")
    counted, listed = check.split_learner_differences(check.compare(run_nan, pd.read_csv(tmp_path / "othercpu" / "metrics.csv")))
    assert any(f.metric == "iae" and f.why == "NaN in the run" for f in listed)
    assert not any(f.metric == "iae" and f.controller == "ddpg" for f in counted)
    monkeypatch.setattr(check, "BASELINE_DIR", tmp_path / "none")    # nothing committed: one line, exit 2
    assert main(["check", str(run_dir)]) == 2
    assert "no baseline committed" in capsys.readouterr().err


def test_tolerances_tight_for_deterministic_exact_for_learners_none_for_wall_time():
    assert tolerance_for("lmpc", "iae").rel <= 1e-5
    assert all((tolerance_for(c, m).rel, tolerance_for(c, m).abs) == (0.0, 0.0)
               for c in ("ddpg", "td3") for m in ("iae", "t_recover", "offset"))
    assert tolerance_for("nmpc", "act_us_median") is None and tolerance_for("ddpg", "train_s") is None
    base = pd.DataFrame([("siso", "nominal", "pid", 0, "iae", 10.0)], columns=METRIC_COLUMNS)
    assert compare(base.iloc[0:0], base)[0].why == "cell missing from the run"


def test_bad_usage_exits_2_with_one_line(tmp_path, capsys, run_dir):
    cases = [
        ["run", "--case", "nope"],
        ["run", "--controller", "mpc"],
        ["run", "--all", "--profile", "huge"],
        ["run"],
        ["report", str(tmp_path)],
        ["check", str(tmp_path), "--baseline", str(run_dir / "metrics.csv")],
        ["check", str(run_dir), "--baseline", str(tmp_path / "missing.csv")],
        ["run", "--all", "--profile", "standard", "--out", str(run_dir)],  # a quick run folder
        ["run", "--all", "--jobs", "0"],
    ]
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "x.txt").write_text("not a run")
    cases.append(["run", "--case", "siso", "--profile", "quick", "--out", str(tmp_path / "junk")])
    for argv in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0 and "error" in err and "Traceback" not in err, (argv, err)


def test_cli_usage_errors_in_a_subprocess_exit_2_without_traceback(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("a file, not a folder")
    for argv in (["run", "--case", "nope"], ["paper", str(tmp_path)],
                 ["run", "--case", "siso", "--profile", "quick", "--out", str(blocker / "sub")]):
        p = subprocess.run([sys.executable, "-m", "bench", *argv], cwd=ROOT, capture_output=True, text=True)
        assert p.returncode == 2, (argv, p.stderr)
        assert "Traceback" not in p.stderr and len(p.stderr.strip().splitlines()) == 1, p.stderr


def test_report_and_paper_are_written(run_dir, tmp_path):
    assert main(["report", str(run_dir)]) == 0
    text = (run_dir / "summary.md").read_text()
    assert "## siso" in text and "## Plant change" in text and "## Compute cost" in text
    for f in ("siso_response.png", "mimo_response.png", "hvac_response.png", "plant_change_response.png",
              "plant_change_zoom.png", "plant_change_seeds.png", "learning_curves.png", "act_time.png", "iae_norm.png"):
        assert (run_dir / "figures" / f).stat().st_size > 5000, f
    out = tmp_path / "paper"
    assert main(["paper", str(run_dir), "--out", str(out)]) == 0
    paper = (out / "README.md").read_text()
    assert "7.1 Model" in paper and "7.5 Optimisation" in paper and "≈ 2700 s" in paper
    assert "## Case 4, plant change (Figs. 13–14): every seed" in paper and "plant_change_seeds.png" in paper
    # the report links the run's figures (relative to itself), it does not copy them
    assert not (out / "figures").exists()
    links = re.findall(r"!\[[^]]*\]\(([^)]+)\)", paper)
    assert links and all((out / link).resolve().is_file() for link in links), links
    assert any(link.endswith("siso_response.png") for link in links)
    # a second run reported as "the paper's settings" (here the same folder stands in for it)
    assert main(["paper", str(run_dir), "--out", str(tmp_path / "p2"), "--paper-run", str(run_dir)]) == 0
    p2 = (tmp_path / "p2" / "README.md").read_text()
    assert "With the paper's settings (Table 1 exactly)" in p2 and "| Case 2, distillation column" in p2
    assert "learning curves with Table 1 settings" in p2


def test_failed_cell_is_reported_not_lost(tmp_path, monkeypatch, fake_registry):
    import fakes

    def boom(self, m):
        if self.plant.name == "distillation":
            raise RuntimeError("solver exploded")
        return np.zeros(self.plant.nu) + self.plant.u_min

    monkeypatch.setattr(fakes.FakePI, "act", boom)
    res = run_benchmark("quick", tmp_path / "r", cases=["siso", "mimo"], controllers=["pid"], jobs=1, progress=False)
    assert res["failed"] == ["mimo__pid__seed0"] and res["ran"] == 1
    assert "solver exploded" in (tmp_path / "r" / "errors" / "mimo__pid__seed0.txt").read_text()
    assert (tmp_path / "r" / "cells" / "siso__pid__seed0.json").exists()


@pytest.mark.parametrize("edit, why", [
    (lambda df: df.assign(seed=df.seed.astype(object).where(df.index != 3, "x")), "seed 'x' is not an integer"),
    (lambda df: df.assign(value=df.value.astype(object).where(df.index != 5, "abc")), "value 'abc' is not a number"),
    (lambda df: df.iloc[0:0], "holds no metrics"),
])
def test_check_refuses_a_broken_baseline_in_one_line(run_dir, tmp_path, capsys, edit, why):
    bad = tmp_path / "bad.csv"
    edit(pd.read_csv(run_dir / "metrics.csv")).to_csv(bad, index=False)
    capsys.readouterr()
    assert main(["check", str(run_dir), "--baseline", str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert why in err and len(err.splitlines()) == 1


def test_paper_report_change_section_gives_every_seed_and_the_other_changes(tmp_path):
    """Case 4 "every seed": t_learn/t_recover per seed and agent, the count of seeds that got
    there, and per change-* scenario of the stress suite the recovered seeds."""
    from bench.paper import _change_section
    rows = []
    for seed, (tl, tr, tr_p) in enumerate([(2000.0, 1400.0, 700.0), (float("nan"), float("nan"), 1500.0)]):
        rows += [("plant_change", "nominal", "ddpg", seed, "t_learn", tl), ("plant_change", "nominal", "ddpg", seed, "t_recover", tr),
                 ("plant_change", "nominal", "ddpg_pretrained", seed, "t_learn", 250.0),
                 ("plant_change", "nominal", "ddpg_pretrained", seed, "t_recover", tr_p),
                 ("plant_change", "change-gain-0.5", "ddpg", seed, "t_recover", float("nan")),
                 ("plant_change", "change-gain-0.5", "ddpg_pretrained", seed, "t_recover", 900.0 + seed)]
    df = pd.DataFrame(rows, columns=["case", "scenario", "controller", "seed", "metric", "value"])
    text = "\n".join(_change_section(tmp_path, df, tmp_path, None))
    assert "| 0 | 2000 | 1400 | 250 | 700 |" in text and "| 1 | — | — | 250 | 1500 |" in text
    assert "| mean of the seeds that got there (count) | 2000 (1/2) | 1400 (1/2) | 250 (2/2) | 1100 (2/2) |" in text
    assert "| change-gain-0.5 | never (0/2) | 900 (2/2) |" in text
    assert _change_section(tmp_path, df[df.controller == "pid"], tmp_path, None) == []
    # a seed without a cell of one agent is n/a and left out of its count; an absent agent is not named
    part = df[~((df.controller == "ddpg_pretrained") & (df.seed == 1))]
    text = "\n".join(_change_section(tmp_path, part, tmp_path, None))
    assert "| 1 | — | — | n/a | n/a |" in text and "| 250 (1/1) | 700 (1/1) |" in text
    text = "\n".join(_change_section(tmp_path, df[df.controller == "ddpg"], tmp_path, None))
    assert "ddpg_pretrained" not in text and "| seed | `ddpg` t_learn [s] | `ddpg` t_recover [s] |" in text


def test_paper_report_drl_section_is_computed_from_the_rows():
    """The section "the paper's DDPG against current DRL": one row per agent and case, mean and
    bootstrap CI over seeds, recovered seeds counted, and the better/worse sentence from the means."""
    from bench.paper import _drl_section
    rows = []
    for seed, (o_ddpg, o_td3, tr) in enumerate([(1.0, 0.5, 300.0), (2.0, 0.7, float("nan")), (3.0, 0.6, 500.0)]):
        for case, ctrl, off in (("siso", "ddpg", o_ddpg), ("siso", "td3", o_td3), ("mimo", "ddpg", 0.5), ("mimo", "td3", 8.0)):
            rows += [(case, "nominal", ctrl, seed, "offset_over_eps", off), (case, "nominal", ctrl, seed, "iae_norm", 2 * off)]
        rows += [("plant_change", "nominal", "td3", seed, "t_recover", tr), ("plant_change", "nominal", "td3", seed, "iae_norm", 1.0),
                 ("plant_change", "nominal", "td3", seed, "offset_over_eps", 0.1)]
    df = pd.DataFrame(rows, columns=["case", "scenario", "controller", "seed", "metric", "value"])
    recs = [{"cell": {"case": "siso", "controller": "td3"}, "prepare": {"train_steps": 20000, "train_s": 200.0}}]
    text = "\n".join(_drl_section(df, recs))
    assert "## The paper's DDPG against current DRL" in text
    assert "| siso | ddpg | 4.00 [" in text and "| siso | td3 | 1.20 [" in text and "| 20000 | 200 |" in text
    assert "| plant_change | td3 | 1.00 | 0.10 | 400 (2/3) |" in text
    assert "better on: mimo vs td3 (0.50 against 8.00)" in text and "worse on: siso vs td3 (2.00 against 0.60)" in text
    assert _drl_section(df[df.controller == "ddpg"], recs) == []     # no DRL rows: no section
