"""The Ray executor (issue 16): same metrics as the local pool, resumable after the driver is
killed, a one-line error without Ray."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from bench.cli import main
from bench.experiment import run_benchmark

ROOT = Path(__file__).resolve().parents[1]
SELECTION = dict(cases=["siso", "plant_change"], controllers=["pid", "lmpc"], seeds=2)
ARGS = ["--profile", "quick", "--case", "siso", "--case", "plant_change", "--controller", "pid",
        "--controller", "lmpc", "--seeds", "2", "--quiet", "--no-report"]

pytestmark = pytest.mark.skipif(not __import__("bench.executors").executors.ray_available(),
                                reason="Ray is not installed (pip install -e '.[ray]')")


def _comparable(path: Path) -> pd.DataFrame:
    df = pd.read_csv(path)
    df = df[~df.metric.str.contains(r"_us_|_s$", regex=True)]
    return df.sort_values(["case", "scenario", "controller", "seed", "metric"]).reset_index(drop=True)


@pytest.fixture(scope="module")
def local_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("exec") / "local"
    assert run_benchmark("quick", out, jobs=2, progress=False, **SELECTION)["failed"] == []
    return out


def test_ray_gives_the_local_pools_metrics(local_run, tmp_path):
    out = tmp_path / "ray"
    res = run_benchmark("quick", out, jobs=2, progress=False, executor="ray", **SELECTION)
    assert res["failed"] == [] and res["ran"] == 8
    pd.testing.assert_frame_equal(_comparable(out / "metrics.csv"), _comparable(local_run / "metrics.csv"))


def _descendants(pid: int) -> set[int]:
    parents = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                parents[int(d.name)] = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                pass
    out, frontier = set(), {pid}
    while frontier:
        frontier = {c for c, p in parents.items() if p in frontier} - out
        out |= frontier
    return out


def test_killed_ray_driver_resumes(local_run, tmp_path):
    out = tmp_path / "killed"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    p = subprocess.Popen([sys.executable, "-m", "bench", "run", *ARGS, "--executor", "ray", "--jobs", "2",
                          "--out", str(out)], cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 300
    while time.time() < deadline and len(list((out / "cells").glob("*.json"))) < 2 if (out / "cells").is_dir() \
            else time.time() < deadline:
        time.sleep(0.5)
        if p.poll() is not None:
            break
    kids = _descendants(p.pid)
    p.send_signal(signal.SIGKILL)
    p.wait(timeout=60)
    for k in kids:  # the local Ray instance the driver started
        try:
            os.kill(k, signal.SIGKILL)
        except ProcessLookupError:
            pass
    res = run_benchmark("quick", out, jobs=2, progress=False, executor="ray", **SELECTION)
    assert res["failed"] == [] and res["skipped"] + res["ran"] == 8
    pd.testing.assert_frame_equal(_comparable(out / "metrics.csv"), _comparable(local_run / "metrics.csv"))


def test_ray_missing_is_one_line_naming_the_extra(monkeypatch, tmp_path, capsys):
    import bench.executors
    monkeypatch.setattr(bench.executors, "ray_available", lambda: False)
    assert main(["run", *ARGS, "--executor", "ray", "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "[ray]" in err


def test_pretrained_tasks_run_in_a_second_wave_and_every_agent_file_is_shipped(tmp_path):
    """A learner on a case with a pretrain case (plant_change ← siso) waits for the first wave, so
    it gets the agent trained there instead of training it again on its node; SB3 models (.zip +
    .json) travel like DDPG checkpoints, locks and temporaries do not."""
    from bench.executors import _is_agent_file, _waves
    from bench.experiment import Cell
    tasks = [[Cell("plant_change", "td3", 0)], [Cell("siso", "td3", 0)], [Cell("plant_change", "pid", 0)],
             [Cell("plant_change", "ddpg_pretrained", 1)], [Cell("mimo", "ddpg", 0)]]
    first, second = _waves(tasks)
    assert [t[0].id for t in first] == ["siso__td3__seed0", "plant_change__pid__seed0", "mimo__ddpg__seed0"]
    assert [t[0].id for t in second] == ["plant_change__td3__seed0", "plant_change__ddpg_pretrained__seed1"]
    assert _waves([[Cell("siso", "pid", 0)]]) == [[[Cell("siso", "pid", 0)]]]
    for name, shipped in (("a.pt", True), ("m.zip", True), ("m.json", True), ("m.lock", False),
                          ("a.pt.tmp.12", False), ("a.pt.invalid.2026.1", False)):
        (tmp_path / name).write_bytes(b"x")
        assert _is_agent_file(tmp_path / name) == shipped, name


def test_scratch_folders_of_dead_ray_tasks_are_swept(tmp_path):
    """A killed driver takes its Ray workers with it before their ``finally`` removes the scratch
    folder; the next task or driver removes the folders whose process is gone."""
    import os
    import subprocess
    import sys

    from bench.executors import sweep_stale_scratch
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                          text=True, check=True)
    gone = tmp_path / f"bench-ray-{int(dead.stdout)}-abc123"
    alive = tmp_path / f"bench-ray-{os.getppid()}-def456"
    mine = tmp_path / f"bench-ray-{os.getpid()}-ghi789"
    legacy = tmp_path / "bench-ray-xyz"
    for p in (gone, alive, mine, legacy):
        (p / "ddpg_agents").mkdir(parents=True)
    assert sweep_stale_scratch(tmp_path) == [gone]
    assert not gone.exists() and alive.exists() and mine.exists() and legacy.exists()
