"""Residual RL on the tuned PID (controllers/shaping.py): with a zero correction it is the
PID exactly, in training and in deployment; the correction is bounded; bad options are refused."""
from __future__ import annotations

import numpy as np
import pytest

from bench.runner import run_closed_loop
from controllers import make_controller
from controllers.sb3 import SB3Config
from controllers.shaping import ResidualPID, ShapedEnv
from controllers.sb3.train import make_train_env
from plants import make_case
from plants.env import ProcessControlEnv


class _Constant:
    """A stand-in deterministic policy: always the same action."""

    def __init__(self, value: float, n_in: int, nu: int) -> None:
        self.value, self.n_in, self.nu = value, n_in, nu

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        assert obs.shape == (self.n_in,)
        return np.full(self.nu, self.value)


def _deployed(case_name: str, value: float):
    case = make_case(case_name, seed=0)
    ctrl = make_controller("td3_residual", case, profile="quick")
    n_in = 2 * case.plant.ny + (case.plant.nd if ctrl.include_d else 0) + case.plant.nu
    ctrl.policy = _Constant(value, n_in, case.plant.nu)
    return case, ctrl


@pytest.mark.parametrize("case_name", ["siso", "mimo", "hvac"])
def test_a_zero_correction_is_the_pid_exactly(case_name):
    case, ctrl = _deployed(case_name, 0.0)
    pid = make_controller("pid", case)
    a, b = run_closed_loop(case, ctrl, seed=0), run_closed_loop(case, pid, seed=0)
    assert np.array_equal(a.u, b.u) and np.array_equal(a.y, b.y)


def test_the_correction_is_bounded():
    case, ctrl = _deployed("siso", 1.0)
    pid = make_controller("pid", case)
    pid.prepare()
    ctrl.reset()
    pid.reset()
    from controllers.base import Measurement
    m = Measurement(0, np.array([3.0]), np.array([4.0]), np.zeros(0), np.array([3.0]))
    u_pid = pid.act(m)
    u = ctrl.act(m)
    assert u - u_pid == pytest.approx(0.1 * 50.0)     # residual 0.1 × half the 0…100 span


def test_training_env_observes_the_pid_and_with_zero_actions_follows_it():
    case = make_case("siso", seed=0)
    env = make_train_env(case, SB3Config(algo="TD3", residual=0.1, profile="quick"))
    assert isinstance(env, ShapedEnv)
    assert env.observation_space.shape == (3,) and env.action_space.shape == (1,)
    law = ResidualPID(case, 0.1)
    plain = ProcessControlEnv(case, mode="train")
    obs, info = env.reset(seed=5)
    pobs, pinfo = plain.reset(seed=5)
    assert np.array_equal(obs[:2], pobs)
    from controllers.base import Measurement
    law.reset()
    for _ in range(50):
        m = Measurement(pinfo["t"], pobs[:1].astype(float), pobs[1:2].astype(float), pinfo["d"], pinfo["x"])
        u_pid = law.pid_action(m)
        assert obs[2] == pytest.approx(float(law.normalised(u_pid)[0]), abs=1e-6)
        obs, _, term, trunc, _ = env.step(np.zeros(1, dtype=np.float32))
        pobs, _, pterm, ptrunc, pinfo = plain.step(u_pid)
        assert np.array_equal(obs[:2], pobs) and (term, trunc) == (pterm, ptrunc)
        if term or trunc:
            break


def test_options_are_checked_and_keyed():
    with pytest.raises(ValueError, match="residual must lie in"):
        SB3Config(residual=1.5)
    with pytest.raises(ValueError, match="normalize_actions"):
        SB3Config(residual=0.1, normalize_actions=False)
    case = make_case("siso", seed=0)
    a, b = make_controller("td3_residual", case, profile="quick"), make_controller("td3", case, profile="quick")
    assert a.env_settings["residual"] == 0.1 and "residual" not in b.env_settings
    steps = a.config.steps_for("siso")
    assert a.config.training_key("siso", steps, a.env_settings) != b.config.training_key("siso", steps, b.env_settings)
