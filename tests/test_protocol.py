"""The evaluation protocol (bench/protocol.py): development seeds 0–9 for every choice, test seeds
100 + i only for the reference, no harness on a nominal evaluation scenario; the reference
profile's seeds per controller from the registry; each run records its split."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from bench import protocol
from bench.cli import main
from bench.experiment import estimate_cost, folder_split, plan_cells, run_benchmark, RunFolderError
from bench.profiles import PROFILES, controller_role, get_profile
from controllers.registry import PAPER_AGENT, PAPER_AGENT_PRETRAINED, REGISTRY, resolve

ROOT = Path(__file__).resolve().parents[1]
HARNESSES = ROOT / "paper" / "experiments"


def test_seeds_of_each_split():
    assert protocol.dev_seeds(3) == [0, 1, 2] and protocol.dev_seeds(10) == list(range(10))
    assert protocol.test_seeds(10) == list(range(100, 110)) and protocol.test_seeds(5) == [100, 101, 102, 103, 104]
    assert [protocol.split_of(s) for s in (0, 9, 100, 199)] == ["dev", "dev", "test", "test"]
    for bad in (10, 99, 200, -1, 12345, 777):   # seeds of no split (12345, 777: the controllers' own tuning draws)
        with pytest.raises(protocol.ProtocolError):
            protocol.split_of(bad)
    for n in (0, 11):
        with pytest.raises(protocol.ProtocolError):
            protocol.dev_seeds(n)
    with pytest.raises(ValueError, match="development split has 10 seeds"):
        plan_cells(get_profile("standard"), ["siso"], ["pid"], seeds=11)
    assert protocol.format_seeds([100, 101, 102, 104]) == "100–102, 104"


def test_the_controllers_own_tuning_draws_are_fixed_and_no_benchmark_seed():
    """PID's tuning episodes, DDPG's checkpoint-selection set and its held-out validation seed draws
    of the case's training sampler; no profile sets them per cell, and they are in neither split."""
    from controllers.ddpg.config import DDPGConfig
    from controllers.ddpg.train import SELECT_SEED
    from controllers.pid.config import PIDConfig
    own = {"tuning_seed": PIDConfig().tuning_seed, "validate_seed": DDPGConfig().validate_seed}
    for seed in (*own.values(), SELECT_SEED):
        assert seed not in protocol.DEV_SEEDS and seed not in protocol.TEST_SEEDS
    for p in PROFILES.values():
        for ctrl in ("pid", "ddpg", "ddpg_pretrained"):
            assert not set(own) & set(p.controller_config(ctrl, p.seeds_for(ctrl)[0])), (p.name, ctrl)


def test_dev_profiles_keep_seeds_0_to_n_minus_1():
    for name in ("quick", "standard", "paper"):
        p = PROFILES[name]
        assert p.split == "dev" and p.budget_profile == name
        cells = plan_cells(p, ["siso"], ["pid", "lmpc"])
        assert sorted({c.seed for c in cells}) == list(range(p.seeds))


def _expected_reference_count(name: str) -> int:
    """From the registry: the classical controllers (``deterministic``) and the paper's agent with
    its case variant (``PAPER_AGENT``, ``PAPER_AGENT_PRETRAINED``) 10, every other learner 5."""
    e = resolve(name)
    return 10 if e.deterministic or name in (PAPER_AGENT, PAPER_AGENT_PRETRAINED) else 5


def test_reference_profile_seeds_per_controller_from_the_registry():
    ref = get_profile("reference")
    assert ref.split == "test" and ref.budget_profile == "standard"
    resolve("sb3:PPO")                                         # a later formulation joins as a learner
    names = list(REGISTRY)
    assert {"pid", "lmpc", "nmpc", "ddpg", "ddpg_pretrained", "ddpg_dr", "td3", "sac", "sb3_ddpg", "sb3_ppo"} <= set(names)
    for name in names:
        assert ref.seeds_for(name) == protocol.test_seeds(_expected_reference_count(name)), name
    assert {controller_role(n) for n in ("pid", "lmpc", "nmpc")} == {"classical"}
    assert controller_role("ddpg_pretrained") == "paper_agent" and controller_role("ddpg_dr") == "learner"
    cells = plan_cells(ref, suite="all")
    seeds: dict[str, set[int]] = {}
    for c in cells:
        seeds.setdefault(c.controller, set()).add(c.seed)
    assert seeds and all(sorted(s) == ref.seeds_for(k) for k, s in seeds.items())
    assert min(len(s) for k, s in seeds.items() if REGISTRY[k].deterministic or k == PAPER_AGENT) == 10
    # the standard budgets: the controllers get them by name, the configs resolve "reference" too
    assert ref.controller_config("ddpg", 100) == {"profile": "standard", "seed": 100}
    from controllers.ddpg.config import DDPGConfig
    for case in ("siso", "mimo", "hvac", "plant_change"):
        for variant in ("online", "pretrained"):
            a = DDPGConfig.for_case(case, "reference", variant=variant).to_dict()
            b = DDPGConfig.for_case(case, "standard", variant=variant).to_dict()
            assert a.pop("profile") == "reference" and b.pop("profile") == "standard" and a == b
    from controllers.ddpg.config import PROFILE_ALIASES as DDPG_ALIASES
    from controllers.sb3.config import PROFILE_ALIASES as SB3_ALIASES, SB3Config
    for p in PROFILES.values():                                # the configs and the bench agree on every name
        assert DDPG_ALIASES.get(p.name, p.name) == SB3_ALIASES.get(p.name, p.name) == p.budget_profile, p.name
    for case in ("siso", "mimo", "hvac", "plant_change"):
        assert SB3Config(profile="reference").steps_for(case) == SB3Config(profile="standard").steps_for(case)


def _harness(script: str, *args: str, env: dict[str, str]) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, str(HARNESSES / script), *args], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


#: per guarded harness: calls with a test seed (or one of no split) and calls with a nominal
#: evaluation scenario; each must exit 2 with one line before anything runs
REFUSED = {
    "case4_harness.py": {
        "seed": [("T", "--seeds", "100"), ("T", "--seeds", "0", "12"), ("T", "--tuning-set", "--seeds", "0", "105")],
        "nominal": [("T", "--sp", "2", "--change", "gain=2"),                 # case 4's evaluation scenario, rebuilt
                    ("T", "--sp", "4", "2", "--change", "gain=0.5", "gain=2", "--seeds", "0")],
    },
    "ddpg_precision.py": {
        "seed": [("siso/noise-1", "101", "fp32"), ("mimo/setpoints-low", "10", "fp32")],
        "nominal": [("siso", "0", "fp32"), ("hvac/nominal", "0", "bf16")],
    },
    "nmpc_vs_ipopt.py": {
        "seed": [("siso/noise-1", "--seed", "100"), ("--seed", "109")],
        "nominal": [("siso/noise-1,mimo",), ("plant_change/nominal",)],
    },
    "offset_free.py": {
        "seed": [("siso", '{"algo": "TD3"}', "--seeds", "0,101"), ("mimo", "{}", "--seeds", "10")],
        "nominal": [("siso/nominal", '{"algo": "TD3"}'), ("hvac/nominal", "{}", "--seeds", "1")],
    },
    "nmpc_vs_ipopt_stress.py": {
        "seed": [("siso/", "--seed", "104"), ("--seed", "-1")],
        "nominal": [("siso/nominal",), ("hvac",)],
    },
}


def test_every_harness_refuses_a_test_seed_and_the_evaluation_scenario(tmp_path):
    env = {**os.environ, "CASE4_OUT": str(tmp_path / "case4")}
    calls = [(script, kind, args) for script, kinds in REFUSED.items() for kind, argss in kinds.items()
             for args in argss]
    procs = [(c, _harness(c[0], *c[2], env=env)) for c in calls]
    for call, p in procs:
        out, err = p.communicate(timeout=120)
        assert p.returncode == 2, (call, p.returncode, out, err)
        lines = err.strip().splitlines()
        assert len(lines) == 1 and "Traceback" not in err and "refused by the protocol" in lines[0], (call, err)
        assert ("seed" in lines[0]) if call[1] == "seed" else ("nominal evaluation scenario" in lines[0]), (call, err)
        assert out == "", (call, out)
    assert not (tmp_path / "case4").exists()   # nothing ran, nothing was written


def test_every_harness_is_guarded_or_has_nothing_to_guard():
    """Each script in paper/experiments/ calls the guard (and is exercised above with a test seed
    and a nominal scenario) or says why it has nothing for the guard to refuse."""
    for path in sorted(HARNESSES.glob("*.py")):
        text = path.read_text(encoding="utf-8")
        if "protocol.guard(" in text:
            assert set(REFUSED.get(path.name, {})) == {"seed", "nominal"}, f"{path.name}: add it to REFUSED"
        else:
            assert "nothing for its guard to refuse" in text or "runs nothing" in text, path.name


def test_cli_refuses_bad_seeds_and_profiles_in_one_line(tmp_path, capsys):
    for argv in (["run", "--profile", "standard", "--case", "siso", "--controller", "pid", "--seeds", "11"],
                 ["run", "--profile", "reference", "--case", "siso", "--controller", "pid", "--seeds", "101"],
                 ["run", "--profile", "reference", "--case", "siso", "--controller", "pid", "--seeds", "0"],
                 ["plan", "--profile", "quick", "--case", "siso", "--controller", "pid", "--seeds", "12"],
                 ["run", "--profile", "nonesuch", "--case", "siso"]):
        with_out = argv + (["--out", str(tmp_path / "out")] if argv[0] == "run" else [])
        try:
            rc = main(with_out)
        except SystemExit as exc:   # argparse's own usage errors
            rc = exc.code
        assert rc == 2, argv
        err = capsys.readouterr().err.strip().splitlines()
        assert err and "Traceback" not in "\n".join(err) and err[-1].startswith("python -m bench"), (argv, err)
        assert len(err) == 1, (argv, err)
        assert not (tmp_path / "out").exists()


def test_guard_allows_development_seeds_and_other_scenarios():
    import plants
    from plants.scenarios import make_world
    assert protocol.violations(seeds=range(10), scenarios=["siso/noise-1", "plant_change/change-gain-3"]) == []
    assert protocol.violations(case=[make_world("siso/mismatch-gain-1.3", 0), make_world("siso/noise-1", 0)]) == []
    assert protocol.is_evaluation_case(plants.make_case("hvac", seed=3))
    assert protocol.is_evaluation_case(make_world("mimo/nominal", 0))
    with pytest.raises(protocol.ProtocolError, match="nominal evaluation scenario"):
        protocol.check(scenarios=["mimo"])


def test_config_records_the_split_and_a_folder_never_mixes_them(tmp_path, capsys):
    dev, test = tmp_path / "dev", tmp_path / "test"
    assert run_benchmark("quick", dev, cases=["siso"], controllers=["pid"], jobs=1, progress=False)["failed"] == []
    assert run_benchmark("reference", test, cases=["siso"], controllers=["pid"], seeds=1, jobs=1,
                         progress=False)["failed"] == []
    cd, ct = (json.loads((d / "config.json").read_text()) for d in (dev, test))
    assert (cd["split"], cd["seeds"], cd["budgets"]) == ("dev", {"pid": [0]}, "quick")
    assert (ct["split"], ct["seeds"], ct["budgets"]) == ("test", {"pid": [100]}, "standard")
    assert (test / "cells" / "siso__pid__seed100.json").is_file()
    assert protocol.describe(ct).startswith("Seeds: test split — 100 (every controller); seeds no tuning")
    assert "development split — 0 (every controller)" in protocol.describe(cd)
    legacy = json.loads((ROOT / "results" / "development" / "config.json").read_text())   # written before the split
    assert "development split — 0–2 (every controller)" in protocol.describe(legacy)
    # a dev cell copied into the test folder: run refuses to add to it, report and paper refuse it
    for sub, suffix in (("cells", ".json"), ("trajectories", ".npz")):
        shutil.copy(dev / sub / f"siso__pid__seed0{suffix}", test / sub)
    assert folder_split(test) == "mixed" and folder_split(dev) == "dev"
    with pytest.raises(RunFolderError, match="split"):
        run_benchmark("reference", test, cases=["siso"], controllers=["pid"], seeds=1, jobs=1, progress=False)
    capsys.readouterr()
    for argv in (["report", str(test)], ["paper", str(test), "--out", str(tmp_path / "paper")]):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0 and "development and the test split" in err, err


def test_plan_estimates_the_reference_cost_from_the_committed_cells(capsys):
    ref = get_profile("reference")
    cells = plan_cells(ref, ["siso"], ["pid", "ddpg", "td3"])
    est = estimate_cost(cells, ROOT / "results" / "development")
    assert len(est) == len(cells) == 10 + 10 + 5 and (est.basis == "same cell").all()
    ddpg = est[est.controller == "ddpg"]
    assert 30 < ddpg.core_s.mean() < 600 and est[est.controller == "pid"].core_s.mean() < 30
    assert main(["plan", "--profile", "reference", "--case", "siso", "--controller", "pid", "--controller", "td3",
                 "--cores", "8"]) == 0
    out = capsys.readouterr().out
    assert "test split" in out and "100–109" in out and "100–104" in out and "on 8 cores" in out
