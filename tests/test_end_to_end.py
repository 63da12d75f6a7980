"""End to end with the real controllers: an interrupted run resumes to the same metrics, and the
deterministic controllers give the same metrics.csv run to run."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd

from bench.experiment import run_benchmark

ROOT = Path(__file__).resolve().parents[1]
# six cells, the slowest (hvac nmpc, seconds) last: the interrupt always lands with work left
SELECTION = ["--case", "siso", "--case", "hvac", "--controller", "pid", "--controller", "lmpc",
             "--controller", "nmpc"]


def _no_wall_times(df: pd.DataFrame) -> pd.DataFrame:
    df = df[~df.metric.str.contains(r"_us_|_s$", regex=True)]
    return df.sort_values(["case", "controller", "seed", "metric"]).reset_index(drop=True)


def _bench(out: Path, **kw) -> subprocess.Popen:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    return subprocess.Popen([sys.executable, "-m", "bench", "run", *SELECTION, "--profile", "quick", "--out",
                             str(out), "--jobs", "1", "--quiet", "--no-report"], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def test_sigint_then_rerun_finishes_the_rest_with_the_same_metrics(tmp_path):
    out = tmp_path / "interrupted"
    p = _bench(out)
    cells = out / "cells"
    deadline = time.time() + 240
    while time.time() < deadline and p.poll() is None and len(list(cells.glob("*.json"))) < 1:
        time.sleep(0.2)
    assert p.poll() is None, "the run finished before it could be interrupted"
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=120)
    assert p.returncode == 130, err
    assert "rerun the same command to resume" in err and "Traceback" not in err
    done_before = {f.name: f.stat().st_mtime_ns for f in cells.glob("*.json")}
    assert 1 <= len(done_before) < 6
    assert not list(out.rglob("*.tmp*")), "no half-written files"

    p = _bench(out)
    so, err = p.communicate(timeout=600)
    assert p.returncode == 0, err
    assert f"skipped {len(done_before)} finished" in so
    for name, mtime in done_before.items():
        assert (cells / name).stat().st_mtime_ns == mtime, f"{name} was redone"

    ref = tmp_path / "uninterrupted"
    res = run_benchmark("quick", ref, cases=["siso", "hvac"], controllers=["pid", "lmpc", "nmpc"], jobs=1,
                        progress=False)
    assert res["failed"] == []
    a = _no_wall_times(pd.read_csv(out / "metrics.csv"))
    b = _no_wall_times(pd.read_csv(ref / "metrics.csv"))
    pd.testing.assert_frame_equal(a, b)


def test_deterministic_controllers_same_metrics_run_to_run(tmp_path):
    runs = []
    for k in range(2):
        out = tmp_path / f"r{k}"
        res = run_benchmark("quick", out, cases=["mimo", "hvac"], controllers=["pid", "lmpc", "nmpc"], jobs=2,
                            progress=False)
        assert res["failed"] == []
        runs.append(_no_wall_times(pd.read_csv(out / "metrics.csv")))
    pd.testing.assert_frame_equal(runs[0], runs[1])
