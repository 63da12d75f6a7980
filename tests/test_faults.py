"""Fault injection on run folders (issue 13): kill -9 at random moments, broken records,
trajectories and checkpoints, two runs into one folder, report on an interrupted folder.

The subprocess tests run a quick-profile selection of real controllers (pid, lmpc); the file-level
ones use the fixed-gain fake of tests/fakes.py so that they take seconds."""
from __future__ import annotations

import dataclasses
import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import controllers
from bench.cli import main
from bench.experiment import run_benchmark

ROOT = Path(__file__).resolve().parents[1]
SELECTION = ["--profile", "quick", "--case", "siso", "--case", "mimo", "--case", "hvac", "--controller", "pid",
             "--controller", "lmpc", "--seeds", "2", "--quiet", "--no-report"]


def _bench(*args: str, **kw) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.Popen([sys.executable, "-m", "bench", *args], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kw)


def _children(pid: int) -> set[int]:
    """Every live descendant of ``pid`` (from /proc)."""
    parents: dict[int, int] = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
                parents[int(d.name)] = int(fields[1])
            except (OSError, IndexError, ValueError):
                continue
    out, frontier = set(), {pid}
    while frontier:
        frontier = {c for c, p in parents.items() if p in frontier} - out
        out |= frontier
    return out


def _alive(pid: int) -> bool:
    try:
        state = (Path("/proc") / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _comparable(path: Path) -> pd.DataFrame:
    df = pd.read_csv(path)
    df = df[~df.metric.str.contains(r"_us_|_s$", regex=True)]
    return df.sort_values(["case", "controller", "seed", "metric"]).reset_index(drop=True)


@pytest.fixture(scope="module")
def reference_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("faults") / "reference"
    p = _bench("run", *SELECTION, "--out", str(out), "--jobs", "2")
    _, err = p.communicate(timeout=600)
    assert p.returncode == 0, err
    return out


def test_kill_9_at_random_moments_then_resume(reference_run, tmp_path):
    out = tmp_path / "killed"
    rng = random.Random(13)
    for attempt in range(3):
        p = _bench("run", *SELECTION, "--out", str(out), "--jobs", "2")
        time.sleep(rng.uniform(1.0, 4.0))
        kids = _children(p.pid)
        p.send_signal(signal.SIGKILL)
        p.communicate(timeout=60)
        deadline = time.time() + 10
        while time.time() < deadline and any(_alive(k) for k in kids):
            time.sleep(0.2)
        assert not [k for k in kids if _alive(k)], f"attempt {attempt}: workers outlived the killed bench run"
    p = _bench("run", *SELECTION, "--out", str(out), "--jobs", "2")
    _, err = p.communicate(timeout=600)
    assert p.returncode == 0, err
    pd.testing.assert_frame_equal(_comparable(out / "metrics.csv"), _comparable(reference_run / "metrics.csv"))
    assert not list(out.rglob(".*.tmp*")), "temporary files left behind"


def test_second_run_into_a_locked_folder_is_refused_and_the_first_unharmed(reference_run, tmp_path):
    out = tmp_path / "shared"
    first = _bench("run", *SELECTION, "--out", str(out), "--jobs", "2")
    deadline = time.time() + 60
    while not (out / ".lock").exists() and time.time() < deadline:
        time.sleep(0.05)
    time.sleep(0.5)
    second = _bench("run", *SELECTION, "--out", str(out), "--jobs", "1")
    _, err2 = second.communicate(timeout=120)
    _, err1 = first.communicate(timeout=600)
    if first.returncode == 0 and second.returncode == 0:
        pytest.skip("the first run finished before the second started")  # pragma: no cover
    assert second.returncode == 2, err2
    assert len(err2.strip().splitlines()) == 1 and "in use by another bench run" in err2
    assert first.returncode == 0, err1
    pd.testing.assert_frame_equal(_comparable(out / "metrics.csv"), _comparable(reference_run / "metrics.csv"))


# --- file-level faults, with the fake controller -----------------------------------------------

@pytest.fixture
def fake_run(tmp_path, monkeypatch):
    for k, e in list(controllers.REGISTRY.items()):
        fake = "fakes:FakeFixedPI" if e.deterministic else "fakes:FakePI"
        monkeypatch.setitem(controllers.REGISTRY, k, dataclasses.replace(e, target=fake))
    out = tmp_path / "run"
    res = run_benchmark("quick", out, cases=["siso", "mimo"], jobs=1, progress=False)
    assert res["failed"] == [] and res["ran"] == 8
    return out


def _break(path: Path, how: str) -> None:
    if how == "delete":
        path.unlink()
    elif how == "truncate":
        data = path.read_bytes()
        path.write_bytes(data[: len(data) // 2])
    else:  # flip one byte in the middle
        data = bytearray(path.read_bytes())
        data[len(data) // 2] ^= 0xFF
        path.write_bytes(bytes(data))


@pytest.mark.parametrize("what", ["cells", "trajectories"])
@pytest.mark.parametrize("how", ["delete", "truncate", "flip"])
def test_broken_cell_files_are_detected_and_rerun(fake_run, what, how, capsys):
    before = _comparable(fake_run / "metrics.csv")
    victim = fake_run / what / ("mimo__pid__seed0" + (".json" if what == "cells" else ".npz"))
    _break(victim, how)
    capsys.readouterr()
    res = run_benchmark("quick", fake_run, cases=["siso", "mimo"], jobs=1, progress=False)
    err = capsys.readouterr().err
    if what == "cells" and how == "delete":
        assert res["ran"] == 1 and "mimo__pid__seed0" not in err   # simply not finished
    else:
        assert res["ran"] == 1 and "mimo__pid__seed0:" in err and "rerun" in err
        assert list((fake_run / "invalid").iterdir())             # the broken file is kept aside
    pd.testing.assert_frame_equal(_comparable(fake_run / "metrics.csv"), before)
    rec = json.loads((fake_run / "cells" / "mimo__pid__seed0.json").read_text())
    assert rec["trajectory"]["file"] == "trajectories/mimo__pid__seed0.npz"


def test_report_on_an_interrupted_folder_says_what_is_missing(fake_run, capsys):
    (fake_run / "metrics.csv").unlink()            # killed before the end of the run
    (fake_run / "cells" / "siso__lmpc__seed0.json").write_text('{"cell": ')   # killed mid-write (old code)
    assert main(["report", str(fake_run)]) == 0
    out = capsys.readouterr().out
    assert "1 planned cells not finished" in out
    summary = (fake_run / "summary.md").read_text()
    assert "## Unfinished cells" in summary and "siso__lmpc__seed0" in summary and "does not parse" in summary
    df = pd.read_csv(fake_run / "metrics.csv")
    assert len(df.groupby(["case", "controller", "seed"])) == 7
    assert main(["paper", str(fake_run), "--out", str(fake_run / "paper")]) == 0


def test_failed_then_fixed_cell_leaves_the_failed_list(fake_run, monkeypatch):
    import fakes
    (fake_run / "cells" / "siso__pid__seed0.json").unlink()

    def boom(self, m):
        raise RuntimeError("solver exploded")
    with monkeypatch.context() as mp:
        mp.setattr(fakes.FakeFixedPI, "act", boom)
        res = run_benchmark("quick", fake_run, cases=["siso", "mimo"], jobs=1, progress=False)
    assert res["failed"] == ["siso__pid__seed0"]
    assert main(["report", str(fake_run)]) == 0
    assert "siso__pid__seed0" in (fake_run / "summary.md").read_text().split("## Failed cells")[1]
    res = run_benchmark("quick", fake_run, cases=["siso", "mimo"], jobs=1, progress=False)
    assert res["ran"] == 1 and res["failed"] == []
    assert main(["report", str(fake_run)]) == 0
    assert "## Failed cells" not in (fake_run / "summary.md").read_text()
    assert not (fake_run / "errors" / "siso__pid__seed0.txt").exists()


def test_run_files_are_0644(fake_run):
    for p in [fake_run / "metrics.csv", fake_run / "config.json", *list((fake_run / "cells").iterdir())[:2],
              *list((fake_run / "trajectories").iterdir())[:2]]:
        assert oct(p.stat().st_mode & 0o777) == oct(0o666 & ~_umask()), p


def _umask() -> int:
    m = os.umask(0)
    os.umask(m)
    return m


# --- checkpoints ---------------------------------------------------------------------------------

DDPG_QUICK = dict(profile="quick", seed=0, warmup_steps=100, train_steps=300)


def _trained_checkpoint(tmp_path: Path) -> Path:
    path = tmp_path / "agent.pt"
    controllers.make_controller("ddpg", "siso", save_checkpoint=str(path), **DDPG_QUICK).prepare()
    return path


def test_checkpoint_with_altered_weights_is_refused(tmp_path):
    import torch
    path = _trained_checkpoint(tmp_path)
    payload = torch.load(path, weights_only=True)
    theta = payload["agent"]["learner"]["theta"]
    theta.view(-1)[0] += 1e-3                   # the stored weights change, their hash does not
    torch.save(payload, path)
    with pytest.raises(ValueError, match="do not match their content hash"):
        controllers.make_controller("ddpg", "siso", checkpoint=str(path), **DDPG_QUICK).prepare()


def test_checkpoint_with_flipped_bytes_is_refused(tmp_path):
    import zipfile
    path = _trained_checkpoint(tmp_path)
    with zipfile.ZipFile(path) as z:
        big = max(z.infolist(), key=lambda i: i.file_size)
        offset = big.header_offset + 30 + len(big.filename.encode()) + len(big.extra) + big.file_size // 2
    data = bytearray(path.read_bytes())
    data[offset] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(ValueError, match="corrupt"):
        controllers.make_controller("ddpg", "siso", checkpoint=str(path), **DDPG_QUICK).prepare()


def test_bad_cache_entry_is_set_aside_and_retrained_once(tmp_path, capsys):
    cache = tmp_path / "cache"
    first = controllers.make_controller("ddpg", "siso", cache_dir=str(cache), **DDPG_QUICK)
    rec = first.prepare()
    (entry,) = cache.glob("*.pt")
    entry.write_bytes(entry.read_bytes()[:1000])          # truncated, e.g. a full disk
    again = controllers.make_controller("ddpg", "siso", cache_dir=str(cache), **DDPG_QUICK)
    rec2 = again.prepare()
    assert "cache_invalid" in rec2 and "moved to" in capsys.readouterr().err
    assert rec2["learning_curve"] == rec["learning_curve"]     # retrained, the same agent
    assert len(list(cache.glob("*.invalid.*"))) == 1 and entry.is_file()
    third = controllers.make_controller("ddpg", "siso", cache_dir=str(cache), **DDPG_QUICK).prepare()
    assert "loaded_checkpoint" in third and "cache_invalid" not in third


# --- bad input: one line, exit 2 (issue 13 items 6, 7, 10) ----------------------------------------

@pytest.mark.parametrize("argv, why", [
    (["perf", "--ddpg-seconds", "nan"], "--ddpg-seconds"),
    (["perf", "--ddpg-seconds", "-1"], "--ddpg-seconds"),
    (["run", "--case", "siso", "--controller", "ddpg_pretrained", "--quiet"], "no cells to run"),
    (["run", "--case", "siso", "--out", "", "--quiet"], "--out must name a folder"),
    (["check", "--jobs", "-3"], "--jobs must be ≥ 1"),
])
def test_cli_mistakes_are_one_line_exit_2(argv, why, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)   # nothing may be written here
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert why in err and len(err.splitlines()) == 1, err
    assert not list(tmp_path.iterdir())


def test_repeated_selection_runs_each_cell_once(fake_run):
    from bench.experiment import plan_cells
    from bench.profiles import get_profile
    cells = plan_cells(get_profile("quick"), ["siso", "siso"], ["pid", "pid", "lmpc"])
    assert [c.id for c in cells] == ["siso__pid__seed0", "siso__lmpc__seed0"]


def test_check_without_a_run_folder_leaves_no_scratch_folder(fake_run, tmp_path, monkeypatch):
    import tempfile
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "tmp"))
    (tmp_path / "tmp").mkdir()
    main(["check", "--baseline", str(fake_run / "metrics.csv")])
    assert not list((tmp_path / "tmp").iterdir())


def test_env_step_after_the_end_and_before_reset():
    import plants
    env = plants.ProcessControlEnv("siso", max_steps=2)
    with pytest.raises(ValueError, match="before reset"):
        env.step([1.0])
    env.reset(seed=0)
    env.step([1.0])
    env.step([1.0])
    with pytest.raises(ValueError, match="after the episode ended"):
        env.step([1.0])


@pytest.mark.parametrize("u", ["5", b"5", 1 + 2j, [True], [None], np.array(["1.0"])])
def test_check_action_refuses_what_is_not_a_real_number(u):
    import plants
    with pytest.raises(ValueError, match="must be real numbers"):
        plants.make_plant("paper_machine").check_action(u)


@pytest.mark.parametrize("option", [dict(noise_sigma=float("nan")), dict(actor_lr=float("inf")),
                                    dict(max_train_seconds=-1), dict(batch_size="32"), dict(tau=None)])
def test_ddpg_options_are_validated(option):
    with pytest.raises(ValueError, match=next(iter(option))):
        controllers.make_controller("ddpg", "siso", **option)


@pytest.mark.parametrize("name, option", [("pid", dict(ms_max="big")), ("lmpc", dict(horizon=2.5)),
                                          ("lmpc", dict(q_weight=10**400)), ("nmpc", dict(tol="x"))])
def test_wrong_option_types_are_value_errors(name, option):
    with pytest.raises(ValueError):
        controllers.make_controller(name, "siso", **option)


@pytest.mark.parametrize("name", ["pid", "lmpc"])
def test_absurd_measurements_are_refused_and_do_not_poison_the_state(name):
    import plants
    from controllers.base import Measurement
    case = plants.make_case("siso")
    ctrl = controllers.make_controller(name, case)
    ctrl.prepare()
    ctrl.reset()
    good = Measurement(0, np.array([1.0]), np.array([2.0]), np.zeros(0), np.array([1.0]))
    ctrl.act(good)
    for big in (1e307, -1e307):
        bad = good._replace(y=np.array([big]), x=np.array([big]))
        with pytest.raises(ValueError, match="beyond"):
            ctrl.act(bad)
    assert np.all(np.isfinite(ctrl.act(good)))


def test_nmpc_offers_no_qp_solver_that_cannot_work():
    # sqpmethod with OSQP failed 93 of 600 hvac solves (IAE 414 against 24.9): not an option
    with pytest.raises(ValueError, match="qpsol"):
        controllers.make_controller("nmpc", "hvac", solver="sqpmethod", qpsol="osqp")
    controllers.make_controller("nmpc", "hvac", solver="sqpmethod", qpsol="qrqp")
