"""``bench check`` on a CPU model without a baseline of its own: the DDPG family's training is
CPU-independent (controllers/matmul.py), so its cells are compared exactly against the baseline
recorded on another CPU model, and a changed hyper-parameter fails the check there."""
from __future__ import annotations

import pandas as pd
import pytest

import bench.check as check
from bench.cli import main
from bench.experiment import run_benchmark


def _committed_baseline() -> pd.DataFrame:
    found = sorted(check.BASELINE_DIR.glob("*/metrics.csv"))
    assert len(found) == 1, f"one committed baseline, found {found}"
    return pd.read_csv(found[0])


def _check_elsewhere(run_dir, tmp_path, monkeypatch, capsys) -> tuple[int, str]:
    """``bench check RUN_DIR`` against the committed baseline rows of the run's cells, on a
    pretended CPU model that has no baseline."""
    base = _committed_baseline()
    cells = pd.read_csv(run_dir / "metrics.csv")[["case", "scenario", "controller", "seed"]].drop_duplicates()
    subset = base.merge(cells, on=list(cells.columns))
    assert len(subset) > 10
    recorded = next(check.BASELINE_DIR.glob("*/metrics.csv")).parent.name
    (tmp_path / "baselines" / recorded).mkdir(parents=True)
    subset.to_csv(tmp_path / "baselines" / recorded / "metrics.csv", index=False)
    monkeypatch.setattr(check, "BASELINE_DIR", tmp_path / "baselines")
    monkeypatch.setattr(check, "host_cpu", lambda: "a-cpu-model-without-a-baseline")
    capsys.readouterr()
    rc = main(["check", str(run_dir)])
    return rc, capsys.readouterr().out


@pytest.mark.parametrize("overrides", [None, {"actor_lr": 2e-4}])
def test_a_perturbed_ddpg_fails_the_check_on_a_cpu_without_its_own_baseline(overrides, tmp_path, monkeypatch, capsys):
    run_dir = tmp_path / "run"
    res = run_benchmark("quick", run_dir, cases=["siso"], controllers=["ddpg"], jobs=1, progress=False,
                        overrides=overrides)
    assert res["failed"] == []
    rc, out = _check_elsewhere(run_dir, tmp_path, monkeypatch, capsys)
    assert "recorded on" in out and "a-cpu-model-without-a-baseline" in out
    if overrides is None:       # the same code and seed: the same bits as the baseline's CPU
        assert rc == 0 and "check passed" in out and "(learner, not counted)" not in out, out
    else:                       # one hyper-parameter changed: counted, not listed
        assert rc == 1 and "check FAILED" in out and "siso/ddpg/seed0" in out, out
        assert "(learner, not counted)" not in out
