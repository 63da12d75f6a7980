"""bench/stats.py: the aggregate statistics (rliable) against small cases computed by hand, their
reproducibility, and who is compared with whom (read from the registry)."""
from __future__ import annotations

import re

import numpy as np
import pandas as pd
import pytest

from bench import stats


def _long(per_task: dict[tuple[str, str], dict[str, list[float]]], column: str = "score") -> pd.DataFrame:
    """A long score table from ``{(case, scenario): {controller: [score of seed 0, 1, …]}}``."""
    rows = [{"case": c, "scenario": s, "controller": ctrl, "seed": i, column: v}
            for (c, s), by in per_task.items() for ctrl, vals in by.items() for i, v in enumerate(vals)]
    return pd.DataFrame(rows)


def test_iqm_trims_a_quarter_at_each_end_of_all_runs():
    # 2 tasks × 4 seeds = 8 runs {0, 1, 2, 3, 4, 5, 6, 100}: IQM = mean(2, 3, 4, 5) = 3.5 (the
    # outlier 100 and the smallest two are trimmed); the mean would be 15.125
    scores = _long({("siso", "nominal"): {"a": [0, 1, 2, 3]}, ("siso", "x"): {"a": [4, 5, 6, 100]}})
    row = stats.aggregate_iqm(scores, reps=200).iloc[0]
    assert row.iqm == pytest.approx(3.5) and row.seeds == 4 and row.tasks == 2
    assert row.iqm_low <= row.iqm <= row.iqm_high
    assert stats.iqm(np.array([0, 1, 2, 3, 4, 5, 6, 100.0])) == pytest.approx(3.5)


def test_aggregate_is_independent_of_the_score_and_its_name():
    """Any column works (the aggregation knows nothing of offset/ε); a deterministic controller —
    the same score on every seed — has a zero-width interval."""
    scores = _long({("siso", "nominal"): {"a": [2.0, 2.0, 2.0], "b": [1.0, 3.0, 5.0]}}, column="iae_norm")
    t = stats.aggregate_iqm(scores, column="iae_norm", reps=300).set_index("controller")
    assert t.loc["a", "iqm"] == t.loc["a", "iqm_low"] == t.loc["a", "iqm_high"] == 2.0
    assert t.loc["b", "iqm_low"] < 3.0 < t.loc["b", "iqm_high"]


def test_probability_of_improvement_by_hand_and_of_identical_samples():
    # lower is better: on one task A = {1, 3}, B = {2, 4}: 1<2, 1<4, 3<4 of the 4 pairs, 3<2 not → 0.75;
    # with a tie, A = {1, 2}, B = {2, 3}: 1<2, 1<3, 2<3 and 2=2 counts half → 3.5/4
    s = _long({("siso", "nominal"): {"a": [1, 3], "b": [2, 4], "c": [1, 2], "d": [2, 3], "e": [1, 3]}})
    p = stats.probability_of_improvement(s, [("a", "b"), ("c", "d"), ("a", "e"), ("b", "a")], reps=300)
    assert list(p.p) == pytest.approx([0.75, 0.875, 0.5, 0.25])
    assert (p.p_low <= p.p).all() and (p.p <= p.p_high).all()
    # averaged over the tasks both ran: A always better on one, always worse on the other → 0.5
    two = _long({("siso", "nominal"): {"a": [0, 0], "b": [1, 1]}, ("mimo", "nominal"): {"a": [1, 1], "b": [0, 0]},
                 ("hvac", "nominal"): {"a": [5, 5]}})
    row = stats.probability_of_improvement(two, [("a", "b")], reps=100).iloc[0]
    assert row.p == 0.5 and row.tasks == 2 and row.p_low == row.p_high == 0.5
    # higher is better turns it round
    assert stats.probability_of_improvement(s, [("a", "b")], reps=50, lower_is_better=False).p.iloc[0] == 0.25


def test_the_vectorised_statistic_is_rliables():
    from rliable import metrics
    rng = np.random.default_rng(3)
    for shape_x, shape_y in (((5, 4), (3, 4)), ((10, 7), (10, 7)), ((2, 1), (6, 1))):
        x = rng.integers(0, 4, shape_x).astype(float)     # small integers: ties on purpose
        y = rng.integers(0, 4, shape_y).astype(float)
        assert stats._poi_statistic(x, y)[0] == pytest.approx(metrics.probability_of_improvement(x, y), abs=1e-12)
    x = rng.normal(size=(4, 3))
    assert stats._poi_statistic(x, x.copy())[0] == 0.5 == metrics.probability_of_improvement(x, x.copy())
    s = _long({("siso", "nominal"): {"a": [1, 3, 2], "b": [2, 4, 2]}, ("mimo", "nominal"): {"a": [0, 5, 1], "b": [2, 2, 2]}})
    fast = stats.probability_of_improvement(s, [("a", "b")], reps=40)
    exact = stats.probability_of_improvement(s, [("a", "b")], reps=40, exact=True)
    pd.testing.assert_frame_equal(fast, exact)


def test_performance_profile_by_hand_and_monotone():
    # runs {0.5, 1.5, 3, 10}: at τ = 1 a quarter are ≤ τ, at 2 a half, at the cap all
    s = _long({("siso", "nominal"): {"a": [0.5, 1.5]}, ("mimo", "nominal"): {"a": [3.0, 10.0]}})
    prof = stats.performance_profiles(s, taus=[0.1, 1.0, 2.0, 10.0], reps=300)["a"]
    assert list(prof["profile"]) == [0.0, 0.25, 0.5, 1.0]
    assert np.all(prof["low"] <= prof["profile"] + 1e-12) and np.all(prof["profile"] <= prof["high"] + 1e-12)
    rng = np.random.default_rng(0)
    big = _long({(c, "nominal"): {"a": list(rng.lognormal(size=6))} for c in ("siso", "mimo", "hvac")})
    p = stats.performance_profiles(big, reps=200)["a"]
    assert len(p["taus"]) == len(stats.profile_taus()) and p["taus"][-1] == pytest.approx(stats.SCORE_CAP)
    assert np.all(np.diff(p["profile"]) >= 0) and np.all(np.diff(p["low"]) >= -1e-12)
    assert np.all(np.diff(p["high"]) >= -1e-12)


def test_seeded_bootstrap_reproduces_and_leaves_the_global_generator_alone():
    rng = np.random.default_rng(1)
    s = _long({(c, "nominal"): {"a": list(rng.normal(size=5)), "b": list(rng.normal(size=5))}
               for c in ("siso", "mimo")})
    np.random.seed(7)
    before = np.random.get_state()[1].copy()
    one = stats.aggregate_iqm(s, reps=500)
    pd.testing.assert_frame_equal(one, stats.aggregate_iqm(s, reps=500))
    assert np.array_equal(np.random.get_state()[1], before)
    pd.testing.assert_frame_equal(stats.probability_of_improvement(s, [("a", "b")], reps=300),
                                  stats.probability_of_improvement(s, [("a", "b")], reps=300))
    # a controller's interval does not depend on what else is in the table
    alone = stats.aggregate_iqm(s[s.controller == "b"], reps=500)
    pd.testing.assert_frame_equal(alone.reset_index(drop=True), one[one.controller == "b"].reset_index(drop=True))
    assert not stats.aggregate_iqm(s, reps=500, seed=stats.BOOT_SEED + 1).equals(one)


def test_score_table_caps_and_scores_failures_at_the_cap():
    m = pd.DataFrame({"case": "siso", "scenario": "nominal", "controller": "a", "seed": [0, 1, 2, 3],
                      "metric": stats.SCORE_METRIC, "value": [0.5, 50.0, np.inf, np.nan]})
    m = pd.concat([m, m.assign(metric="iae", value=1.0)])
    s = stats.score_table(m)
    assert list(s.columns) == ["case", "scenario", "controller", "seed", "score"]
    assert list(s.score) == [0.5, stats.SCORE_CAP, stats.SCORE_CAP, stats.SCORE_CAP]
    raw = stats.score_table(m, cap=None)
    with pytest.raises(ValueError, match="non-finite"):
        stats.aggregate_iqm(raw)


def test_score_matrix_keeps_the_seeds_common_to_its_tasks():
    s = _long({("siso", "nominal"): {"a": [1, 2, 3]}, ("mimo", "nominal"): {"a": [4, 5]}})
    m, seeds, tasks = stats.score_matrix(s, "a")
    assert seeds == [0, 1] and m.shape == (2, 2)
    assert sorted(tasks) == [("mimo", "nominal"), ("siso", "nominal")]


def test_pairs_come_from_the_registry():
    """Every learning controller against every classical one, then the paper's DDPG against each
    algorithm-family (SB3) agent; names are the registry's, none typed here."""
    from controllers.registry import PAPER_AGENT, REGISTRY
    names = list(REGISTRY)
    pairs = stats.comparison_pairs(names)
    learn, clas = stats.learners(names), stats.classical(names)
    assert clas and learn and set(clas) | set(learn) == set(names) and not set(clas) & set(learn)
    assert all(REGISTRY[c].deterministic for c in clas) and not any(REGISTRY[c].deterministic for c in learn)
    assert pairs[:len(learn) * len(clas)] == [(a, b) for a in learn for b in clas]
    rest = pairs[len(learn) * len(clas):]
    assert rest and all(a == PAPER_AGENT for a, _ in rest)
    assert [b for _, b in rest] == [n for n in learn if "algo" in REGISTRY[n].config_fields()]
    assert {n for n in learn if "algo" in REGISTRY[n].options} <= {b for _, b in rest}
    assert PAPER_AGENT in learn and stats.role(PAPER_AGENT) != "classical" and stats.role("no-such") is None


# --- the reports on a small fake run folder ----------------------------------------------------------

@pytest.fixture
def fake_run(tmp_path, monkeypatch):
    """A run folder of the quick profile on one case, its nominal and one stress scenario, 3 seeds,
    every controller replaced by the fixed-gain stand-in of tests/fakes.py (as tests/test_bench.py)."""
    import dataclasses

    import controllers
    from bench.experiment import run_benchmark
    from plants import case_names
    from plants.scenarios import scenario_names
    for k, e in list(controllers.REGISTRY.items()):
        monkeypatch.setitem(controllers.REGISTRY, k, dataclasses.replace(
            e, target="fakes:FakeFixedPI" if e.deterministic else "fakes:FakePI"))
    case = case_names()[0]
    stress = next(s for s in scenario_names(case) if not s.endswith("/nominal"))
    out = tmp_path / "run"
    res = run_benchmark("quick", out, cases=[case], seeds=3, scenarios=[stress], jobs=1, progress=False)
    assert res["failed"] == []
    return out


def test_summary_and_paper_report_have_the_aggregate_tables(fake_run, tmp_path):
    from bench.cli import main
    from bench.io import read_json
    from bench.protocol import describe
    from controllers.registry import PAPER_AGENT, PAPER_AGENT_PRETRAINED
    assert main(["report", str(fake_run)]) == 0
    text = (fake_run / "summary.md").read_text()
    cfg = read_json(fake_run / "config.json")
    assert describe(cfg) in text.split("## ", 1)[0]          # the header states the split and seeds
    metrics = pd.read_csv(fake_run / "metrics.csv")
    ctrls = list(dict.fromkeys(metrics.controller))
    pairs = stats.comparison_pairs(ctrls)
    assert pairs and all(b in stats.classical(ctrls) for _, b in pairs[:3])
    agg = text.split("## Aggregate over tasks and seeds", 1)[1].split("\n## ", 1)[0]
    assert "| controller | role | seeds | IQM, nominal cases [95 % CI] | IQM, every scenario [95 % CI] |" in agg
    for c in ctrls:
        assert f"| {c} | {stats.role(c)} | 3 | " in agg
    assert "### Probability of improvement" in agg
    for a, b in pairs:
        assert re.search(rf"^\| {a} \| {b} \| 2 \| 3, 3 \| \d\.\d\d", agg, re.M), (a, b)
    assert "![performance profiles](figures/performance_profiles.png)" in agg
    assert (fake_run / "figures" / "performance_profiles.png").stat().st_size > 5000
    # per-case tables keep mean and CI over seeds
    assert f"\n## {metrics.case.iloc[0]}\n" in text and "| controller | IAE norm |" in text
    # bit for bit on a second report
    from bench.report import write_summary
    assert write_summary(fake_run).read_text() == text
    out = tmp_path / "paper"
    assert main(["paper", str(fake_run), "--out", str(out)]) == 0
    paper = (out / "README.md").read_text()
    head = paper.split("## Headline: across tasks and seeds", 1)[1].split("\n## ", 1)[0]
    assert describe(cfg) in paper.split("## ", 1)[0]
    assert "| controller | role | seeds |" in head and f"| {PAPER_AGENT} | " in head
    assert re.search(rf"^\| {PAPER_AGENT} \| [a-z_]+ \| 2 \| 3, 3 \| ", head, re.M)
    firsts = re.findall(r"^\| ([^ |]+) \| [^ |]+ \| \d+ \| \d+, \d+ \|", head, re.M)     # the P(A better than B) rows
    assert firsts and set(firsts) <= {PAPER_AGENT, PAPER_AGENT_PRETRAINED}


def test_the_summary_names_the_cpu_models_of_its_cells():
    from bench.report import cpu_line
    rec = lambda ctrl, cpu: {"cell": {"controller": ctrl}, "cpu": cpu}   # noqa: E731
    assert "every cell ran on `znver3` (2 cells)" in cpu_line([rec("pid", "znver3"), rec("ddpg", "znver3")])
    mixed = cpu_line([rec("pid", "znver3"), rec("td3", "znver5"), rec("ddpg", "znver3")])
    assert "`znver3` 2 cells (ddpg 1, pid 1); `znver5` 1 cells (td3 1)" in mixed and "compares only rows of one model" in mixed
    assert "not recorded" in cpu_line([{"cell": {"controller": "pid"}}])


def test_the_iae_bars_take_ten_identical_seeds(tmp_path):
    """A deterministic controller on a noise-free case gives every seed the same value; the
    bootstrap bounds may then round past the mean, which must not become a negative error bar."""
    from bench.figures import iae_bars_figure
    rows = [("siso", "nominal", "pid", s, "iae_norm", 1.2100000000000002) for s in range(100, 110)]
    rows += [("siso", "nominal", "ddpg", s, "iae_norm", 3.0 + 0.1 * s) for s in range(100, 110)]
    df = pd.DataFrame(rows, columns=["case", "scenario", "controller", "seed", "metric", "value"])
    assert iae_bars_figure(df, tmp_path / "iae_norm.png").stat().st_size > 1000
