"""Linear (OSQP) and nonlinear (CasADi) MPC: closed loop on every case, lmpc/nmpc agreement,
the verbs (prepare once, reset and act only after it), OSQP's public update path, bad input,
solver failures and the shared design pieces (the package controllers/mpc/)."""
from __future__ import annotations

import functools
import json

import numpy as np
import pytest

import plants
from bench.metrics import compute_metrics
from bench.runner import run_closed_loop
from controllers import make_controller
from controllers.base import Measurement
from controllers.mpc import (DisturbanceEstimator, LinearMPC, MPCConfig, NonlinearMPC, SteadyStateTarget,
                             condensed_qp, design_mpc, qp_matrices, robustly_stable, terminal_weight)

CASES = ["siso", "mimo", "hvac", "plant_change"]
MPCS = ["lmpc", "nmpc"]


@functools.lru_cache(maxsize=None)
def closed_loop(name: str, case_name: str, **config):
    """One evaluation run per (controller, case, config), shared by the tests of this file."""
    case = plants.make_case(case_name)
    ctl = make_controller(name, case, **config)
    info = ctl.prepare()
    traj = run_closed_loop(case, ctl)
    return case, ctl, info, traj, compute_metrics(traj)


# --- closed loop on every case ---------------------------------------------------------------

@pytest.mark.parametrize("case_name", CASES)
@pytest.mark.parametrize("name", MPCS)
def test_closed_loop(name: str, case_name: str) -> None:
    case, ctl, info, traj, M = closed_loop(name, case_name)
    plant = case.plant
    # stable: outputs stay in the plant's range and every segment settles into the band
    assert np.all(np.isfinite(traj.y))
    assert np.all(traj.y >= plant.y_min - 1.0) and np.all(traj.y <= plant.y_max + 1.0)
    assert M["unsettled_steps"] == 0
    # offset-free: offset ≤ ε on every segment
    assert M["offset_over_eps"] <= 1.0, M
    # hard input bounds: raw outputs never outside (nothing to clip), applied inputs inside
    assert M["bound_violations"] == 0
    assert np.array_equal(traj.u_raw, traj.u)
    assert np.all(traj.u_raw >= plant.u_min) and np.all(traj.u_raw <= plant.u_max)
    assert traj.stats["solve_failures"] == 0 and traj.stats["solves"] == case.n_steps
    if case_name == "plant_change":
        assert np.isfinite(M["t_recover"]) and np.isfinite(M["t_learn"])
        assert M["offset"] <= case.eps[0]


@pytest.mark.parametrize("name", MPCS)
def test_prepare_record(name: str) -> None:
    _, ctl, info, _, _ = closed_loop(name, "hvac")
    json.dumps(info)  # JSON-serialisable
    assert info["horizon"] >= 20 and info["setup_s"] > 0
    assert info["r_weight"] > 0
    json.dumps(ctl.describe())


def test_nmpc_uses_only_the_active_valve_range() -> None:
    _, _, info, traj, _ = closed_loop("nmpc", "hvac")
    lo = info["active_input_range"][0][0]
    assert 150.0 < lo < 160.0      # the valve's water flow is zero below ≈ 153.6
    assert np.all(traj.u >= lo - 1e-5)   # IPOPT relaxes bounds by 1e-8 relative


# --- lmpc and nmpc agree with the same model, horizon and weights --------------------------

@pytest.mark.parametrize("case_name", ["siso", "mimo"])
def test_lmpc_nmpc_agree(case_name: str) -> None:
    _, lmpc, li, tl, ml = closed_loop("lmpc", case_name)
    _, nmpc, ni, tn, mn = closed_loop("nmpc", case_name)
    assert li["r_weight"] == ni["r_weight"] and li["horizon"] == ni["horizon"]
    assert np.allclose(li["P"], ni["P"])
    assert abs(ml["iae"] - mn["iae"]) / ml["iae"] < 0.01
    assert np.max(np.abs(tl.y - tn.y)) < 1e-2 * np.max(np.abs(tl.y_sp))


@pytest.mark.parametrize("case_name", CASES)
def test_nmpc_default_solver_matches_ipopt(case_name: str) -> None:
    """The default (sqpmethod + qrqp, warm-started) reaches IPOPT's closed loop: every IAE within
    1e-6 relative (measured ≤ 5e-8), no failures, no fallback needed."""
    _, ctl, info, ts, ms = closed_loop("nmpc", case_name)
    _, _, ii, ti, mi = closed_loop("nmpc", case_name, solver="ipopt")
    assert ctl.config.solver == "sqpmethod" and "sqpmethod/qrqp, ipopt fallback" in info["formulation"]
    assert "ipopt" in ii["formulation"] and "fallback" not in ii["formulation"]
    for k in [k for k in mi if k.startswith("iae")]:
        assert abs(ms[k] - mi[k]) <= 1e-6 * abs(mi[k]), (k, ms[k], mi[k])
    assert ts.stats["solve_failures"] == ti.stats["solve_failures"] == 0
    assert ts.stats["fallback_solves"] == 0


@pytest.mark.parametrize("how", ["raises", "no outputs"])
def test_nmpc_fallback_solver_is_counted(how: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """A failing primary solve goes to IPOPT from the same warm start and is counted; without a
    fallback solver the same step is a counted solve failure.  Failing: raising (CasADi on NaN),
    or returning no outputs (a Ctrl-C inside a CasADi solve; CI found the AttributeError it gave)."""
    case = plants.make_case("siso")
    n_failed = case.n_steps // 7

    def run_failing_every_7th(**config):
        """A closed loop whose primary solver fails on every 7th call."""
        ctl = make_controller("nmpc", case, **config)
        ctl.prepare()
        primary, calls = ctl._solver, {"n": 0}

        def failing(*args, **kw):
            calls["n"] += 1
            if calls["n"] % 7 == 0:
                if how == "raises":
                    raise RuntimeError("simulated solver failure")
                return {k: None for k in primary(*args, **kw)}
            return primary(*args, **kw)
        failing.stats = primary.stats
        ctl._solver = failing
        return run_closed_loop(case, ctl)

    traj = run_failing_every_7th()
    assert traj.stats["fallback_solves"] == n_failed and traj.stats["solve_failures"] == 0
    ref = closed_loop("nmpc", "siso")[3]
    assert np.max(np.abs(traj.u - ref.u)) < 1e-6 * np.ptp(ref.u)   # IPOPT's answer, same loop
    traj2 = run_failing_every_7th(fallback_solver=None)
    assert traj2.stats["solve_failures"] == n_failed and traj2.stats["fallback_solves"] == 0


def test_agreement_with_rate_bounds_and_sqpmethod() -> None:
    """Rate bounds are hard constraints in both; sqpmethod (qrqp, the default) and IPOPT agree."""
    _, _, _, tl, ml = closed_loop("lmpc", "siso", du_max=(5.0,))
    _, _, _, tn, mn = closed_loop("nmpc", "siso", du_max=(5.0,), solver="ipopt")
    for traj in (tl, tn):
        assert np.max(np.abs(np.diff(traj.u[:, 0]))) <= 5.0 + 1e-9   # clipped into the rate bound
    assert abs(ml["iae"] - mn["iae"]) / ml["iae"] < 0.01
    assert ml["offset_over_eps"] <= 1.0 and mn["offset_over_eps"] <= 1.0


# --- the verbs ---------------------------------------------------------------------------------

def test_class_attributes() -> None:
    assert (LinearMPC.name, LinearMPC.color, NonlinearMPC.name, NonlinearMPC.color) == \
        ("lmpc", "tab:green", "nmpc", "tab:purple")
    for cls in (LinearMPC, NonlinearMPC):
        assert cls.deterministic and not cls.learns_online


@pytest.mark.parametrize("name", MPCS)
def test_prepare_is_idempotent(name: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """The second prepare() returns the first record without designing or building again."""
    import controllers.mpc.controller as mpc_controller
    calls = []
    design = mpc_controller.design_mpc

    def counting(*args):
        calls.append(1)
        return design(*args)
    monkeypatch.setattr(mpc_controller, "design_mpc", counting)
    ctl = make_controller(name, "siso")
    info = ctl.prepare()
    solver, target = ctl._solver, ctl._target
    assert ctl.prepare() is info
    assert len(calls) == 1 and ctl._solver is solver and ctl._target is target


@pytest.mark.parametrize("name", MPCS)
def test_reset_and_act_before_prepare_raise(name: str) -> None:
    case = plants.make_case("siso")
    ctl = make_controller(name, case)
    x = np.array(case.x0)
    m = Measurement(0, case.plant.output(x), case.setpoints[0], case.d[0], x)
    cls = type(ctl).__name__
    with pytest.raises(RuntimeError, match=rf"{cls}\.prepare\(\) must run before reset\(\)/act\(\)"):
        ctl.reset()
    with pytest.raises(RuntimeError, match=rf"{cls}\.prepare\(\) must run before"):
        ctl.act(m)
    assert ctl._solver is None    # neither designed lazily


def test_reset_clears_the_run_state_only() -> None:
    """Two runs of one prepared controller are identical (warm start, estimator, target, fallback
    plan and OSQP's last bounds are run state), and reset() does not design again."""
    case = plants.make_case("siso")
    ctl = make_controller("lmpc", case)
    ctl.prepare()
    solver = ctl._solver
    first, second = run_closed_loop(case, ctl), run_closed_loop(case, ctl)
    assert np.array_equal(first.u_raw, second.u_raw) and first.stats == second.stats
    assert ctl._solver is solver


def test_lmpc_solves_through_the_public_osqp_update_path(monkeypatch: pytest.MonkeyPatch) -> None:
    """At every checked step the warm-started solver, updated through ``osqp.OSQP.update`` (q every
    step; l and u only when they changed), returns what a fresh OSQP solver set up with that step's
    QP returns — and not what the previous step's QP gives (so the update reaches the solver)."""
    import osqp
    import scipy.sparse as sp
    case = plants.make_case("siso")          # setpoint steps at 100, 200, 300
    ctl = make_controller("lmpc", case)
    ctl.prepare()
    solver = ctl._solver
    sent: dict[str, np.ndarray] = {}
    kinds: list[tuple[str, ...]] = []
    steps: list[tuple[dict[str, np.ndarray], np.ndarray]] = []
    update, solve = solver.update, solver.solve

    def spy_update(**kw):
        kinds.append(tuple(sorted(kw)))
        sent.update({k: np.array(v) for k, v in kw.items()})
        return update(**kw)

    def spy_solve(**kw):
        res = solve(**kw)
        steps.append((dict(sent), np.array(res.x)))
        return res
    monkeypatch.setattr(solver, "update", spy_update)
    monkeypatch.setattr(solver, "solve", spy_solve)
    run_closed_loop(case, ctl)
    assert len(steps) == case.n_steps
    checked = (0, 1, 100, 101, 102, 200, 201, 300, 301)
    assert {kinds[t] for t in checked} == {("l", "q", "u"), ("q",)}   # both update paths are exercised
    W = ctl.design
    H = qp_matrices(W.qp, W.Q, W.R, W.S, W.P)[0]
    P, A = sp.triu(sp.csc_matrix(H), format="csc"), sp.identity(H.shape[0], format="csc")

    def fresh(v: dict[str, np.ndarray]) -> np.ndarray:
        f = osqp.OSQP()
        f.setup(P, v["q"], A, v["l"], v["u"], verbose=False, eps_abs=1e-10, eps_rel=1e-10, polishing=False,
                max_iter=100000)
        return f.solve(raise_error=False).x

    for t in checked:
        qp, x = steps[t]
        assert np.allclose(x, fresh(qp), rtol=0.0, atol=1e-3), t
        if t in (100, 101, 200, 300):              # the QP changed: the previous one's answer is far off
            assert np.max(np.abs(x - fresh(steps[t - 1][0]))) > 1.0, t


@pytest.mark.parametrize("case_name", CASES)
def test_lmpc_step_pieces_give_the_plain_formulas_bits(case_name: str) -> None:
    """The step's fast paths (``ndarray.dot``, float-list bound tests, constants computed once, the
    no-disturbance predictor, the state read-out) return exactly the bits of the plain formulas."""
    from controllers.mpc.target import within
    case = plants.make_case(case_name)
    ctl = make_controller("lmpc", case)
    ctl.prepare()
    lm, nx, nu, nd = ctl.design.model, case.plant.nx, case.plant.nu, case.plant.nd
    A, B, Bd = lm.A, lm.B, lm.Bd
    c = lm.x_op + lm.f_op - A @ lm.x_op - B @ lm.u_op - Bd @ lm.d_op
    Jx, Jr = ctl._target._lin[:2]
    rng = np.random.default_rng(3)
    same = lambda a, b: a.shape == b.shape and a.tobytes() == b.tobytes()
    for _ in range(300):
        x, u, d, w = (rng.normal(size=n) * 10.0 ** rng.uniform(-3, 3) for n in (nx, nu, nd, nx))
        assert same(ctl._estimator.predict(x, u, d, d), A @ x + B @ u + Bd @ d + c)
        k = -(Bd @ d + c + w)
        r = rng.normal(size=nu) * 10.0
        z = Jx @ k + Jr @ r
        x_s, u_s, ok = ctl._target.solve(r, d, w)
        if ok:
            assert same(x_s, z[:nx]) and same(u_s, z[nx:])
        for M in (ctl._Gx, ctl._Gu, ctl._tile, ctl._estimator.Phi, ctl._estimator.I_Phi):
            v = rng.normal(size=M.shape[1])
            assert same(M.dot(v), M @ v)
        y = rng.normal(size=case.plant.ny)
        m = Measurement(0, y, y, d, x)
        ref = np.array(x, dtype=float)
        ref[ctl._measure.out_idx] = y
        assert same(ctl._measure(m), ref)
    lo, hi = np.array([0.0, -1.0]), np.array([1.0, 1.0])
    for v in ([0.0, -1.0], [1.0, 1.0], [0.5, 0.0], [-1e-300, 0.0], [0.5, 1.0 + 1e-16], [np.nan, 0.0], [0.5, np.inf]):
        a = np.array(v)
        assert within(a.tolist(), lo.tolist(), hi.tolist()) == bool((a >= lo).all() and (a <= hi).all()), v
    from controllers.mpc import clip_into_bounds
    from controllers.mpc.controller import _InputLimits
    tol = np.array([1e-3, 2e-3])
    limits = _InputLimits(lo, hi, tol)
    for _ in range(2000):
        u = np.where(rng.random(2) < 0.5, lo, hi) + rng.choice([0.0, 1.0, -1.0]) * rng.random(2) * 3e-3
        (a, ok_a), (b, ok_b) = limits.clip(u), clip_into_bounds(u, lo, hi, tol)
        assert ok_a == ok_b and a.tobytes() == b.tobytes()


@pytest.mark.parametrize("du_max", [None, (0.5,)])
def test_lmpc_answer_is_clipped_or_refused_as_clip_into_bounds_says(du_max, monkeypatch: pytest.MonkeyPatch) -> None:
    """An answer slightly outside the step's limits (within ``bound_tol``) is clipped, one further
    outside counts as a failed solve: the decision and the input of :func:`clip_into_bounds`."""
    from controllers.mpc import clip_into_bounds
    case = plants.make_case("siso")
    ctl = make_controller("lmpc", case, du_max=du_max)
    ctl.prepare()
    W, solve = ctl.design, ctl._solve
    offsets = {50: 0.5, 51: 2.0, 52: -0.5, 53: -2.0}      # in units of the tolerance
    seen = []

    def patched(*args):
        plan = solve(*args)
        t = ctl._solves - 1
        if plan is not None and t in offsets:
            lo, hi = W.input_limits(ctl._u_last)
            edge = hi if offsets[t] > 0 else lo
            plan = plan.copy()
            plan[0] = edge + offsets[t] * ctl._tol
            u0, ok = clip_into_bounds(plan[0], lo, hi, ctl._tol)
            seen.append((t, ok, u0, ctl._failures))
        return plan
    ctl._solve = patched
    act = ctl.act
    got = {}

    def recording(m):
        u = act(m)
        got[m.t] = (u.copy(), ctl._failures)
        return u
    ctl.act = recording
    run_closed_loop(case, ctl)
    assert [(t, ok) for t, ok, _, _ in seen] == [(50, True), (51, False), (52, True), (53, False)]
    for t, ok, u0, failures in seen:
        u, f = got[t]
        assert f == failures + (not ok)
        if ok:
            assert u.tobytes() == u0.tobytes()


# --- bad input and failures ------------------------------------------------------------------

@pytest.mark.parametrize("name", MPCS)
def test_nan_measurement_raises(name: str) -> None:
    case = plants.make_case("hvac")
    ctl = make_controller(name, case, horizon=20)
    ctl.prepare()
    x = np.array(case.x0)
    good = Measurement(0, case.plant.output(x), np.array([30.0]), case.d[0], x)
    ctl.act(good)
    for bad in (good._replace(y=np.array([np.nan])), good._replace(y_sp=np.array([np.inf])),
                good._replace(d=np.array([0.75, np.nan, 7.0])), good._replace(x=np.array([np.nan, 30.0]))):
        with pytest.raises(ValueError, match="NaN"):
            ctl.act(bad)


def test_bad_config_raises() -> None:
    with pytest.raises(ValueError, match="horizon"):
        make_controller("lmpc", "siso", horizon=0)
    with pytest.raises(ValueError, match="solver"):
        make_controller("nmpc", "siso", solver="snopt")
    with pytest.raises(ValueError, match="unknown option"):
        make_controller("lmpc", "siso", polish=True)


@pytest.mark.parametrize("name", MPCS)
def test_every_solve_failing_is_counted_and_the_run_completes(name: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """nmpc: IPOPT (no fallback: it is the fallback) with max_iter = 0 never converges (sqpmethod
    does on steps where the shifted warm start is already optimal).  lmpc: OSQP's answers are all declared
    failed (no status accepted) — a tiny max_iter does not fail every step, because a
    warm-started step at steady state converges in one ADMM iteration."""
    case = plants.make_case("siso")
    if name == "lmpc":
        import controllers.mpc.lmpc
        monkeypatch.setattr(controllers.mpc.lmpc, "_OK", ())
        ctl = make_controller(name, case)
    else:
        ctl = make_controller(name, case, max_iter=0, solver="ipopt")
    ctl.prepare()
    traj = run_closed_loop(case, ctl)
    assert traj.stats["solve_failures"] == traj.stats["solves"] == case.n_steps
    M = compute_metrics(traj)
    assert M["solve_failures"] == case.n_steps and M["bound_violations"] == 0
    # no plan was ever computed: the fallback holds the last applied input (first: the target input)
    assert np.all(traj.u == traj.u[0])
    assert np.all(traj.u >= case.plant.u_min) and np.all(traj.u <= case.plant.u_max)


def test_osqp_iteration_limit_is_a_counted_failure() -> None:
    case = plants.make_case("siso")
    ctl = make_controller("lmpc", case, max_iter=1, check_termination=1)
    ctl.prepare()
    traj = run_closed_loop(case, ctl)
    assert 0 < traj.stats["solve_failures"] < traj.stats["solves"] == case.n_steps
    assert compute_metrics(traj)["bound_violations"] == 0


@pytest.mark.parametrize("name", MPCS)
def test_failed_solve_holds_the_shifted_plan(name: str) -> None:
    """Steps 101–103, just after the setpoint step at 100, fail (solver raises / reports failure):
    the inputs are the plan of step 100, shifted; the next successful solve takes over again."""
    case = plants.make_case("siso")
    ctl = make_controller(name, case, **({"fallback_solver": None} if name == "nmpc" else {}))
    ctl.prepare()
    plans: dict[int, np.ndarray] = {}
    fail = {101, 102, 103}
    if name == "lmpc":
        solve = ctl._solve

        def patched(*args):
            if ctl._solves - 1 in fail:
                return None
            return solve(*args)
        ctl._solve = patched
    else:
        solver = ctl._solver

        class Failing:
            def __call__(self, **kw):
                if ctl._solves - 1 in fail:
                    raise RuntimeError("forced failure")
                return solver(**kw)

            def stats(self):
                return solver.stats()
        ctl._solver = Failing()
    act = ctl.act

    ages: dict[int, int] = {}

    def recording(m):
        u = act(m)
        plans[m.t], ages[m.t] = ctl._plan.plan.copy(), ctl._plan.age
        return u
    ctl.act = recording
    traj = run_closed_loop(case, ctl)
    assert traj.stats["solve_failures"] == 3
    for k, t in enumerate(sorted(fail), start=1):
        assert np.allclose(traj.u[t], plans[100][k])
        assert ages[t] == k
    assert ages[104] == 0      # solving again
    assert compute_metrics(traj)["offset_over_eps"] <= 1.0


# --- design pieces ---------------------------------------------------------------------------

def test_robustness_rule_is_tight() -> None:
    """The chosen r_weight keeps the unconstrained loop (estimator included) stable up to the
    gain margin; a 3× more aggressive weight does not."""
    case = plants.make_case("siso")
    cfg = MPCConfig()
    W = design_mpc(case, cfg)
    A, B, C = W.model.A, W.model.B, W.model.C
    gains = np.linspace(0.05, cfg.gain_margin, 60)
    assert robustly_stable(A, B, C, *qp_matrices(W.qp, W.Q, W.R, W.S, W.P), W.Phi, gains)
    R = W.R / 3.0
    H, Gx, Gu = qp_matrices(W.qp, W.Q, R, W.S, terminal_weight(A, B, C, W.Q, R))
    assert not robustly_stable(A, B, C, H, Gx, Gu, W.Phi, gains)


def test_condensed_qp_is_the_shared_cost() -> None:
    """½zᵀHz + (G_x δx0 + G_u δu₋₁)ᵀz + const equals the horizon cost of a random plan."""
    W = design_mpc(plants.make_case("mimo"), MPCConfig(horizon=5, rate_weight=0.3))
    A, B = W.model.A, W.model.B
    H, Gx, Gu = qp_matrices(condensed_qp(A, B, W.model.C, 5), W.Q, W.R, W.S, W.P)
    rng = np.random.default_rng(0)
    dx0, dup = rng.normal(size=2), rng.normal(size=2)

    def cost(z):
        X, x = [dx0], dx0
        U = [z[2 * k:2 * k + 2] for k in range(5)]
        for k in range(5):
            x = A @ x + B @ U[k]
            X.append(x)
        import casadi as ca
        return float(W.cost([ca.DM(v) for v in X], [ca.DM(v) for v in U], ca.DM.zeros(2), ca.DM.zeros(2), ca.DM(dup)))

    c0 = cost(np.zeros(10))
    for _ in range(3):
        z = rng.normal(size=10)
        assert np.isclose(cost(z) - c0, 0.5 * z @ H @ z + (Gx @ dx0 + Gu @ dup) @ z, rtol=1e-9)


def test_plant_filter_is_the_open_loop_model_error() -> None:
    """With Φ = A the filter state D is x − x_model (the model run open loop): DMC's d̂."""
    plant = plants.make_plant("distillation")
    lm = plant.linearize(np.zeros(2), np.zeros(2))
    x_true = np.zeros(2)
    x_model = np.zeros(2)
    true = plant.scaled_gain(1.7)
    est = DisturbanceEstimator(lambda x, u, d, dn: lm.A @ x + lm.B @ u, lm.A)
    rng = np.random.default_rng(1)
    for _ in range(30):
        est.update(x_true, np.zeros(0))
        assert np.allclose(est.D, x_true - x_model)
        u = rng.uniform(0, 50, 2)
        est.record(u)
        x_true, x_model = true.step(x_true, u), plant.step(x_model, u)


def test_nonlinear_target_is_a_steady_state_of_the_plant() -> None:
    case = plants.make_case("hvac")
    plant = case.plant
    W = design_mpc(case, MPCConfig())
    target = SteadyStateTarget.nonlinear(plant, W.model)
    for r, d in ((30.0, plant.d_nominal), (35.0, plant.d_max), (32.0, plant.d_min)):
        x_s, u_s, ok = target.solve(np.array([r]), np.asarray(d), np.zeros(2))
        assert ok
        assert np.allclose(plant.steady_state(u_s, d), x_s, atol=1e-6)
        assert abs(x_s[1] - r) < 1e-6
    # unreachable: clipped to the bound, reported
    x_s, u_s, ok = target.solve(np.array([80.0]), plant.d_nominal, np.zeros(2))
    assert not ok and plant.u_min[0] <= u_s[0] <= plant.u_max[0]


@pytest.mark.parametrize("case_name", ["siso", "mimo"])
def test_gain_error_with_saturation_on_tuning_steps(case_name: str) -> None:
    """Robustness with input saturation, on steps that are not the evaluation scenario: the loop
    stays stable and offset-free for input-gain factors 0.5 and 2 (what the linear rule of
    design_mpc promises up to gain_margin = 3)."""
    import dataclasses
    from plants.cases import PlantChange, segments_from
    base = plants.make_case(case_name)
    sps = [[5.0], [3.0]] if case_name == "siso" else [[2.0, 1.8], [1.0, 1.2]]
    segs = segments_from(sps, 150 if case_name == "siso" else 300)
    for k in (0.5, 2.0):
        case = dataclasses.replace(base, segments=segs, d=np.zeros((segs[-1].stop + 1, 0)),
                                   events=(PlantChange(0, k),))
        ctl = make_controller("lmpc", case)
        ctl.prepare()
        M = compute_metrics(run_closed_loop(case, ctl))
        assert M["offset_over_eps"] <= 1.0 and M["unsettled_steps"] == 0, (k, M)


def test_unreachable_target_is_the_closest_reachable_steady_state() -> None:
    """On the ill-conditioned column the target for an unreachable setpoint minimises the
    weighted output error over the input box — far better than clipping u_s."""
    case = plants.make_case("mimo")
    plant = case.plant
    W = design_mpc(case, MPCConfig())
    target = SteadyStateTarget.linear(W.model, W.u_min, W.u_max, W.Q)
    r = np.array([4.0, 1.0])                       # K⁻¹r lies far outside [0, 50]²
    x_s, u_s, ok = target.solve(r, np.zeros(0), np.zeros(2))
    assert not ok and np.all(u_s >= plant.u_min) and np.all(u_s <= plant.u_max)
    assert np.allclose(plant.step(x_s, u_s), x_s)  # a steady state
    clipped = np.clip(plant.steady_input(r), plant.u_min, plant.u_max)
    err = lambda y: float((y - r) @ W.Q @ (y - r))
    assert err(x_s) < err(plant.K @ clipped)
