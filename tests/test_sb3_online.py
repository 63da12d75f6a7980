"""Online SB3 on plant_change (controllers/sb3/online.py): SB3's own learn loop runs through the
bench's closed loop, deterministically, learning every sample, and a run can be cut short."""
from __future__ import annotations

import numpy as np
import pytest

from controllers import make_controller
from controllers.base import Measurement
from plants import make_case


def _drive(ctl, case, steps: int) -> np.ndarray:
    """The first ``steps`` samples of the plant_change closed loop, by hand."""
    plant = case.plant
    x = np.array(case.x0, dtype=float)
    us = []
    ctl.reset()
    m = Measurement(0, plant.output(x), case.setpoints[0], case.d[0], x)
    for t in range(steps):
        u = ctl.act(m)
        _, u_applied, _ = plant.check_action(u)
        x = plant.step(x, u_applied, case.d[t], case.d[t + 1])
        m = Measurement(t + 1, plant.output(x), case.setpoints[t + 1], case.d[t + 1], x)
        ctl.observe(m, u_applied)
        us.append(u_applied)
    return np.array(us)


def test_online_td3_learns_every_sample_and_repeats_itself():
    case = make_case("plant_change", seed=0)
    ctl = make_controller("td3_online", case, profile="quick")
    assert ctl.learns_online
    ctl.prepare()
    a = _drive(ctl, case, 40)
    assert ctl.stats()["online_updates"] == 40          # one gradient step per sample (SB3's TD3 default)
    b = _drive(ctl, case, 25)                            # a new run starts from the offline model again
    assert np.array_equal(a[:25], b)
    frozen = make_controller("td3", case, profile="quick")
    frozen.prepare()
    assert not frozen.learns_online
    assert not np.array_equal(a, _drive(frozen, case, 40))   # SB3's action noise and learning act
    ctl._online.close()
    assert ctl._online._thread is None


def test_online_needs_plant_changes_and_an_off_policy_agent():
    with pytest.raises(ValueError, match="has none"):
        make_controller("td3_online", make_case("siso", seed=0), profile="quick")
    from controllers.sb3 import SB3Config
    with pytest.raises(ValueError, match="on-policy"):
        SB3Config(algo="PPO", online=True)


def test_the_state_observation_option():
    """observe_state appends the plant's states, in training and in deployment, and keys the model."""
    from controllers.sb3 import SB3Config
    from controllers.sb3.train import make_train_env
    case = make_case("mimo", seed=0)
    cfg = SB3Config(algo="TD3", profile="quick", observe_state=True)
    env = make_train_env(case, cfg)
    obs, info = env.reset(seed=2)
    assert obs.shape == (4 + case.plant.nx,) and np.allclose(obs[4:], info["x"], rtol=1e-6)
    ctl = make_controller("td3", case, profile="quick", observe_state=True)
    m = Measurement(0, np.ones(2), np.ones(2), np.zeros(0), np.arange(case.plant.nx, dtype=float))
    assert np.array_equal(ctl.observation(m)[4:], np.arange(case.plant.nx, dtype=np.float32))
    plain = SB3Config(algo="TD3", profile="quick")
    from controllers.sb3.train import env_settings
    assert "include_state" not in env_settings(make_train_env(case, plain))
    assert env_settings(env)["include_state"] is True
