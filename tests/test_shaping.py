"""The offset-free DRL laws (controllers/shaping.py, controllers/pid/schedule.py): the error
integral and its anti-windup, the PID gain schedule and its verified range, one law in training
and deployment, and the options that select them."""
from __future__ import annotations

import numpy as np
import pytest

from bench.runner import run_closed_loop
from controllers import make_controller
from controllers.base import Measurement
from controllers.sb3 import SB3Config
from controllers.sb3.train import make_train_env
from controllers.shaping import IntegralObservation, PIDGains, ShapedEnv
from plants import make_case


def _m(t: int, y: float, r: float) -> Measurement:
    return Measurement(t, np.array([y]), np.array([r]), np.zeros(0), np.array([y]))


def test_the_integral_sums_the_scaled_error_and_holds_while_an_input_is_at_a_bound():
    case = make_case("siso", seed=0)
    law = IntegralObservation(case, 20.0)
    span = float(case.plant.y_max[0] - case.plant.y_min[0])
    z0 = law.extra(_m(0, 3.0, 4.0))
    assert np.array_equal(z0, np.zeros(2))                         # nothing integrated before the first step
    law.input(_m(0, 3.0, 4.0), np.array([0.2]))
    z1 = law.extra(_m(1, 3.5, 4.0))
    assert z1[0] == pytest.approx(1.0 / (span * 20.0)) and z1[1] == 0.0      # e[0] = 1; no Δu yet
    law.input(_m(1, 3.5, 4.0), np.array([1.0]))                   # at the upper bound: hold
    z2 = law.extra(_m(2, 3.8, 4.0))
    assert z2[0] == pytest.approx(z1[0]) and z2[1] == pytest.approx(0.8)       # Δu = 1 − 0.2
    law.input(_m(2, 3.8, 4.0), np.array([0.5]))
    z3 = law.extra(_m(3, 3.9, 4.0))
    assert z3[0] == pytest.approx(z1[0] + 0.2 / (span * 20.0))
    for t in range(10_000):                                        # clipped to ±1
        law.input(_m(t, 0.0, 12.0), np.array([0.0]))
        z = law.extra(_m(t, 0.0, 12.0))
    assert z[0] == 1.0
    law.reset()
    assert np.array_equal(law.extra(_m(0, 1.0, 2.0)), np.zeros(2))
    with pytest.raises(ValueError, match="at least 1 sample"):
        IntegralObservation(case, 0.5)


class _Constant:
    def __init__(self, value: np.ndarray, n_in: int) -> None:
        self.value, self.n_in = np.asarray(value, dtype=float), n_in

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        assert obs.shape == (self.n_in,)
        return self.value


@pytest.mark.parametrize("case_name", ["siso", "mimo"])
def test_unit_multipliers_are_the_tuned_pid_exactly(case_name):
    case = make_case(case_name, seed=0)
    ctrl = make_controller("td3_pid_gains", case, profile="quick")
    nu = case.plant.nu
    ctrl.policy = _Constant(np.zeros(2 * nu), 2 * case.plant.ny + (case.plant.nd if ctrl.include_d else 0))
    a, b = run_closed_loop(case, ctrl, seed=0), run_closed_loop(case, make_controller("pid", case), seed=0)
    assert np.array_equal(a.u, b.u) and np.array_equal(a.y, b.y)


def test_the_gain_schedule_scales_kp_and_ki_within_a_verified_range():
    case = make_case("siso", seed=0)
    law = PIDGains(case, 2.0)
    s = law.schedule
    rng = s.checked
    assert rng["worst_ms"] <= rng["ms_max"] and rng["worst_spectral_radius"] < 1.0
    assert 1.0 < s.factor_up <= 2.0 and 1.0 < s.factor_down <= 2.0
    loop = s.loops[0]
    kp0, bi0, bd0 = loop.kp, loop.bi, loop.bd
    s.set(np.array([1.0, -1.0]))                                   # K × f_up, K/T_i × f_up / f_down
    assert loop.kp == pytest.approx(kp0 * s.factor_up)
    assert loop.bi == pytest.approx(bi0 * s.factor_up / s.factor_down)
    assert loop.bd == pytest.approx(bd0 * s.factor_up)
    s.set(np.array([5.0, 0.0]))                                    # clipped to the range
    assert loop.kp == pytest.approx(kp0 * s.factor_up)
    s.restore()
    assert (loop.kp, loop.bi, loop.bd) == (kp0, bi0, bd0)
    with pytest.raises(ValueError, match="max_factor"):
        law.pid.gain_schedule(1.0)


@pytest.mark.parametrize("name,n_extra,n_act", [("td3_integral", 2, 1), ("td3_pid_gains", 0, 2)])
def test_training_and_deployment_share_the_law(name, n_extra, n_act):
    """The wrapper any SB3 algorithm trains on and the deployed controller give the same inputs
    for the same policy on the same episode."""
    case = make_case("siso", seed=0)
    ctrl = make_controller(name, case, profile="quick")
    env = make_train_env(case, ctrl.config)
    assert isinstance(env, ShapedEnv)
    assert env.observation_space.shape == (2 + n_extra,) and env.action_space.shape == (n_act,)
    policy = lambda obs: np.tanh(np.arange(1, n_act + 1) * (obs[1] - obs[0]) + (obs[2:3].sum() if n_extra else 0.0))
    ctrl.policy = policy
    ctrl.reset()
    obs, info = env.reset(seed=3)
    for _ in range(60):
        m = Measurement(info["t"], obs[:1].astype(float), obs[1:2].astype(float), info["d"], info["x"])
        u_deployed = ctrl.act(m)
        obs2, _, term, trunc, info2 = env.step(policy(obs))
        assert np.allclose(info2["u_raw"], u_deployed, rtol=0, atol=1e-5)   # float32 observations in training
        if term or trunc:
            break
        obs, info = obs2, info2


def test_options_are_exclusive_checked_and_keyed():
    with pytest.raises(ValueError, match="at most one"):
        SB3Config(residual=0.1, integral=20)
    with pytest.raises(ValueError, match="integral must be"):
        SB3Config(integral=0.0)
    with pytest.raises(ValueError, match="pid_gains must be"):
        SB3Config(pid_gains=1.0)
    with pytest.raises(ValueError, match="randomize_gain"):
        SB3Config(randomize_gain=1.5)
    plain = SB3Config(algo="TD3")
    env = {"reward": "linear"}
    # the options added later are keyed only when set: models trained before them keep their keys
    assert plain.training_key("siso", 10, env) == SB3Config(algo="TD3", integral=None).training_key("siso", 10, env)
    keys = {SB3Config(algo="TD3", **o).training_key("siso", 10, env)
            for o in ({}, {"integral": 20}, {"pid_gains": 2.0}, {"randomize_gain": 0.1}, {"randomize_time": 0.1})}
    assert len(keys) == 5


def test_peek_is_the_next_extra():
    case = make_case("siso", seed=0)
    law = IntegralObservation(case, 10.0)
    law.extra(_m(0, 3.0, 4.0))
    law.input(None, np.array([0.3]))
    ahead = law.peek()
    assert np.array_equal(ahead, law.extra(_m(1, 3.2, 4.0)))


def test_ddpg_integral_acts_on_the_state_it_was_trained_on():
    """The deployed DDPG with the error integral sees the state the training loop builds."""
    from controllers.ddpg.train import _States, _make_env, make_law
    from controllers.shaping import measurement
    case = make_case("siso", seed=0)
    ctl = make_controller("ddpg_integral", case, profile="quick")
    ctl.prepare()
    sc, agent = ctl.scaling, ctl.agent
    assert sc.ns == 2 + 2 and sc.n_extra == 2
    env = _make_env(case, ctl.config, ctl.reward_name)
    env.hold_steps = 10 ** 9
    states = _States(sc, make_law(case, ctl.config))
    obs, info = env.reset(seed=1)
    s = states.reset(obs, info)
    ctl.reset()
    moved = 0.0
    for _ in range(40):
        u = ctl.act(measurement(obs, info, 1))
        assert np.allclose(u, sc.to_phys(agent.policy_z(s)), rtol=0, atol=1e-3)
        obs, _, term, trunc, info = env.step(u)
        s = states.next(obs, info, info["u_applied"])
        moved = max(moved, abs(float(s[2])))
    assert moved > 0.0                               # the integral entry moved
