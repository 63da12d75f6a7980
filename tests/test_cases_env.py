"""Cases (SPEC §2) and the gymnasium environments."""
from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from plants import ENV_IDS, ProcessControlEnv, make_case


def test_evaluation_scenarios_are_as_specified():
    siso = make_case("siso")
    assert siso.n_steps == 400 and siso.x0.tolist() == [0.0]
    assert [s.setpoint.tolist() for s in siso.segments] == [[2.0], [6.0], [4.0], [8.0]]
    assert siso.eps.tolist() == [0.1]
    mimo = make_case("mimo")
    assert mimo.n_steps == 600 and mimo.plant.time_unit == "min"
    assert [s.setpoint.tolist() for s in mimo.segments] == [[1, 1], [3, 2.5], [2, 2]]
    hvac = make_case("hvac")
    assert [s.setpoint.tolist() for s in hvac.segments] == [[30.0], [35.0], [32.0]]
    assert hvac.reward == "polar"
    u_ss = np.array([200.0])
    np.testing.assert_allclose(hvac.plant.step(hvac.x0, u_ss, hvac.plant.d_nominal), hvac.x0, atol=1e-9)
    pc = make_case("plant_change")
    assert pc.n_steps == 6000 and pc.events[0].t == 3000
    assert pc.plant_at(2999).params["gain"] == 0.05 and pc.plant_at(3000).params["gain"] == pytest.approx(0.10)
    assert pc.plant.params["gain"] == 0.05  # nominal plant unchanged


def test_plant_change_with_parameter_changes():
    """``PlantChange.params`` (a pole change) next to ``gain_factor``; the gain-only form is unchanged."""
    import dataclasses

    from plants import PlantChange
    pc = make_case("plant_change")
    assert PlantChange(3000, 2.0) == pc.events[0] and pc.events[0].params is None
    assert pc.describe()["events"] == [(3000, 2.0)]
    case = dataclasses.replace(pc, events=(PlantChange(1000, params={"pole": 0.7}),
                                           PlantChange(2000, gain_factor=0.5, params={"pole": 0.5})))
    assert case.plant_at(999).params == {"gain": 0.05, "pole": 0.6}
    assert case.plant_at(1000).params == {"gain": 0.05, "pole": 0.7}
    assert case.plant_at(2000).params == {"gain": 0.025, "pole": 0.5}
    by_step = case.plants_by_step()
    assert [t for t, _ in by_step] == [0, 1000, 2000]
    assert [p.params for _, p in by_step] == [case.plant_at(t).params for t, _ in by_step]
    assert case.describe()["events"] == [(1000, 1.0, {"pole": 0.7}), (2000, 0.5, {"pole": 0.5})]
    with pytest.raises(ValueError, match="pole"):
        PlantChange(0, params={"pole": 1.2}).apply(pc.plant)


@pytest.mark.parametrize("name", ["siso", "mimo", "hvac", "plant_change"])
def test_every_evaluation_setpoint_is_reachable_at_steady_state(name):
    case = make_case(name)
    plant = case.plant
    for seg in case.segments:
        if plant.name == "distillation":
            assert plant.is_feasible(seg.setpoint)
        elif plant.name == "paper_machine":
            u = seg.setpoint / case.plant_at(case.n_steps - 1).dc_gain
            assert plant.u_min <= u <= plant.u_max
        else:  # heating coil: bracketed by the valve range for every disturbance along the run
            for d in case.d[seg.start:seg.stop:20]:
                lo = plant.steady_state(plant.u_min, d)[1]
                hi = plant.steady_state(np.array([650.0]), d)[1]
                assert lo < seg.setpoint[0] < hi


def test_training_sampler_draws_from_the_case_ranges():
    rng = np.random.default_rng(0)
    siso, mimo, hvac = make_case("siso"), make_case("mimo"), make_case("hvac")
    sps = [siso.sample_training_episode(rng).setpoint[0] for _ in range(300)]
    assert set(sps) <= {k * 0.5 for k in range(21)} and len(set(sps)) > 15
    for _ in range(300):
        ep = mimo.sample_training_episode(rng)
        assert mimo.plant.is_feasible(ep.setpoint) and abs(ep.setpoint[0] - ep.setpoint[1]) <= 0.5
        assert np.all(ep.setpoint >= 0) and np.all(ep.setpoint <= 5)
    for _ in range(20):
        ep = hvac.sample_training_episode(rng)
        assert 30.0 <= ep.setpoint[0] <= 35.0 and ep.d.shape == (201, 3)
        assert np.all(ep.d >= hvac.plant.d_min) and np.all(ep.d <= hvac.plant.d_max)
    # a training episode is never the evaluation walk
    assert not np.array_equal(hvac.sample_training_episode(rng).d[:50], hvac.d[:50])


def test_unknown_case_and_bad_seed_raise():
    with pytest.raises(ValueError, match=r"unknown case 'cstr'.*allowed.*'mimo'"):
        make_case("cstr")
    with pytest.raises(ValueError, match="seed"):
        make_case("siso", seed=-1)


@pytest.mark.parametrize("env_id", sorted(ENV_IDS.values()))
def test_check_env_passes_on_every_id(env_id):
    env = gym.make(env_id)
    check_env(env.unwrapped, skip_render_check=True)
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)


def test_check_env_passes_in_eval_mode_and_with_disturbances():
    check_env(ProcessControlEnv("hvac", mode="eval", include_disturbances=True), skip_render_check=True)
    env = ProcessControlEnv("hvac", include_disturbances=True)
    obs, _ = env.reset(seed=1)
    assert obs.shape == (5,)


def test_heating_coil_defaults_are_the_projects_ddpg_settings_and_the_papers_stay_available():
    env = ProcessControlEnv("hvac")      # eq. 17 and the measured disturbances in the state
    assert env.reward_name == "linear" and env.include_d and env.observation_space.shape == (5,)
    assert gym.make("ProcessControl/HeatingCoil-v0").observation_space.shape == (5,)
    paper = ProcessControlEnv("hvac", reward="case", include_disturbances=False)   # the paper's eq. 18, ⟨y, y_sp⟩
    assert paper.reward_name == "polar" == make_case("hvac").reward and paper.observation_space.shape == (2,)
    assert ProcessControlEnv("siso", reward="case").reward_name == "linear" and not ProcessControlEnv("siso").include_d


def test_normalized_actions_map_affinely_to_the_bounds():
    env = ProcessControlEnv("mimo", normalize_actions=True)
    assert env.action_space.low.tolist() == [-1, -1] and env.action_space.high.tolist() == [1, 1]
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([-1.0, 0.5], dtype=np.float32))
    assert info["u_applied"].tolist() == [0.0, 37.5] and not info["clipped"]
    _, _, _, _, info = env.step(np.array([2.0, 0.0], dtype=np.float32))
    assert info["clipped"] and info["u_raw"].tolist() == [75.0, 25.0] and info["u_applied"].tolist() == [50.0, 25.0]
    _, _, _, _, huge = env.step(np.array([1e308, 0.0]))     # finite: clipped like 2.0 (and 1e300), not refused
    assert huge["clipped"] and huge["u_applied"].tolist() == [50.0, 25.0]
    for bad in (np.array([np.nan, 0.0]), np.array([np.inf, 0.0]), np.array([0.0]), "a", None):
        with pytest.raises(ValueError):
            env.step(bad)
    coil = ProcessControlEnv("hvac", normalize_actions=True)
    coil.reset(seed=0)
    assert coil.step(np.array([-1.0], dtype=np.float32))[4]["u_applied"].tolist() == [150.0]


def test_plant_change_trains_on_the_siso_episodes():
    a, b = gym.make("ProcessControl/PaperMachineChange-v0"), gym.make("ProcessControl/PaperMachine-v0")
    oa, _ = a.reset(seed=5)
    ob, _ = b.reset(seed=5)
    for t in range(300):
        u = np.array([10.0 + t % 40], dtype=np.float32)
        ra, rb = a.step(u), b.step(u)
        assert np.array_equal(ra[0], rb[0]) and ra[1:4] == rb[1:4]
        if ra[2] or ra[3]:
            assert np.array_equal(a.reset()[0], b.reset()[0])


def test_render_rgb_array_and_bad_env_options():
    env = ProcessControlEnv("mimo", render_mode="rgb_array")
    env.reset(seed=0)
    img = env.render()
    assert img.shape == (32, 128, 3) and img.dtype == np.uint8 and img.any()
    assert ProcessControlEnv("siso").render() is None
    for kwargs in (dict(render_mode="human"), dict(time_limit="outer"), dict(normalize_actions="yes"),
                   dict(max_steps=0), dict(hold_steps=1.5), dict(c="x"), dict(include_disturbances=1)):
        with pytest.raises(ValueError):
            ProcessControlEnv("siso", **kwargs)


def test_registered_ids_leave_the_episode_limit_to_the_time_limit_wrapper():
    spec = gym.spec("ProcessControl/Distillation-v0")
    assert spec.max_episode_steps == 200 and spec.kwargs["time_limit"] == "wrapper"
    env = gym.make("ProcessControl/Distillation-v0", max_episode_steps=260)
    assert env.unwrapped.max_steps is None
    assert gym.make("ProcessControl/Distillation-v0", max_steps=3).unwrapped.max_steps == 3   # explicit: inside
    # eval mode through gymnasium.make: -1 lets the scenario's own end truncate
    ev = gym.make("ProcessControl/PaperMachine-v0", mode="eval", max_episode_steps=-1)
    ev.reset(seed=0)
    n = 0
    while not any(ev.step(np.array([16.0], dtype=np.float32))[2:4]):
        n += 1
    assert n + 1 == make_case("siso").n_steps


def test_env_rewards_eq17_and_eq18():
    env = ProcessControlEnv("siso", c=5.0)
    env.reset(seed=0)
    env._x = np.array([3.0])
    env._sp = np.full((env.max_steps, 1), 2.0)
    # u = 16 from y = 3 -> y' = 0.6*3 + 0.8 = 2.6, |e| = 0.6
    _, r, *_ = env.step(np.array([16.0], dtype=np.float32))
    assert r == pytest.approx(-0.6)
    env._x = np.array([2.0])
    _, r, *_ = env.step(np.array([16.0], dtype=np.float32))  # y' = 2.0 -> within band -> c
    assert r == 5.0
    polar = ProcessControlEnv("siso", reward="polar")
    polar.reset(seed=0)
    polar._x = np.array([5.0])
    polar._sp = np.full((polar.max_steps, 1), 2.0)
    _, r, *_ = polar.step(np.array([0.0], dtype=np.float32))  # y' = 3: closer -> 0
    assert r == 0.0
    _, r, *_ = polar.step(np.array([100.0], dtype=np.float32))  # y' = 6.8: farther -> -1
    assert r == -1.0


def test_env_terminates_after_five_steps_in_band_and_truncates_at_200():
    env = ProcessControlEnv("siso")
    env.reset(seed=0)
    env._x = np.array([2.0])
    env._sp = np.full((env.max_steps, 1), 2.0)
    flags = [env.step(np.array([16.0], dtype=np.float32))[2] for _ in range(5)]
    assert flags == [False, False, False, False, True]
    env.reset(seed=0)
    n, done = 0, False
    while not done:
        _, _, term, trunc, _ = env.step(np.array([0.0], dtype=np.float32))
        n += 1
        done = term or trunc
    assert n == 200 and trunc


def test_env_action_validation_and_clipping_reported_in_info():
    env = ProcessControlEnv("mimo")
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([80.0, 10.0], dtype=np.float32))
    assert info["clipped"] and info["u_applied"].tolist() == [50.0, 10.0] and info["u_raw"][0] == 80.0
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.nan, 1.0]))
    with pytest.raises(ValueError, match="shape"):
        env.step(np.array([1.0]))
    with pytest.raises(ValueError, match="reward='quadratic'.*allowed"):
        ProcessControlEnv("siso", reward="quadratic")
    with pytest.raises(ValueError, match="mode"):
        ProcessControlEnv("siso", mode="test")
    with pytest.raises(ValueError, match="disturbances"):
        ProcessControlEnv("siso", include_disturbances=True)


def test_eval_mode_applies_the_plant_change():
    env = ProcessControlEnv("plant_change", mode="eval")
    env.reset(seed=0)
    y = None
    for t in range(6000):
        obs, _, term, trunc, _ = env.step(np.array([16.0], dtype=np.float32))
        if t == 2998:
            y = obs[0]
    assert y == pytest.approx(2.0, abs=1e-6)   # before the change: 16 * 0.125
    assert obs[0] == pytest.approx(4.0, abs=1e-6) and trunc and not term  # after: gain doubled
