"""Registries are the single source of names: a toy plant/case and a user's controller, registered
from this test module as the README says, run through ``bench run`` like the built-in ones."""
from __future__ import annotations

import json

import gymnasium
import numpy as np
import pandas as pd
import pytest

import controllers
import plants
from bench.cli import main
from bench.profiles import controllers_for_case

import toy_plant

EXAMPLE = "tests.example_controller:PController"


@pytest.fixture
def toy():
    toy_plant.register()
    yield
    toy_plant.unregister()
    controllers.REGISTRY.pop("p_example", None)


def test_toy_case_appears_everywhere(toy):
    assert "toy" in plants.case_names() and "toy_tank" in plants.PLANTS
    assert plants.make_plant("toy_tank").params["a"] == 0.9
    env = gymnasium.make("ProcessControl/ToyTank-v0")
    obs, _ = env.reset(seed=0)
    assert obs.shape == (2,)
    # the pretrained variant needs a pretraining case, so it is not planned for the toy case
    assert "ddpg_pretrained" not in controllers_for_case("toy") and "pid" in controllers_for_case("toy")


def test_bench_runs_a_registered_case_and_an_external_controller(toy, tmp_path, capsys):
    out = tmp_path / "run"
    rc = main(["run", "--case", "toy", "--case", "siso", "--controller", EXAMPLE, "--controller", "pid",
               "--profile", "quick", "--out", str(out), "--jobs", "1", "--quiet"])
    assert rc == 0, capsys.readouterr().err
    df = pd.read_csv(out / "metrics.csv")
    assert set(df.controller) == {"p_example", "pid"} and set(df.case) == {"toy", "siso"}
    iae = df[(df.case == "toy") & (df.controller == "pid") & (df.metric == "iae_norm")].value.item()
    assert np.isfinite(iae)
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["external_controllers"] == {"p_example": EXAMPLE}
    summary = (out / "summary.md").read_text()
    assert "## toy" in summary and "p_example" in summary
    assert (out / "figures" / "toy_response.png").is_file()
    # the example is deterministic: the regression check of the run against itself passes
    assert main(["check", str(out), "--baseline", str(out / "metrics.csv")]) == 0


@pytest.mark.parametrize("spec", ["nosuchmodule:Thing", "tests.example_controller:Nope", "numpy:ndarray",
                                  "not a name"])
def test_bad_controller_spec_is_one_line_exit_2(spec, tmp_path, capsys):
    rc = main(["run", "--case", "siso", "--controller", spec, "--out", str(tmp_path / "r"), "--quiet"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and "controller" in err
    assert not (tmp_path / "r").exists()


def test_make_controller_accepts_module_class():
    try:
        c = controllers.make_controller(EXAMPLE, "siso", gain=0.5)
        assert c.config.gain == 0.5 and controllers.REGISTRY["p_example"].deterministic
        with pytest.raises(ValueError, match="unknown option"):
            controllers.make_controller(EXAMPLE, "siso", kp=1.0)
    finally:
        controllers.REGISTRY.pop("p_example", None)


def test_registered_attributes_come_from_the_classes():
    reg = controllers.REGISTRY
    assert [n for n, e in reg.items() if e.deterministic] == ["pid", "lmpc", "nmpc"]
    colours = [e.display_color for e in reg.values()]
    assert len(set(colours)) == len(colours)
    assert reg["ddpg_pretrained"].options == {"variant": "pretrained"}
