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
    plants.unregister_case("plug_toy")
    plants.PLANTS.pop("plug_tank", None)
    sys.modules.pop("my_plug", None)
    if "my_plug" in plugins.LOADED:
        plugins.LOADED.remove("my_plug")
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
