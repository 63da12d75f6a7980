"""The Stable-Baselines3 family (controllers/sb3): names, options, the numpy policy against
``model.predict``, determinism, the model cache, SB3's env checker on every environment, and the
README's snippet.  Tiny budgets: a few seconds per training."""
from __future__ import annotations

import json
import re
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import controllers
import plants
from controllers import make_controller
from controllers.base import Measurement
from controllers.registry import REGISTRY, resolve

ROOT = Path(__file__).resolve().parents[1]
QUICK = dict(profile="quick", train_steps=300)


@pytest.fixture(scope="module")
def trained():
    """One quick-trained controller per algorithm (siso; TD3 also on hvac, with disturbances)."""
    out = {}
    for algo in ("TD3", "SAC", "DDPG", "PPO"):
        c = make_controller("sb3", plants.make_case("siso"), algo=algo, **QUICK)
        c.prepare()
        out[algo] = c
    c = make_controller("td3", plants.make_case("hvac"), **QUICK)
    c.prepare()
    out["TD3-hvac"] = c
    c = make_controller("td3", plants.make_case("mimo"), normalize_actions=False, **QUICK)
    c.prepare()
    out["TD3-mimo-physical"] = c
    return out


# --- names, specs, options -------------------------------------------------------------------------

def test_registered_names_and_attributes():
    for name, algo in (("td3", "TD3"), ("sac", "SAC"), ("sb3_ddpg", "DDPG")):
        e = REGISTRY[name]
        assert e.target == "controllers.sb3:SB3Controller" and dict(e.options) == {"algo": algo}
        assert not e.deterministic and not e.learns_online and not e.needs_pretrain_case
        assert make_controller(name, "siso", profile="quick").config.algo == algo
    assert REGISTRY["sb3"].target == "controllers.sb3:SB3Controller" and "algo" in REGISTRY["sb3"].config_fields()
    assert all(REGISTRY[n].suites == ("drl",) for n in ("td3", "sac", "sb3_ddpg")) and REGISTRY["sb3"].suites == ()
    colours = [REGISTRY[n].display_color for n in ("td3", "sac", "sb3_ddpg")]
    taken = {"tab:red", "tab:blue", "tab:green", "tab:purple", "tab:orange", "tab:cyan"}
    assert len(set(colours)) == 3 and not set(colours) & taken
    assert {REGISTRY[n].display_label for n in ("td3", "sac", "sb3_ddpg")} == {"TD3 (SB3)", "SAC (SB3)", "DDPG (SB3)"}


def test_family_spec_resolves_any_box_algorithm():
    try:
        e = resolve("sb3:PPO")
        assert e.name == "sb3_ppo" and dict(e.options) == {"algo": "PPO"} and e.suites == ()
        assert resolve("sb3:ppo") is e and resolve("sb3_ppo") is e
        assert make_controller("sb3:PPO", "siso", profile="quick").config.algo == "PPO"
        REGISTRY.pop("sb3_ppo")
        assert resolve("sb3_ppo").options == {"algo": "PPO"}   # the registered name resolves in a new process too
        assert resolve("sb3:TD3") is REGISTRY["td3"]           # an entry with the same options already exists
        assert resolve("tests.example_controller:PController").name == "p_example"   # module:Class still works
    finally:
        for n in ("sb3_ppo", "p_example"):
            REGISTRY.pop(n, None)


@pytest.mark.parametrize("spec, match", [("sb3:DQN", "DQN has no Box"), ("sb3:NoSuchAlgo", "unknown Stable-Baselines3"),
                                         ("sb3_nosuch", "unknown Stable-Baselines3")])
def test_bad_algorithm_is_one_line(spec, match):
    with pytest.raises(ValueError, match=match) as exc:
        resolve(spec)
    assert len(str(exc.value).splitlines()) == 1 and "controller" in str(exc.value)
    with pytest.raises(ValueError, match=match):
        make_controller("sb3", "siso", algo=spec.split(":")[-1].replace("sb3_", ""))


@pytest.mark.parametrize("spec", ["sb3:DQN", "sb3:NoSuchAlgo"])
def test_bad_algorithm_on_the_cli_exits_2(spec, tmp_path, capsys):
    from bench.cli import main
    rc = main(["run", "--case", "siso", "--controller", spec, "--out", str(tmp_path / "r"), "--quiet"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and "controller" in err


@pytest.mark.parametrize("options, match", [
    (dict(train_steps=0), "train_steps"), (dict(budget_scale=float("nan")), "budget_scale"),
    (dict(budget_scale=0.0), "budget_scale"), (dict(net_arch=[400, "x"]), "net_arch"), (dict(seed=-1), "seed"),
    (dict(algo="PPO", action_noise_sigma=0.1), "off-policy"), (dict(reward="quadratic"), "reward"),
    (dict(include_disturbances=True), "disturbances"), (dict(profile="huge"), "profile"), (dict(kp=1.0), "unknown option"),
])
def test_bad_option_is_one_line_value_error(options, match):
    with pytest.raises(ValueError, match=match) as exc:
        make_controller("sb3", "siso", **options)
    assert len(str(exc.value).splitlines()) == 1


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data(), value=st.one_of(st.floats(allow_nan=True, allow_infinity=True, allow_subnormal=False), st.integers(-10**30, 10**30),
                                       st.booleans(), st.none(), st.text(max_size=4), st.lists(st.integers(-2, 500),
                                                                                              max_size=3)))
def test_fuzz_options_give_a_controller_or_a_value_error(data, value):
    import dataclasses
    fields = [f.name for f in dataclasses.fields(controllers.controller_class("td3").config_class)]
    key = data.draw(st.sampled_from([f for f in fields if f != "cache_dir"] + ["nope"]))
    try:
        make_controller("td3", "siso", **{key: value})
    except ValueError as exc:
        assert str(exc).strip()


def test_budgets_profiles_and_scale():
    cfg = make_controller("td3", "siso").config
    assert cfg.profile == "standard" and cfg.steps_for("siso") == 20_000 and cfg.steps_for("mimo") == 12_000
    assert make_controller("td3", "siso", budget_scale=2.5).config.steps_for("hvac") == 30_000
    assert make_controller("td3", "siso", profile="quick").config.steps_for("siso") == 300
    assert make_controller("sac", "siso").config.noise_sigma is None
    assert make_controller("sb3_ddpg", "siso").config.noise_sigma == 0.1


# --- the numpy policy, determinism, cache ----------------------------------------------------------

@pytest.mark.parametrize("algo", ["TD3", "SAC", "DDPG", "PPO", "TD3-hvac", "TD3-mimo-physical"])
def test_numpy_policy_equals_model_predict(trained, algo):
    c = trained[algo]
    space = c.model.observation_space
    rng = np.random.default_rng(0)
    lo, hi = space.low, space.high
    obs = rng.uniform(lo - 0.2 * (hi - lo), hi + 0.2 * (hi - lo), size=(300, lo.size)).astype(np.float32)
    ours = np.array([c.policy(o) for o in obs])
    theirs, _ = c.model.predict(obs, deterministic=True)
    scale = max(1.0, float(np.max(np.abs(c.model.action_space.high))))   # 1 for the normalised box
    assert np.max(np.abs(ours - theirs)) < 1e-6 * scale
    physical = not c.config.normalize_actions
    assert np.all(ours >= c.model.action_space.low) and np.all(ours <= c.model.action_space.high)
    # act: the same action in physical units, from a Measurement
    p = c.plant
    for o in obs[:20]:
        y, sp, d = o[:p.ny], o[p.ny:2 * p.ny], o[2 * p.ny:]
        u = c.act(Measurement(0, y.astype(float), sp.astype(float), d.astype(float) if p.nd else np.zeros(0),
                              np.zeros(p.nx)))
        a, _ = c.model.predict(o, deterministic=True)
        np.testing.assert_allclose(u, a if physical else (p.u_min + p.u_max) / 2 + (p.u_max - p.u_min) / 2 * a,
                                   atol=1e-4)


def test_record_lists_changes_curve_and_budget(trained):
    rec = trained["TD3"].prepare()
    assert rec["train_steps"] == 300 and rec["train_s"] > 0 and rec["budget_steps"] == 300
    assert rec["changes_from_sb3_defaults"] == {"action_noise": [None, "NormalActionNoise(mean=0, sigma=0.1)"]}
    assert trained["SAC"].prepare()["changes_from_sb3_defaults"] == {"policy_kwargs.net_arch": [[256, 256], [400, 300]]}
    assert trained["PPO"].prepare()["train_steps"] == 2048   # SB3 rounds up to one whole rollout
    assert all(isinstance(e["return"], float) for e in rec["learning_curve"]) and rec["learning_curve"]
    assert rec["env"]["reward"] == "linear" and trained["TD3-hvac"].prepare()["env"]["include_disturbances"] is True
    json.dumps(rec)


def test_hostile_measurements_raise_value_error(trained):
    c = trained["TD3-hvac"]
    good = Measurement(0, np.array([30.0]), np.array([31.0]), c.case.plant.d_nominal.copy(), c.case.x0.copy())
    assert np.all(np.isfinite(c.act(good)))
    for bad in (good._replace(y=np.array([np.nan])), good._replace(d=np.zeros(2)), good._replace(y_sp=np.zeros(2))):
        with pytest.raises(ValueError):
            c.act(bad)


def test_training_is_deterministic_given_seed_and_one_thread():
    obs = np.random.default_rng(1).uniform(0, 10, size=(50, 2)).astype(np.float32)
    runs = []
    for seed in (3, 3, 4):
        c = make_controller("td3", "siso", seed=seed, **QUICK)
        c.prepare()
        runs.append(np.array([c.policy(o) for o in obs]))
    assert np.array_equal(runs[0], runs[1])          # bit-identical
    assert not np.array_equal(runs[0], runs[2])


def test_cache_reuse_and_plant_change_loads_the_siso_model(tmp_path, capsys):
    cache = str(tmp_path / "agents")
    first = make_controller("td3", "siso", cache_dir=cache, **QUICK)
    rec1 = first.prepare()
    assert "loaded_from" not in rec1 and Path(rec1["saved_to"]).is_file()
    second = make_controller("td3", "siso", cache_dir=cache, **QUICK)
    rec2 = second.prepare()
    assert rec2["loaded_from"] == rec1["saved_to"] and rec2["learning_curve"] == rec1["learning_curve"]
    obs = np.array([3.0, 6.0], dtype=np.float32)
    assert np.array_equal(first.policy(obs), second.policy(obs))
    deployed = make_controller("td3", plants.make_case("plant_change"), cache_dir=cache, **QUICK)
    rec3 = deployed.prepare()
    assert rec3["loaded_from"] == rec1["saved_to"] and rec3["deployed"] and rec3["trained_on"] == "siso"
    assert not make_controller("td3", "siso", cache_dir=cache, seed=1, **QUICK).prepare().get("loaded_from")
    # a damaged entry is moved aside and trained again, never fatal
    Path(rec1["saved_to"]).write_bytes(b"not a zip")
    rec4 = make_controller("td3", "siso", cache_dir=cache, **QUICK).prepare()
    assert "loaded_from" not in rec4 and "unusable" in capsys.readouterr().err
    assert list(Path(cache).glob("*.invalid.*"))


# --- environments ----------------------------------------------------------------------------------

@pytest.mark.parametrize("env_id", sorted(plants.ENV_IDS.values()))
@pytest.mark.parametrize("mode", ["train", "eval"])
def test_sb3_check_env_gives_no_warning_with_normalized_actions(env_id, mode):
    from stable_baselines3.common.env_checker import check_env
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = gym.make(env_id, normalize_actions=True, mode=mode)
        check_env(env)
        check_env(env.unwrapped)
    assert env.action_space.low.tolist() == [-1.0] * env.action_space.shape[0]


@pytest.mark.parametrize("env_id", sorted(plants.ENV_IDS.values()))
def test_make_vec_env_without_type_error_or_warning(env_id):
    from stable_baselines3.common.env_util import make_vec_env
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        venv = make_vec_env(env_id, n_envs=1, seed=0, env_kwargs={"normalize_actions": True})
    assert venv.get_attr("render_mode") == ["rgb_array"]    # SB3's request was accepted, no retry
    venv.reset()
    venv.step(np.zeros((1, venv.action_space.shape[0]), dtype=np.float32))


@pytest.mark.parametrize("env_id", sorted(plants.ENV_IDS.values()))
def test_max_episode_steps_in_the_spec_and_from_make(env_id):
    assert gym.spec(env_id).max_episode_steps == 200

    def length(env):
        env.reset(seed=0)
        n = 0
        while True:
            _, _, term, trunc, _ = env.step(env.action_space.low)   # lowest input: never settles at the setpoint
            n += 1
            if term or trunc:
                return n, trunc

    assert length(gym.make(env_id)) == (200, True)
    assert length(gym.make(env_id, max_episode_steps=450)) == (450, True)   # longer than the paper's 200
    assert length(gym.make(env_id, max_episode_steps=30)) == (30, True)
    assert length(plants.ProcessControlEnv(plants.make_case(gym.spec(env_id).kwargs["case"]))) == (200, True)


def test_sb3_trains_through_gym_make_with_episodes_of_200():
    from stable_baselines3 import TD3
    from stable_baselines3.common.monitor import Monitor
    env = Monitor(gym.make("ProcessControl/PaperMachine-v0", normalize_actions=True))
    TD3("MlpPolicy", env, seed=0, learning_starts=10**6, policy_kwargs={"net_arch": [8]}).learn(1000)
    lengths = env.get_episode_lengths()
    assert lengths and max(lengths) == 200


# --- the README's snippet and the architecture ---------------------------------------------------

def test_readme_sb3_snippet_runs_with_a_tiny_budget(capsys):
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    section = text.split("## Using the pieces", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```python\n(.*?)```", section, flags=re.S)
    snippet = next(b for b in blocks if "stable_baselines3" in b)
    lines = [ln for ln in snippet.strip().splitlines() if ln.strip()]
    assert len(lines) <= 15
    assert "total_timesteps=20_000" in snippet
    exec(compile(snippet.replace("total_timesteps=20_000", "total_timesteps=300"), "README.md", "exec"), {})
    assert np.isfinite(float(capsys.readouterr().out.strip().splitlines()[-1]))


def test_sb3_family_imports_no_other_family():
    import importlib.util
    spec = importlib.util.spec_from_file_location("test_architecture", ROOT / "tests" / "test_architecture.py")
    arch = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(arch)
    families = set(arch.FAMILIES) | {"sb3"}
    for mod, deps in arch._imports().items():
        if mod.startswith("controllers.sb3"):
            for dep in deps:
                d = dep.split(".")
                assert not (d[0] == "controllers" and len(d) > 1 and d[1] in families - {"sb3"}), f"{mod} imports {dep}"


def test_from_model_wraps_a_model_trained_in_physical_units_and_refuses_a_mismatch():
    from stable_baselines3 import TD3
    from controllers.sb3 import SB3Controller
    env = gym.make("ProcessControl/PaperMachine-v0")            # actions in m³/h, not [−1, 1]
    model = TD3("MlpPolicy", env, seed=0, learning_starts=50, policy_kwargs={"net_arch": [16]}).learn(120)
    case = plants.make_case("siso")
    ctrl = SB3Controller.from_model(model, case)
    m = Measurement(0, np.array([3.0]), np.array([6.0]), np.zeros(0), np.zeros(1))
    a, _ = model.predict(np.array([3.0, 6.0], dtype=np.float32), deterministic=True)
    np.testing.assert_allclose(ctrl.act(m), a, atol=1e-4)
    assert ctrl.prepare()["from_model"]
    with pytest.raises(ValueError, match="observes"):
        SB3Controller.from_model(model, plants.make_case("mimo"))


def test_the_model_cache_hashes_its_record_and_sets_bad_entries_aside(tmp_path, capsys):
    import json as _json

    import plants
    from controllers.sb3.config import SB3Config
    from controllers.sb3.train import build_model, load_cached, make_train_env, save_cached
    cfg = SB3Config(algo="TD3", seed=0)
    model = build_model(cfg, make_train_env(plants.make_case("siso"), cfg))
    d = str(tmp_path)
    save_cached(d, "k", model, {"train_s": 1.0})
    assert load_cached(d, "k", cfg, "t")[1]["train_s"] == 1.0
    jpath = tmp_path / "k.json"
    for edit in (lambda m: m["record"].update(train_s=9.0),       # a digit edited
                 lambda m: m.pop("record"),                        # no record: no KeyError
                 lambda m: m.pop("record_sha256")):                # an entry without the record's hash
        save_cached(d, "k", model, {"train_s": 1.0})
        meta = _json.loads(jpath.read_text())
        edit(meta)
        jpath.write_text(_json.dumps(meta))
        capsys.readouterr()
        assert load_cached(d, "k", cfg, "t") is None
        assert "unusable" in capsys.readouterr().err and not jpath.exists()
