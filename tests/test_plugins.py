"""Plug-ins (bench/plugins.py): a case registered by a module outside the project runs through
the CLI, the run folder records the module, and a folder whose module is gone gives one line."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

import plants
from bench import plugins
from bench.cli import main

ROOT = Path(__file__).resolve().parents[1]

#: the toy tank of tests/toy_plant.py under other names, as a user's module outside the project
MODULE = ((ROOT / "tests" / "toy_plant.py").read_text(encoding="utf-8")
          .replace('"toy_tank"', '"plug_tank"').replace('"toy"', '"plug_toy"').replace('name="toy"', 'name="plug_toy"')
          .replace("ProcessControl/ToyTank-v0", "ProcessControl/PlugTank-v0") + "\nregister()\n")


@pytest.fixture
def plugin_dir(tmp_path, monkeypatch):
    pkg = tmp_path / "site"
    pkg.mkdir()
    (pkg / "my_plug.py").write_text(MODULE, encoding="utf-8")
    monkeypatch.syspath_prepend(str(pkg))
    monkeypatch.delenv(plugins.ENV, raising=False)
    yield pkg
    _unload("my_plug", "plug_toy", "plug_tank")


def _unload(module: str, case: str, plant: str) -> None:
    """Forget a plug-in this process loaded (its case, plant, module and the environment variable)."""
    plants.unregister_case(case)
    plants.PLANTS.pop(plant, None)
    sys.modules.pop(module, None)
    if module in plugins.LOADED:
        plugins.LOADED.remove(module)
    os.environ.pop(plugins.ENV, None)


def test_a_plugin_case_runs_is_recorded_and_is_missed_in_one_line(plugin_dir, tmp_path, capsys):
    out = tmp_path / "run"
    rc = main(["run", "--plugin", "my_plug", "--case", "plug_toy", "--controller", "pid", "--controller", "lmpc",
               "--profile", "quick", "--out", str(out), "--quiet"])
    assert rc == 0, capsys.readouterr().err
    df = pd.read_csv(out / "metrics.csv")
    assert set(df.case) == {"plug_toy"} and set(df.controller) == {"pid", "lmpc"}
    import json
    assert json.loads((out / "config.json").read_text())["plugins"] == ["my_plug"]
    # its stress grid is derived from what the plant declares
    from plants.scenarios import make_world, scenario_names
    grid = scenario_names("plug_toy", include_nominal=False)
    assert {"plug_toy/mismatch-gain-0.8", "plug_toy/mismatch-gain-1.2", "plug_toy/noise-1", "plug_toy/delay-2",
            "plug_toy/input-step-0.05", "plug_toy/rate-limit-0.02"} <= set(grid)
    assert make_world("plug_toy/mismatch-gain-1.2", 0).plant.params["b"] == pytest.approx(0.024)
    # a fresh process without the module on its path: one line naming it, exit 2
    env = {k: v for k, v in os.environ.items() if k != plugins.ENV}
    env["PYTHONPATH"] = str(ROOT)
    r = subprocess.run([sys.executable, "-m", "bench", "report", str(out)], capture_output=True, text=True,
                       env=env, cwd=str(tmp_path))
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1
    assert "my_plug" in r.stderr and "cannot be imported" in r.stderr
    # with it on the path the report loads it from the folder's record, without --plugin
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), str(plugin_dir)])
    r = subprocess.run([sys.executable, "-m", "bench", "report", str(out)], capture_output=True, text=True,
                       env=env, cwd=str(tmp_path))
    assert r.returncode == 0, r.stderr
    assert "## plug_toy" in (out / "summary.md").read_text()


def test_an_unknown_plugin_is_one_line(capsys):
    assert main(["run", "--plugin", "no_such_module_here", "--all"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no_such_module_here" in err[0]


#: a continuous-time tank, discretised with plants.base.rk4, as a user's module outside the project
CONTINUOUS = '''
"""dh/dt = (q − k·√h)/A: a draining tank, sampled every second by RK4."""
from dataclasses import dataclass
from typing import Any, ClassVar
import numpy as np
import plants
from plants.base import Plant, as_array, fmax, rk4, sqrt, vec
from plants.cases import Case, segments_from


@dataclass(frozen=True, repr=False)
class DrainTank(Plant):
    name: ClassVar[str] = "drain_tank"
    state_names: ClassVar[tuple] = ("h",)
    state_units: ClassVar[tuple] = ("m",)
    input_names: ClassVar[tuple] = ("q",)
    input_units: ClassVar[tuple] = ("m3/s",)
    output_names: ClassVar[tuple] = ("h",)
    output_units: ClassVar[tuple] = ("m",)
    default_params: ClassVar[dict] = {"k": 1.0, "area": 5.0}
    gain_params: ClassVar[tuple] = ("k",)
    time_params: ClassVar[tuple] = ("area",)
    u_min: ClassVar[np.ndarray] = as_array([0.1])      # a minimum flow: the empty tank has no steady state
    u_max: ClassVar[np.ndarray] = as_array([2.0])
    y_min: ClassVar[np.ndarray] = as_array([0.0])
    y_max: ClassVar[np.ndarray] = as_array([3.0])
    x0: ClassVar[np.ndarray] = as_array([0.2])
    d_nominal: ClassVar[np.ndarray] = as_array([])

    def fc(self, x: Any, u: Any, d: Any = None) -> Any:
        return vec((u[0] - self.params["k"] * sqrt(fmax(x[0], 1e-9))) / self.params["area"])

    def f(self, x: Any, u: Any, d: Any = None, d_next: Any = None) -> Any:
        return rk4(self.fc, x, u, d, self.dt, substeps=2)

    def h(self, x: Any) -> Any:
        return vec(x[0])


def build(seed):
    return Case(name="drain", plant=DrainTank(), eps=np.array([0.02]), x0=np.array([0.2]),
                segments=segments_from([[1.0], [0.6]], 80), d=np.zeros((161, 0)), seed=seed,
                _sample_setpoint=lambda rng: np.array([rng.uniform(0.2, 2.0)]),
                _sample_x0=lambda rng, sp: np.array([rng.uniform(0.1, 2.5)]),
                description="a draining tank (continuous time, RK4), level 1.0 -> 0.6 m, 80 s each")


plants.register_plant(DrainTank)
plants.register_case("drain", build)
'''


def test_a_continuous_time_plugin_runs_every_controller_reports_and_checks(tmp_path, monkeypatch, capsys):
    """The README's three steps, end to end, for a continuous-time plant outside the project."""
    pkg = tmp_path / "site"
    pkg.mkdir()
    (pkg / "drain_plug.py").write_text(CONTINUOUS, encoding="utf-8")
    monkeypatch.syspath_prepend(str(pkg))
    monkeypatch.delenv(plugins.ENV, raising=False)
    out = tmp_path / "run"
    try:
        rc = main(["run", "--plugin", "drain_plug", "--all", "--case", "drain", "--profile", "quick", "--out", str(out),
                   "--quiet", "--jobs", "1"])
        assert rc == 0, capsys.readouterr().err
        df = pd.read_csv(out / "metrics.csv")
        assert {"pid", "lmpc", "nmpc", "ddpg"} <= set(df.controller)
        off = df[(df.metric == "offset_over_eps")].set_index("controller").value
        assert off["pid"] <= 1.0 and off["lmpc"] <= 1.0 and off["nmpc"] <= 1.0   # offset-free from a non-steady start
        assert main(["report", str(out)]) == 0
        assert "## drain" in (out / "summary.md").read_text()
        assert main(["check", str(out), "--baseline", str(out / "metrics.csv")]) == 0
        assert "drain/mismatch-gain-1.2" in __import__("plants.scenarios", fromlist=["x"]).scenario_names("drain")
    finally:
        _unload("drain_plug", "drain", "drain_tank")
