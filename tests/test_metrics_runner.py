"""Metrics of SPEC §4 on hand-computed examples, and the closed-loop runner."""
from __future__ import annotations

import math

import numpy as np
import pytest

import plants
from bench import metrics as M
from bench.runner import Trajectory, run_closed_loop


def test_iae_ise_and_norm_by_hand():
    y = np.array([[0.0], [1.0], [2.0], [2.0]])
    sp = np.array([[2.0], [2.0], [2.0], [2.0]])
    assert M.iae(y, sp, dt=0.5).tolist() == [1.5]          # (2 + 1 + 0 + 0) * 0.5
    assert M.ise(y, sp, dt=0.5).tolist() == [2.5]          # (4 + 1) * 0.5
    # one step of size 2 from y0 = 0
    assert M.iae_norm(y, sp, 0.5, [(0, 4)], np.array([0.0])) == pytest.approx(0.75)


def test_offset_uses_the_last_fifth_of_each_segment():
    y = np.array([[0.0]] * 5 + [[1.0]] * 3 + [[1.2]] * 2)
    sp = np.array([[1.0]] * 10)
    off = M.offset(y, sp, [(0, 5), (5, 10)])
    # segment 1 tail: last 1 step (|0-1| = 1); segment 2 tail: last 1 step: 0.2
    np.testing.assert_allclose(off[:, 0], [1.0, 0.2])


def test_settling_overshoot_and_input_tv_by_hand():
    y = np.array([[0.0], [1.5], [2.3], [1.98], [2.01], [2.0]])
    sp = np.full((6, 1), 2.0)
    st = M.settling_times(y, sp, [(0, 6)], np.array([0.05]), dt=1.0)
    assert st.tolist() == [3.0]                            # within 0.05 from t = 3 on
    ov = M.overshoots(y, sp, [(0, 6)], np.array([0.0]))
    assert ov[0, 0] == pytest.approx(15.0)                 # peak 2.3 on a step of 2
    never = M.settling_times(np.zeros((6, 1)), sp, [(0, 6)], np.array([0.05]), 1.0)
    assert math.isnan(never[0])
    u = np.array([[0.0, 1.0], [2.0, 1.0], [1.0, 3.0]])
    assert M.input_tv(u).tolist() == [3.0, 2.0]
    assert M.bound_violations(np.array([[0.0], [-1.0], [101.0], [50.0]]), np.array([0.0]), np.array([100.0])) == 2


def test_downward_step_overshoot_and_unchanged_outputs():
    y = np.array([[4.0, 1.0], [1.5, 1.0], [2.0, 1.0]])
    sp = np.array([[2.0, 1.0]] * 3)
    ov = M.overshoots(y, sp, [(0, 3)], np.array([4.0, 1.0]))
    assert ov[0, 0] == pytest.approx(25.0)                 # undershoot to 1.5 on a step of -2
    assert math.isnan(ov[0, 1])                            # y2 setpoint did not change


def test_hold_time_and_plant_change_metrics_by_hand():
    y = np.array([[0.0]] * 10 + [[2.0]] * 10 + [[3.0]] * 5 + [[2.0]] * 15)
    sp = np.full((40, 1), 2.0)
    eps = np.array([0.1])
    assert M.hold_time(y, sp, eps, 0, 40, 5) == 10
    pc = M.plant_change_metrics(y, sp, eps, dt=1.0, change=20, k=5)
    assert pc["t_learn"] == 10.0 and pc["t_recover"] == 5.0
    assert pc["iae_before"] == pytest.approx(20.0) and pc["iae_after"] == pytest.approx(5.0)
    assert math.isnan(M.plant_change_metrics(np.zeros((40, 1)), sp, eps, 1.0, 20, 5)["t_recover"])


def test_timing_excludes_warmup():
    ns = np.array([10_000_000, 1000, 2000, 3000])
    tm = M.timing(ns, warmup=1)
    assert tm == {"median": 2.0, "p95": pytest.approx(2.9), "max": 3.0}


class Feedforward:
    """Steady-state inverse of the nominal paper machine (no feedback): a known trajectory."""
    name = "ff"

    def act(self, m):
        return m.y_sp / 0.125


class Broken:
    name = "broken"

    def act(self, m):
        return np.array([np.nan])


def test_runner_records_everything_and_metrics_follow_by_hand():
    case = plants.make_case("siso")
    tr = run_closed_loop(case, Feedforward())
    assert tr.y.shape == (400, 1) and tr.u.shape == (400, 1) and tr.act_ns.shape == (400,)
    assert np.all(tr.act_ns > 0)
    # y[t+1] = 0.6 y[t] + 0.05 * 16 = ... -> first segment error e_t = -2 * 0.6^t
    e = 2.0 * 0.6 ** np.arange(100)
    m = M.compute_metrics(tr)
    # the segments: 2 -> 6 -> 4 -> 8 each an exact geometric decay of the step
    expected = sum(abs(s) * e.sum() / 2.0 for s in (2, 4, -2, 4))
    assert m["iae"] == pytest.approx(expected, rel=1e-9)
    assert m["iae_norm"] == pytest.approx(expected / 12.0, rel=1e-9)
    assert m["offset"] < 1e-12 and m["bound_violations"] == 0 and m["overshoot"] == 0.0


def test_runner_clips_and_counts_out_of_bounds_and_rejects_nan():
    case = plants.make_case("siso")

    class TooBig:
        name = "big"

        def act(self, m):
            return np.array([150.0])

    tr = run_closed_loop(case, TooBig())
    assert np.all(tr.u == 100.0) and np.all(tr.u_raw == 150.0)
    assert M.compute_metrics(tr)["bound_violations"] == 400
    with pytest.raises(ValueError, match="finite"):
        run_closed_loop(case, Broken())


def test_runner_applies_plant_change_and_saves_atomically(tmp_path):
    case = plants.make_case("plant_change")
    tr = run_closed_loop(case, Feedforward())
    assert tr.y[2999, 0] == pytest.approx(2.0) and tr.y_final[0] == pytest.approx(4.0)
    path = tmp_path / "traj.npz"
    tr.save(str(path))
    back = Trajectory.load(str(path))
    np.testing.assert_array_equal(back.y, tr.y)
    assert back.events == [3000] and back.segments == [(0, 6000)]
    assert M.compute_metrics(back)["iae"] == M.compute_metrics(tr)["iae"]
    assert not list(tmp_path.glob("*.tmp*"))


def test_runner_passes_on_an_interrupt_a_library_swallowed(monkeypatch):
    # CasADi catches a Ctrl-C inside an IPOPT solve and carries on; bench's SIGINT handler leaves
    # a flag that the closed loop checks after every action
    from bench import runner
    monkeypatch.setattr(runner, "_interrupted", False)
    case = plants.make_case("siso")

    class SwallowsInterrupt:
        name = "swallow"
        calls = 0

        def act(self, m):
            self.calls += 1
            if self.calls == 10:
                try:
                    runner.on_sigint(2, None)     # what the handler does when Ctrl-C arrives here
                except KeyboardInterrupt:
                    pass                          # … and the library drops the exception
            return np.array([10.0])

    ctrl = SwallowsInterrupt()
    with pytest.raises(KeyboardInterrupt):
        run_closed_loop(case, ctrl)
    assert ctrl.calls == 10
