"""The ``pid`` controller (issue 3, SPEC §3): closed loop on every case, anti-windup and filter of the
law, RGA pairing, SIMC rules, input validation, reproducible tuning that never sees the evaluation
scenario."""
from __future__ import annotations

import json
import math

import control
import numpy as np
import pytest

import plants
from bench.metrics import compute_metrics
from bench.runner import run_closed_loop
from controllers import make_controller
from controllers.base import Measurement
from controllers.pid import LoopGains, PIDConfig, PIDController, PIDLoop, tune_pid
from controllers.pid import controller as pid_controller
from controllers.pid.tuning import (OMEGA_DT, choose_pairing, loop_analysis, loop_transfer_function, plant_frequency_response,
                                    rga, simc_gains, simc_model, tuning_episodes)

CASES = ["siso", "mimo", "hvac", "plant_change"]


@pytest.fixture(scope="module", params=CASES)
def run(request):
    """Tune once per case (prepare) and run the evaluation."""
    case = plants.make_case(request.param)
    ctrl = make_controller("pid", case)
    ctrl.prepare()
    traj = run_closed_loop(case, ctrl)
    return case, ctrl, traj, compute_metrics(traj)


# --- closed loop on the evaluation scenario -------------------------------------------------------

def test_closed_loop_tracks_within_band_and_bounds(run, record_property):
    case, ctrl, traj, m = run
    for k in ("iae", "iae_norm", "offset", "offset_over_eps", "settling_time", "overshoot", "act_us_median"):
        record_property(k, m[k])
    assert np.all(np.isfinite(traj.y)) and np.all(np.isfinite(traj.u_raw))
    # offset <= eps on every setpoint segment (all evaluation setpoints are feasible)
    assert m["offset_over_eps"] <= 1.0, m
    # the raw PID output is bounded, so nothing is clipped by the bench
    assert m["bound_violations"] == 0
    assert np.all(traj.u >= traj.u_min) and np.all(traj.u <= traj.u_max)
    # stable: the designed linear loop is stable and every segment ends inside the band
    assert ctrl.tuned.rho < 1.0
    e_end = np.abs(traj.y[[stop - 1 for _, stop in traj.segments]] - traj.y_sp[[stop - 1 for _, stop in traj.segments]])
    assert np.all(e_end <= traj.eps)


def test_plant_change_recovers_after_the_gain_doubles(run, record_property):
    case, ctrl, traj, m = run
    if case.name != "plant_change":
        pytest.skip("plant_change only")
    record_property("t_recover", m["t_recover"])
    assert math.isfinite(m["t_learn"]) and math.isfinite(m["t_recover"])
    assert m["t_recover"] < 100.0  # seconds after the change at t = 3000 s
    # and the doubled-gain loop is stable by design (gain margin from Ms <= 1.7)
    lm2 = case.plant.scaled_gain(2.0).linearize(np.zeros(1), np.zeros(1))
    rho2, _ = loop_analysis([lm2], ctrl._law.loops, ctrl.tuned.pairing)
    assert rho2 < 1.0


def test_describe_and_prepare_record_the_gains(run):
    case, ctrl, traj, m = run
    desc = ctrl.describe()
    json.dumps(desc)
    assert desc["controller"] == "pid" and desc["case"] == case.name
    assert len(desc["gains"]) == case.plant.nu
    for loop, g in zip(desc["gains"], ctrl.tuned.loops):
        assert loop["kp"] == g.kp and loop["ti"] == g.ti and loop["td"] == g.td
    assert ctrl.tuned.ms <= ctrl.config.ms_max + 1e-3
    assert ctrl.tuned.tuning_s < 30.0


# --- tuning: reproducible, never from the evaluation scenario ----------------------------------------

class TrainingOnlyCase:
    """A view of a case that exposes only what tuning may read; the evaluation scenario raises."""

    def __init__(self, case):
        self._case = case
        self.name, self.plant, self.eps, self.episode_steps = case.name, case.plant, case.eps, case.episode_steps
        self.dt = case.dt

    def sample_training_episode(self, rng, steps=None):
        return self._case.sample_training_episode(rng, steps)

    def __getattr__(self, item):
        raise AssertionError(f"tuning read the evaluation scenario attribute {item!r}")


def test_tuning_is_reproducible_and_never_reads_the_evaluation_scenario(run):
    case, ctrl, traj, m = run
    again = tune_pid(TrainingOnlyCase(case), ctrl.config)
    assert again.loops == ctrl.tuned.loops
    assert again.pairing == ctrl.tuned.pairing


def test_tuning_scenario_differs_from_the_evaluation_scenario(run):
    """Training-sampler draws: random initial states (never the evaluation start), setpoint
    sequence not the evaluation schedule, own disturbance walks.  (Single setpoints may coincide
    with evaluation ones — siso draws from the grid {0, 0.5, …, 10} — the scenario does not.)"""
    case, ctrl, traj, m = run
    episodes = tuning_episodes(case, ctrl.config)
    assert all(not np.allclose(ep.x0, case.x0) for ep in episodes)
    eval_schedule = [s.setpoint.tolist() for s in case.segments]
    tune_schedule = [ep.setpoint.tolist() for ep in episodes]
    assert tune_schedule != eval_schedule[:len(tune_schedule)]
    if case.plant.nd:
        assert all(not np.allclose(ep.d[:10], case.d[:10]) for ep in episodes)
    assert ctrl.tuned.scenario["setpoints"] == tune_schedule


def test_other_tuning_seed_gives_other_scenario():
    case = plants.make_case("siso")
    a = tuning_episodes(case, PIDConfig())
    b = tuning_episodes(case, PIDConfig(tuning_seed=1))
    assert [ep.setpoint.tolist() for ep in a] != [ep.setpoint.tolist() for ep in b]


# --- design pieces --------------------------------------------------------------------------

def test_rga_pairing_of_the_column_is_diagonal():
    K = plants.make_plant("distillation").K
    lam = rga(K)
    assert lam[0, 0] == pytest.approx(35.1, abs=0.2)
    assert choose_pairing(K) == (0, 1)
    # an anti-diagonal dominant plant pairs off-diagonal
    assert choose_pairing(np.array([[0.1, 1.0], [1.0, 0.2]])) == (1, 0)


def test_simc_start_of_the_paper_machine_by_hand():
    plant = plants.make_plant("paper_machine")
    lm = plant.linearize(np.zeros(1), np.zeros(1))
    mdl = simc_model(lm, 0, 0, second_order=False)
    tau = -1.0 / math.log(0.6)  # 1.958 s
    assert mdl.k == pytest.approx(0.125) and mdl.tau1 == pytest.approx(tau) and mdl.theta == 0.5
    g = simc_gains(mdl, tau_c=mdl.theta)
    assert g.kp == pytest.approx(tau / (0.125 * 1.0)) and g.ti == pytest.approx(min(tau, 4.0)) and g.td == 0.0


def test_simc_on_the_heating_coil_gives_a_pi():
    """The coil's faster pole is nearly cancelled by its LHP zero (SIMC rule T2): derivative
    action does not help, so the "auto" rule picks a PI."""
    case = plants.make_case("hvac")
    plant = case.plant
    lm = plant.linearize(plant.steady_state(np.array([217.0])), np.array([217.0]))
    m2 = simc_model(lm, 0, 0, second_order=True)
    assert m2.tau2 <= m2.theta and any("T2" in n for n in m2.notes)


# --- the law ---------------------------------------------------------------------------------

def test_anti_windup_limits_the_integrator_and_recovers_fast():
    loop = PIDLoop(LoopGains(kp=2.0, ti=5.0), 1.0, 0.0, 1.0, filter_n=10.0, setpoint_weight=1.0, tracking_ratio=0.5)
    loop.start(0.0, 0.0)
    for _ in range(200):  # a setpoint the bounded output cannot reach
        assert loop.update(10.0, 0.0) == 1.0
    assert loop.i < 1.0 + 2.0 * 10.0  # tracks the bound instead of winding up to ~400
    # once the error reverses the output leaves the bound at once
    assert loop.update(0.0, 1.0) < 1.0


def test_derivative_acts_on_the_measurement_through_the_filter():
    g = LoopGains(kp=1.0, ti=10.0, td=2.0)
    loop = PIDLoop(g, 1.0, -100.0, 100.0, filter_n=10.0, setpoint_weight=1.0, tracking_ratio=0.5)
    loop.start(0.0, 0.0)
    u_sp = loop.update(1.0, 0.0)  # setpoint step: no derivative kick
    assert u_sp == pytest.approx(1.0)
    loop.start(0.0, 0.0)
    u_y = loop.update(0.0, 1.0)  # measurement step: filtered kick −K·Td/(Tf + h)
    tf = g.td / 10.0
    assert u_y == pytest.approx(-1.0 - g.td / (tf + 1.0))
    d1 = loop.d
    loop.update(0.0, 1.0)
    assert loop.d == pytest.approx(d1 * tf / (tf + 1.0))  # decays with the filter pole


# --- validation and interface -----------------------------------------------------------------

def _measurement(case, y=None, sp=None, d=None):
    x = np.array(case.x0, dtype=float)
    y = case.plant.output(x) if y is None else np.asarray(y, dtype=float)
    sp = case.segments[0].setpoint if sp is None else np.asarray(sp, dtype=float)
    d = case.d[0] if d is None else np.asarray(d, dtype=float)
    return Measurement(0, y, sp, d, x)


@pytest.mark.parametrize("field", ["y", "y_sp", "d"])
def test_nan_measurement_raises(run, field):
    case, ctrl, traj, m = run
    if field == "d" and case.plant.nd == 0:
        pytest.skip("no disturbances")
    ctrl.reset()
    good = _measurement(case)
    bad_value = np.array(getattr(good, field), dtype=float)
    bad_value[0] = np.nan
    bad = good._replace(**{field: bad_value})
    with pytest.raises(ValueError, match="NaN"):
        ctrl.act(bad)  # first call after reset
    ctrl.act(good)
    with pytest.raises(ValueError, match="NaN"):
        ctrl.act(bad)  # fast path
    with pytest.raises(ValueError, match="shape"):
        ctrl.act(good._replace(y=np.zeros(case.plant.ny + 1)))
    u = ctrl.act(good)
    assert u.shape == (case.plant.nu,)


def test_unknown_or_bad_config_raises():
    with pytest.raises(ValueError, match="unknown option"):
        make_controller("pid", "siso", kp=3.0)
    with pytest.raises(ValueError, match="derivative"):
        make_controller("pid", "siso", derivative="sometimes")
    with pytest.raises(ValueError, match="ms_max"):
        make_controller("pid", "siso", ms_max=0.9)
    with pytest.raises(ValueError, match="tuning_episodes"):
        make_controller("pid", "siso", tuning_episodes=0)
    assert PIDController.config_class is PIDConfig and PIDController.name == "pid"


def test_prepare_is_idempotent_and_reset_never_tunes(monkeypatch):
    calls = []
    real = pid_controller.tune_pid
    monkeypatch.setattr(pid_controller, "tune_pid", lambda case, config: calls.append(1) or real(case, config))
    ctrl = make_controller("pid", "siso", tune=False)
    first = ctrl.prepare()
    tuned = ctrl.tuned
    assert ctrl.prepare() is first and ctrl.tuned is tuned and len(calls) == 1
    ctrl.reset()
    ctrl.act(_measurement(ctrl.case))
    ctrl.reset()
    assert len(calls) == 1 and ctrl.prepare() is first


def test_reset_or_act_before_prepare_raise_a_clear_error(monkeypatch):
    monkeypatch.setattr(pid_controller, "tune_pid", lambda *a: pytest.fail("tuned outside prepare()"))
    ctrl = make_controller("pid", "siso")
    with pytest.raises(RuntimeError, match=r"prepare\(\) must run before reset\(\)/act\(\)"):
        ctrl.reset()
    with pytest.raises(RuntimeError, match=r"prepare\(\) must run before"):
        ctrl.act(_measurement(ctrl.case))
    desc = ctrl.describe()  # before prepare: the configuration only
    assert desc["config"]["tuning_seed"] == 12345 and "gains" not in desc


def test_class_attributes():
    assert (PIDController.name, PIDController.deterministic, PIDController.learns_online, PIDController.color) == \
        ("pid", True, False, "tab:blue")
    assert PIDController.label is None


# --- python-control against direct evaluation ---------------------------------------------------

def _design(name):
    """A SIMC-only (untuned) design: prepared controller and its design linearisation."""
    ctrl = make_controller("pid", name, tune=False)
    ctrl.prepare()
    op = ctrl.tuned.operating_point
    plant = ctrl.plant
    lm = plant.linearize(np.asarray(op["x"]), np.asarray(op["u"]), np.asarray(op["d"]) if plant.nd else None)
    return ctrl, lm


@pytest.mark.parametrize("name", ["siso", "mimo", "hvac"])
def test_frequency_response_and_ms_match_direct_evaluation(name):
    """python-control's G(e^{jω·dt}) equals C(zI − A)⁻¹B evaluated point by point, and the Ms of
    loop_analysis equals max_ω σ̄((I + G C)⁻¹) from that direct evaluation and from python-control's
    own closed-loop algebra (S = feedback(I, G·K) as an LTI object, singular_values_response)."""
    ctrl, lm = _design(name)
    loops, pairing = ctrl._law.loops, ctrl.tuned.pairing
    ny, nu, nx = lm.C.shape[0], lm.B.shape[1], lm.A.shape[0]
    z = np.exp(1j * OMEGA_DT)
    direct = np.array([lm.C @ np.linalg.solve(zk * np.eye(nx) - lm.A, lm.B) for zk in z])
    G = plant_frequency_response(lm)
    assert G.shape == (len(z), ny, nu)
    np.testing.assert_allclose(G, direct, rtol=1e-12, atol=0.0)

    ms_direct = 0.0
    for k, zk in enumerate(z):
        Ck = np.zeros((nu, ny), dtype=complex)
        for j, (loop, p) in enumerate(zip(loops, pairing)):
            Ck[j, p] = loop.kp + loop.bi / (zk - 1.0) + loop.bd * (zk - 1.0) / (zk - loop.ad)
        ms_direct = max(ms_direct, np.linalg.svd(np.linalg.inv(np.eye(ny) + direct[k] @ Ck), compute_uv=False)[0])
    _, ms = loop_analysis([lm], loops, pairing)
    assert ms == pytest.approx(ms_direct, rel=1e-12)

    # the decentralised K as an LTI object: diagonal C_j(z), then input j reads output pairing[j]
    perm = np.zeros((nu, ny))
    perm[np.arange(nu), list(pairing)] = 1.0
    K = control.append(*[control.ss(loop_transfer_function(loop)) for loop in loops]) * perm
    S = control.feedback(control.ss([], [], [], np.eye(ny), lm.dt), lm.to_lti() * K)
    sv = control.singular_values_response(S, OMEGA_DT / lm.dt)
    assert float(np.max(sv.magnitude)) == pytest.approx(ms, rel=1e-9)


def test_loop_margins_are_recorded_and_match_the_loop_transfer_function(run):
    case, ctrl, traj, m = run
    margins = ctrl.describe()["design"]["loop_margins"]
    json.dumps(margins)
    assert len(margins) == case.plant.nu
    op = ctrl.tuned.operating_point
    lm = case.plant.linearize(np.asarray(op["x"]), np.asarray(op["u"]), np.asarray(op["d"]) if case.plant.nd else None)
    for j, (mg, loop, p) in enumerate(zip(margins, ctrl._law.loops, ctrl.tuned.pairing)):
        G = lambda zk: (lm.C[p] @ np.linalg.solve(zk * np.eye(lm.A.shape[0]) - lm.A, lm.B[:, j]))  # noqa: E731
        L = lambda zk: G(zk) * loop.linear_feedback(np.asarray(zk))  # noqa: E731
        assert mg["phase_margin_deg"] > 30.0 and mg["gain_margin"] > 2.0  # Ms <= 1.7: GM >= Ms/(Ms − 1) ≈ 2.4
        z_gc = np.exp(1j * mg["w_gain_crossover"] * lm.dt)
        assert abs(L(z_gc)) == pytest.approx(1.0, rel=1e-6)
        assert 180.0 + math.degrees(np.angle(L(z_gc))) == pytest.approx(mg["phase_margin_deg"], abs=1e-6)
        z_pc = np.exp(1j * mg["w_phase_crossover"] * lm.dt)
        assert 1.0 / abs(L(z_pc)) == pytest.approx(mg["gain_margin"], rel=1e-9)


def test_prepare_is_json_serialisable_and_untuned_simc_works():
    case = plants.make_case("siso")
    ctrl = make_controller("pid", case, tune=False)
    rec = ctrl.prepare()
    json.dumps(rec)
    assert rec["tuning_s"] >= 0 and rec["gains"][0]["kp"] > 0 and "SIMC" in rec["method"]
    m = compute_metrics(run_closed_loop(case, ctrl))
    assert m["offset_over_eps"] <= 1.0
