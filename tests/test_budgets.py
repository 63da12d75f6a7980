"""Learners at equal environment steps (controllers/evaluation.py): every learner's policy is
scored on the same fixed development episodes at the marks its training reaches, and scoring
does not change what training produces."""
from __future__ import annotations

import numpy as np
import pytest

import controllers.evaluation as evaluation
from controllers import make_controller
from plants import make_case


def test_the_score_is_the_mean_tail_offset_and_repeats():
    case = make_case("siso", seed=0)
    pid = make_controller("pid", case)
    pid.prepare()
    a = evaluation.score_policy(case, pid.act, pid.reset)
    assert a == evaluation.score_policy(case, pid.act, pid.reset)
    assert 0.0 <= a < 1.0                       # the tuned PID settles inside ε on training episodes
    hold = lambda m: np.array([50.0])           # a constant input leaves the setpoints far behind
    assert evaluation.score_policy(case, hold, lambda: None) > 10.0
    assert evaluation.marks_within(12_000) == [5_000, 12_000]


@pytest.mark.parametrize("name", ["td3", "ddpg"])
def test_marks_are_recorded_and_change_nothing(monkeypatch, name):
    monkeypatch.setattr(evaluation, "BUDGET_MARKS", (150, 250))
    case = make_case("siso", seed=0)
    runs = []
    for marks in ((150, 250), ()):
        monkeypatch.setattr(evaluation, "BUDGET_MARKS", marks)
        ctl = make_controller(name, case, profile="quick", train_steps=300)
        info = ctl.prepare()
        runs.append((info, ctl))
    (with_marks, a), (without, b) = runs
    assert [p["step"] for p in with_marks["budget_curve"]] == [150, 250]
    assert all(np.isfinite(p["offset_over_eps"]) for p in with_marks["budget_curve"])
    assert without.get("budget_curve", []) == []
    from controllers.base import Measurement
    for y in (1.0, 4.0, 9.0):
        m = Measurement(0, np.array([y]), np.array([5.0]), np.zeros(0), np.array([y]))
        a.reset(), b.reset()
        assert np.array_equal(a.act(m), b.act(m))


def test_the_table_and_figure_read_the_records(tmp_path):
    from bench.budgets import budget_frame, budget_lines
    from bench.figures import budget_figure

    def rec(ctrl, seed, curve, scenario="nominal", **prep):
        return {"cell": {"case": "siso", "controller": ctrl, "seed": seed, "scenario": scenario},
                "prepare": {"budget_curve": curve, "train_steps": curve[-1]["step"] if curve else 0,
                            "budget_protocol": evaluation.protocol(), **prep}}
    recs = [rec("td3", s, [{"step": 5000, "offset_over_eps": 2.0 + s}, {"step": 12000, "offset_over_eps": 1.0}])
            for s in (0, 1)]
    recs += [rec("ddpg", 0, [{"step": 5000, "offset_over_eps": 9.0}]),
             rec("td3", 0, [{"step": 5000, "offset_over_eps": 99.0}], scenario="mismatch-gain-1.3"),
             rec("td3", 5, [{"step": 5000, "offset_over_eps": 99.0}], deployed=True)]
    f = budget_frame(recs)
    assert len(f) == 5 and set(f.controller) == {"td3", "ddpg"}
    text = "\n".join(budget_lines(recs))
    assert "| td3 | 12,000 | 2.50 [2.00–3.00] (n=2) | 1.00 [1.00–1.00] (n=2) |" in text
    assert "| ddpg | 5,000 | 9.00 [9.00–9.00] (n=1) | — |" in text
    assert budget_figure(recs, tmp_path / "b.png").stat().st_size > 1000
    assert f"the same {evaluation.EPISODES} fixed development episodes" in text
    assert budget_lines([]) == []


def test_where_a_learner_took_its_budget_from_is_recorded():
    from controllers.sb3 import SB3Config
    cfg = SB3Config(algo="TD3", profile="standard")
    assert cfg.budget_source("siso") == "BUDGETS['standard']['siso']"
    assert "'*'" in cfg.budget_source("a_plugin_case") and "not listed" in cfg.budget_source("a_plugin_case")
    assert SB3Config(algo="TD3", train_steps=5).budget_source("siso") == "train_steps"
    ddpg = make_controller("ddpg", make_case("mimo", seed=0), profile="standard")
    assert ddpg._case_profile() == "CASE_PROFILES['standard']['mimo']"
    assert "no entry" in make_controller("ddpg", make_case("siso", seed=0), profile="paper")._case_profile()
