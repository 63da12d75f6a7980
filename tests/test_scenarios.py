"""Stress scenarios (plants/scenarios.py): each family changes exactly what it says, noise is
seeded, a zero level is the nominal run bit for bit, bad names are one-line errors, and no
controller's design ever sees the stressed world."""
from __future__ import annotations

import dataclasses

import numpy as np
import pandas as pd
import pytest

import controllers
import plants
from bench.cli import main
from bench.experiment import Cell, build_controller, plan_cells, run_benchmark
from bench.profiles import get_profile
from bench.runner import run_closed_loop
from plants.scenarios import FAMILIES, World, make_world, parse_scenario, scenario_names

GRID = [n for n in scenario_names() if not n.endswith("/nominal")]


def test_the_grid_covers_every_case_and_family():
    assert len(GRID) >= 30
    families = {parse_scenario(n)[1] for n in GRID}
    assert len(families) >= 5
    for case in plants.case_names():
        assert len({parse_scenario(n)[1] for n in GRID if n.startswith(case + "/")}) >= 2, case
    assert all(isinstance(make_world(n, 0), World) for n in GRID)


def _same_except(world: World, nominal: plants.Case, changed: set[str]) -> None:
    for f in dataclasses.fields(World):
        if f.name in changed | {"scenario", "noise_seed", "infeasible", "_sample_setpoint", "_sample_x0"}:
            continue
        a, b = getattr(world, f.name), getattr(nominal, f.name, None)
        if f.name in ("sensor", "actuator"):      # the nominal case has none: an ideal one
            assert a.ideal, f.name
        elif f.name == "plant":
            assert a.params == b.params, f.name
        elif isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
            assert (a is None and b is None) or np.array_equal(a, b), f.name
        elif f.name == "segments":
            assert len(a) == len(b) and all(np.array_equal(x.setpoint, y.setpoint) and x.start == y.start
                                            and x.stop == y.stop for x, y in zip(a, b)), f.name
        else:
            assert a == b, f.name


CHANGES = {"mismatch": {"plant"}, "noise": {"noise_y", "noise_x", "noise_d"}, "input-step": {"input_disturbance"},
           "input-drift": {"input_disturbance"}, "output-step": {"output_disturbance"},
           "setpoints": {"segments", "d"}, "change": {"events"}, "delay": {"sensor"}, "sensor-drift": {"sensor"},
           "actuator-lag": {"actuator"}, "rate-limit": {"actuator"}}


@pytest.mark.parametrize("name", GRID)
def test_each_family_changes_exactly_what_it_says(name):
    case, family, level = parse_scenario(name)
    nominal, world = plants.make_case(case, seed=1), make_world(name, seed=1)
    _same_except(world, nominal, CHANGES[family])
    if family == "mismatch":
        changed = {k for k in nominal.plant.params if world.plant.params[k] != nominal.plant.params[k]}
        assert changed and all(abs(world.plant.params[k] / nominal.plant.params[k] - level[1]) < 1e-12
                               for k in changed)
    if family == "setpoints":
        assert [s.setpoint.tolist() for s in world.segments] != [s.setpoint.tolist() for s in nominal.segments]


def test_noise_is_seeded_reproducible_and_zero_is_nominal_bit_for_bit():
    designed = {}   # one PID design per seed, reset before every run (as the runner reuses designs)

    def run(name, seed):
        world = make_world(name, seed) if name else plants.make_case("mimo", seed=seed)
        if seed not in designed:
            designed[seed] = controllers.make_controller("pid", plants.make_case("mimo", seed=seed))
        return run_closed_loop(world, designed[seed], seed=seed)

    a, b, c = run("mimo/noise-1", 0), run("mimo/noise-1", 0), run("mimo/noise-1", 1)
    assert np.array_equal(a.u, b.u) and not np.array_equal(a.u, c.u)
    zero, nominal = run("mimo/noise-0", 0), run(None, 0)
    for k in ("y", "u", "u_raw", "x"):
        assert np.array_equal(getattr(zero, k), getattr(nominal, k)), k
    assert np.std(a.y - nominal.y) > 0     # the recorded outputs are the true ones, not the readings


@pytest.mark.parametrize("name", ["siso/noise-99", "siso/bogus-1", "mimo/mismatch-k11-0.9", "nope/nominal",
                                  "siso/setpoints-mid", "siso", "hvac/change-gain-2"])
def test_bad_scenario_is_one_line_exit_2_and_nothing_runs(name, tmp_path, capsys):
    out = tmp_path / "r"
    assert main(["run", "--scenario", name, "--profile", "quick", "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "scenario" in err or "case" in err
    assert not out.exists()


#: per case, the first grid scenario that changes the true plant (the likeliest leak: a design
#: that read the simulated plant would differ here); the world-level test above shows that the
#: other families change nothing a design could read
FIRST = sorted({parse_scenario(n)[0]: n for n in reversed(GRID) if parse_scenario(n)[1] == "mismatch"}.values())


def _record(ctrl) -> dict:
    def clean(x):
        if isinstance(x, dict):
            return {k: clean(v) for k, v in x.items() if not k.endswith("_s")}   # wall times
        if isinstance(x, (list, tuple)):
            return [clean(v) for v in x]
        return x
    return clean({"prepare": ctrl.prepare(), "describe": ctrl.describe()})


@pytest.mark.parametrize("controller", ["pid", "lmpc", "nmpc", "ddpg"])
def test_no_controller_design_reads_the_stressed_world(controller):
    profile = get_profile("quick")
    for name in FIRST:
        case, _, _ = parse_scenario(name)
        if not controllers.REGISTRY[controller].applies_to(plants.make_case(case)):
            continue
        tag = name.split("/", 1)[1]
        _, stressed = build_controller(Cell(case, controller, 0, tag), profile)
        _, nominal = build_controller(Cell(case, controller, 0), profile)
        assert stressed.case.plant.params == plants.make_case(case).plant.params
        assert not isinstance(stressed.case, World)
        if controller == "ddpg" and stressed.learns_online:
            continue  # nothing is designed before the run
        if controller != "ddpg" or case == "siso":   # one DDPG training is enough to compare
            assert _record(stressed) == _record(nominal), name


@pytest.fixture
def fake_registry(monkeypatch):
    for k, e in list(controllers.REGISTRY.items()):
        fake = "fakes:FakeFixedPI" if e.deterministic else "fakes:FakePI"
        monkeypatch.setitem(controllers.REGISTRY, k, dataclasses.replace(e, target=fake))


def test_stress_suite_plans_every_scenario_and_resumes_exactly(tmp_path, fake_registry):
    cells = plan_cells(get_profile("quick"), suite="stress")
    assert {c.scenario_name for c in cells} == set(scenario_names())
    out = tmp_path / "stress"
    res = run_benchmark("quick", out, cases=["siso", "hvac"], suite="stress", jobs=2, progress=False)
    assert res["failed"] == []
    first = pd.read_csv(out / "metrics.csv")
    assert list(first.columns) == ["case", "scenario", "controller", "seed", "metric", "value"]
    assert "infeasible_segments" in set(first.metric)
    for p in sorted((out / "cells").glob("*@*.json"))[::3]:
        p.unlink()                                      # as if killed before these finished
    res = run_benchmark("quick", out, cases=["siso", "hvac"], suite="stress", jobs=1, progress=False)
    assert res["ran"] > 0 and res["failed"] == []
    keep = lambda d: d[~d.metric.str.contains(r"_us_|_s$", regex=True)].sort_values(  # noqa: E731
        ["case", "scenario", "controller", "seed", "metric"]).reset_index(drop=True)
    pd.testing.assert_frame_equal(keep(pd.read_csv(out / "metrics.csv")), keep(first))
    assert main(["report", str(out)]) == 0
    text = (out / "summary.md").read_text()
    assert "## Robustness (stress suite)" in text and "scenarios held within 2ε" in text
    assert (out / "figures" / "siso_robustness.png").stat().st_size > 5000


def test_scenarios_command_lists_the_grid(capsys):
    assert main(["scenarios"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == len(scenario_names()) + 1 and "siso/mismatch-gain-1.3" in out[2]
    assert set(FAMILIES) <= {parse_scenario(line.split()[0])[1] for line in out[:-1]}


# --- the DRL variant aimed at what the suite reveals: domain randomisation ----------------------------

def test_randomized_plants_stay_inside_the_documented_range():
    rng = np.random.default_rng(0)
    for name, cls in plants.PLANTS.items():
        nominal = cls()
        for _ in range(50):
            p = nominal.randomized(rng, 0.15, 0.15)
            g = {k: p.params[k] / nominal.params[k] for k in nominal.gain_params}
            assert len(set(np.round(list(g.values()), 12))) == 1 and 0.85 <= next(iter(g.values())) <= 1.15
            for k in nominal.time_params:
                assert 0.85 <= p.params[k] / nominal.params[k] <= 1.15
    # the range holds none of the suite's mismatch levels
    for n in GRID:
        case, family, level = parse_scenario(n)
        if family == "mismatch" and level[0] in ("gain", "pole", "tau", "valve", "ua"):
            assert not 0.85 <= level[1] <= 1.15, n


def test_domain_randomisation_draws_a_plant_per_training_episode_and_keeps_nominal_keys():
    from controllers.ddpg.config import DDPGConfig
    from plants.env import ProcessControlEnv
    case = plants.make_case("siso")
    env = ProcessControlEnv(case, mode="train", plant_sampler=lambda rng: case.plant.randomized(rng, 0.15, 0.15))
    gains = set()
    for s in range(5):
        env.reset(seed=s)
        gains.add(env._plant.params["gain"])
    assert len(gains) == 5
    plain = ProcessControlEnv(case, mode="train")
    plain.reset(seed=0)
    assert plain._plant is case.plant
    # configurations without randomisation keep their cache keys (the pinned standard siso key)
    assert DDPGConfig.for_case(case, profile="standard").training_key("siso", 60_000).endswith("b29f137149ec")
    dr = controllers.make_controller("ddpg_dr", case, profile="standard")
    assert dr.config.randomize_gain == 0.15 and dr.config.training_key("siso", 60_000) != \
        DDPGConfig.for_case(case, profile="standard").training_key("siso", 60_000)
    with pytest.raises(ValueError, match="randomize_gain"):
        controllers.make_controller("ddpg", case, randomize_gain=0.7)


def test_sensor_and_actuator_families_apply_to_every_case():
    from plants import case_names
    from plants.scenarios import scenario_names
    for case in case_names():
        names = scenario_names(case)
        for fam in ("delay-2", "sensor-drift-1", "actuator-lag-2", "rate-limit-0.02"):
            assert f"{case}/{fam}" in names


def test_dead_time_and_drift_change_the_reading_not_the_scored_output():
    from bench.runner import _Sensors
    from plants.scenarios import make_world
    w = make_world("siso/delay-2", 0)
    s = _Sensors(w, 0, 0.0)
    plant = w.plant
    ys = [plant.output(np.array([v])) for v in (1.0, 2.0, 3.0, 4.0)]
    read = [s.measure(plant, np.array([v]), np.array([5.0]), w.d[t], t).y for t, v in enumerate((1.0, 2.0, 3.0, 4.0))]
    assert np.allclose(read[0], ys[0]) and np.allclose(read[1], ys[0]) and np.allclose(read[2], ys[0])
    assert np.allclose(read[3], ys[1])                          # two samples late
    assert s.noisy and np.allclose(s.true_output(plant, np.array([4.0]), 3), ys[3])
    w = make_world("siso/sensor-drift-1", 0)
    s = _Sensors(w, 0, 0.0)
    last = w.n_steps
    m = s.measure(w.plant, np.array([2.0]), np.array([5.0]), w.d[0], last)
    assert m.y[0] - w.plant.output(np.array([2.0]))[0] == pytest.approx(float(w.eps[0]))


def test_actuator_lag_and_rate_limit():
    from plants.scenarios import make_world
    lag = make_world("siso/actuator-lag-2", 0).actuator.start()
    assert lag(np.array([10.0]))[0] == 10.0                     # starts at the first command
    a = 1.0 - np.exp(-0.5)
    assert lag(np.array([20.0]))[0] == pytest.approx(10.0 + a * 10.0)
    rate = make_world("siso/rate-limit-0.02", 0).actuator.start()   # 0.02 × 100 m3/h per sample
    assert rate(np.array([10.0]))[0] == 10.0
    assert rate(np.array([50.0]))[0] == pytest.approx(12.0)
    assert rate(np.array([0.0]))[0] == pytest.approx(10.0)
    with pytest.raises(ValueError, match="whole number"):
        make_world("siso/delay-1.5", 0)
