"""The oracle (bench/oracle.py): known values, a cross-check of its two formulations, that it is a
bound, that infeasible setpoints stay finite, and its cache in the run folder."""
from __future__ import annotations

import json

import numpy as np
import pytest

from bench import oracle
from bench.oracle import ensure_oracles, oracle_path, oracle_rows, problem_of, rollout, solve
from plants.scenarios import make_world


def _iae(pb, U) -> float:
    return float(np.abs(rollout(pb, U) - pb.ref).sum() * pb.dt)


def test_paper_machine_deadbeat_and_preview():
    # segment by segment: deadbeat within the bounds, 2 + 4 + 2 + 4 and 0.6 on the 4 → 8 step (the
    # input saturates: 0.6·4 + 0.05·100 = 7.4); with preview only y0 = 0 and that 0.6 remain
    pb = problem_of(make_world("siso/nominal", 0))
    r = solve(pb)
    assert r["method"] == "lp-highs"
    assert r["iae_oracle"] == pytest.approx(12.6, rel=1e-9)
    assert r["iae_preview"] == pytest.approx(2.6, rel=1e-9)
    assert r["segments_iae"] == pytest.approx([2.0, 4.0, 2.0, 4.6], rel=1e-9)


def test_lp_and_nlp_agree_on_a_linear_plant():
    # two formulations of one problem: HiGHS on the LP, IPOPT on the CasADi NLP
    pb = problem_of(make_world("siso/mismatch-pole-1.25", 0))
    lp, nlp = solve(pb, method="lp"), solve(pb, method="nlp")
    assert lp["method"] == "lp-highs" and nlp["method"] == "nlp-ipopt"
    for key in ("iae_oracle", "iae_preview"):
        assert nlp[key] == pytest.approx(lp[key], rel=1e-6)


def test_lp_refuses_a_nonlinear_plant():
    with pytest.raises(ValueError, match="affine"):
        solve(problem_of(make_world("hvac/nominal", 0)), method="lp")


@pytest.mark.parametrize("name", ["siso/input-step-0.05", "mimo/nominal", "hvac/nominal", "plant_change/change-gain-0.5"])
def test_no_input_sequence_beats_the_preview_bound(name):
    # every controller's applied inputs are one feasible sequence: random ones must not do better
    pb = problem_of(make_world(name, 0))
    r = solve(pb)
    rng = np.random.default_rng(1)
    candidates = [r["preview_inputs"], r["inputs"]]
    for _ in range(8):
        walk = np.cumsum(rng.normal(0.0, 0.05, pb.lo.shape), axis=0)
        candidates.append(pb.lo + (pb.hi - pb.lo) * (0.5 + 0.5 * np.tanh(walk)))
    for k in range(5):   # perturbations of the optimum itself
        candidates.append(np.clip(r["preview_inputs"] + rng.normal(0.0, 0.01 * (k + 1), pb.lo.shape) * (pb.hi - pb.lo),
                                  pb.lo, pb.hi))
    costs = [_iae(pb, U) for U in candidates]
    assert costs[0] == pytest.approx(r["iae_preview"], rel=1e-12)
    assert min(costs) >= r["iae_preview"] * (1.0 - 1e-7)
    assert r["iae_oracle"] >= r["iae_preview"] * (1.0 - 1e-7)


def test_the_classical_controllers_do_not_beat_it():
    from bench.runner import run_closed_loop
    from controllers import make_controller
    from plants import make_case
    for name in ("siso/mismatch-gain-1.3", "siso/output-step-10", "mimo/mismatch-k11-1.02"):
        world = make_world(name, 0)
        r = solve(problem_of(world))
        for ctrl in ("pid", "lmpc"):
            traj = run_closed_loop(world, make_controller(ctrl, make_case(world.name, seed=0)), seed=0)
            iae = float(np.abs(traj.y - traj.y_sp).sum() * traj.dt)
            assert iae >= r["iae_preview"] * (1.0 - 1e-7), (name, ctrl)
            assert iae >= r["iae_oracle"] * (1.0 - 1e-7), (name, ctrl)


def test_input_disturbance_narrows_the_effective_bounds():
    w = make_world("siso/input-step-0.05", 0)
    pb = problem_of(w)
    du = w.input_disturbance[:, 0]
    assert np.all(pb.lo[du > 0, 0] == pytest.approx(0.0 + du[du > 0]))
    assert np.all(pb.hi[du > 0, 0] == 100.0)
    assert np.all(pb.lo[du == 0, 0] == 0.0)
    w = make_world("siso/input-step--0.05", 0)
    pb = problem_of(w)
    assert pb.hi[-1, 0] == pytest.approx(95.0) and pb.lo[-1, 0] == 0.0


@pytest.mark.parametrize("name", ["siso/setpoints-high", "mimo/setpoints-high"])
def test_infeasible_setpoints_give_a_finite_cost(name):
    world = make_world(name, 0)
    assert world.infeasible
    r = solve(problem_of(world))
    assert np.isfinite(r["iae_oracle"]) and np.isfinite(r["iae_preview"]) and r["iae_oracle"] > 0


def test_noise_does_not_change_the_problem():
    assert problem_of(make_world("siso/noise-2", 3)).digest() == problem_of(make_world("siso/nominal", 3)).digest()
    assert problem_of(make_world("siso/nominal", 3)).digest() != problem_of(make_world("siso/mismatch-gain-1.3", 3)).digest()


def test_cache_in_the_run_folder(tmp_path, monkeypatch):
    tasks = [("siso", "nominal", 0), ("siso", "noise-1", 0), ("siso", "mismatch-gain-1.3", 0)]
    first = ensure_oracles(tmp_path, tasks)
    assert first[("siso", "nominal", 0)]["iae_oracle"] == pytest.approx(12.6)
    assert first[("siso", "noise-1", 0)]["same_as"] == "siso__seed0"      # the same problem: not solved twice
    for t in tasks:
        assert oracle_path(tmp_path, *t).is_file()

    def refuse(*a, **k):
        raise AssertionError("solved again")
    monkeypatch.setattr(oracle, "solve", refuse)
    again = ensure_oracles(tmp_path, tasks)
    assert again[("siso", "nominal", 0)]["iae_oracle"] == first[("siso", "nominal", 0)]["iae_oracle"]
    # an edited record is not trusted: it is solved again
    p = oracle_path(tmp_path, "siso", "mismatch-gain-1.3", 0)
    rec = json.loads(p.read_text())
    rec["iae_oracle"] = 1.0
    p.write_text(json.dumps(rec))
    monkeypatch.undo()
    fixed = ensure_oracles(tmp_path, tasks)
    assert fixed[("siso", "mismatch-gain-1.3", 0)]["iae_oracle"] == pytest.approx(first[("siso", "mismatch-gain-1.3", 0)]["iae_oracle"])
    # an unknown task (an external case whose module is gone) is left out, no error
    assert ("nope", "nominal", 0) not in ensure_oracles(tmp_path, [("nope", "nominal", 0)])


def test_ratio_rows():
    rec = {"iae_oracle": 4.0, "iae_preview": 2.0}
    assert oracle_rows({"iae": 6.0}, rec) == {"iae_oracle": 4.0, "iae_preview": 2.0, "iae_ratio": 1.5}
    assert np.isnan(oracle_rows({"iae": 6.0}, {"iae_oracle": float("nan"), "iae_preview": 1.0})["iae_ratio"])
    assert oracle_rows({"iae": 6.0}, None) == {}


def test_nonlinear_problems_are_solved_on_a_pool_and_written_as_they_finish(tmp_path):
    tasks = [("hvac", "nominal", 0), ("hvac", "nominal", 1), ("siso", "nominal", 0)]
    got = ensure_oracles(tmp_path, tasks, jobs=2)
    assert set(got) == set(tasks)
    for t in tasks:
        rec = json.loads(oracle_path(tmp_path, *t).read_text())
        assert rec["status"] == "ok" and np.isfinite(rec["iae_oracle"]) and rec["iae_oracle"] >= rec["iae_preview"]
    assert got[("hvac", "nominal", 0)]["method"] == "nlp-ipopt" and got[("siso", "nominal", 0)]["method"] == "lp-highs"
