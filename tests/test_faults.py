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


# --- issue 25: nothing unverified, nothing mixed, no traceback left -----------------------------

def _record(out: Path, cid: str) -> dict:
    return json.loads((out / "cells" / f"{cid}.json").read_text())


def test_a_digit_edited_in_a_record_is_caught_by_run_and_report(fake_run, capsys):
    path = fake_run / "cells" / "siso__pid__seed0.json"
    rec = json.loads(path.read_text())
    iae = rec["metrics"]["iae"]
    text = path.read_text().replace(repr(iae), repr(iae + 80.0), 1)   # e.g. 14.57 → 94.57
    assert text != path.read_text()
    path.write_text(text)
    assert main(["report", str(fake_run)]) == 0
    df = pd.read_csv(fake_run / "metrics.csv")
    assert not ((df.metric == "iae") & (df.value == iae + 80.0)).any()      # report does not take it
    capsys.readouterr()
    res = run_benchmark("quick", fake_run, cases=["siso", "mimo"], jobs=1, progress=False)
    assert res["ran"] == 1 and "does not match its checksum" in capsys.readouterr().err
    assert _record(fake_run, "siso__pid__seed0")["metrics"]["iae"] == iae


def test_a_record_copied_over_another_cell_or_without_its_case_is_rerun(fake_run, capsys):
    cells = fake_run / "cells"
    (cells / "siso__lmpc__seed0.json").write_text((cells / "siso__pid__seed0.json").read_text())
    rec = _record(fake_run, "mimo__pid__seed0")
    del rec["cell"]["case"]
    (cells / "mimo__pid__seed0.json").write_text(json.dumps(rec))
    assert main(["report", str(fake_run)]) == 0
    assert "2 planned cells not finished" in capsys.readouterr().out
    res = run_benchmark("quick", fake_run, cases=["siso", "mimo"], jobs=1, progress=False)
    err = capsys.readouterr().err
    assert res["ran"] == 2 and "belongs to cell siso__pid__seed0" in err and "no well-formed cell" in err


def test_a_record_stripped_of_its_checksum_is_not_taken_for_an_old_one(fake_run, capsys):
    path = fake_run / "cells" / "siso__pid__seed0.json"
    rec = json.loads(path.read_text())
    del rec["record_sha256"]
    rec["metrics"]["iae"] += 80.0
    path.write_text(json.dumps(rec))
    res = run_benchmark("quick", fake_run, cases=["siso", "mimo"], jobs=1, progress=False)
    assert res["ran"] == 1 and "has no checksum" in capsys.readouterr().err


def test_committed_folders_from_before_checksums_stay_readable_and_resumable(tmp_path, capsys):
    from bench.experiment import missing_cells
    for name in ("development", "paper_ddpg", "plant_change_seeds"):
        assert missing_cells(ROOT / "results" / name)[0] == [], name    # every old record accepted as it is
    copy = tmp_path / "development"
    import shutil
    shutil.copytree(ROOT / "results" / "development", copy, ignore=shutil.ignore_patterns("trajectories"))
    shutil.copytree(ROOT / "results" / "development" / "trajectories", copy / "trajectories")
    res = run_benchmark("standard", copy, cases=["siso"], controllers=["pid"], jobs=1, progress=False)
    assert res == {**res, "ran": 0, "skipped": 3, "failed": [], "changed": 0}   # resumed, nothing rerun
    cfg = json.loads((copy / "config.json").read_text())
    assert len(cfg["unhashed_records"]) == 783 and cfg["code_versions"]["pid"].startswith("src-")
    assert missing_cells(copy)[0] == []
    # a listed old record that changes afterwards is caught
    victim = copy / "cells" / "siso__pid__seed1.json"
    victim.write_text(victim.read_text().replace('"seed": 1', '"seed":1'))
    capsys.readouterr()
    res = run_benchmark("standard", copy, cases=["siso"], controllers=["pid"], jobs=1, progress=False)
    assert res["ran"] == 1 and "changed since it was listed" in capsys.readouterr().err
    assert _record(copy, "siso__pid__seed1")["code_version"] == cfg["code_versions"]["pid"]
    from bench.report import version_line
    from bench.experiment import load_records
    line = version_line(load_records(copy), cfg)
    assert "version unrecorded 2" in line and "come from more than one code version" in line


def test_resuming_after_a_code_change_refuses_or_reruns_and_the_summary_says_which(fake_run, monkeypatch, capsys):
    import bench.versions
    from bench.runfolder import RunFolderError
    real = bench.versions.code_version
    monkeypatch.setattr(bench.versions, "code_version", lambda c: real(c) + ("-new" if c == "pid" else ""))
    before = {p.name: p.read_bytes() for p in (fake_run / "cells").iterdir()}
    with pytest.raises(RunFolderError, match="2 finished cells were made by other code.*pid 2.*--rerun-changed"):
        run_benchmark("quick", fake_run, cases=["siso", "mimo"], jobs=1, progress=False)
    assert {p.name: p.read_bytes() for p in (fake_run / "cells").iterdir()} == before   # nothing touched
    assert main(["run", "--profile", "quick", "--case", "siso", "--case", "mimo", "--out", str(fake_run),
                 "--quiet", "--no-report"]) == 2
    assert "--rerun-changed" in capsys.readouterr().err
    res = run_benchmark("quick", fake_run, cases=["siso"], jobs=1, progress=False, on_change="keep")
    assert res["ran"] == 0 and res["changed"] == 1
    assert main(["report", str(fake_run)]) == 0
    assert "come from more than one code version" not in (fake_run / "summary.md").read_text()
    res = run_benchmark("quick", fake_run, cases=["mimo"], jobs=1, progress=False, on_change="rerun")
    assert res["ran"] == 1 and res["changed"] == 1
    assert _record(fake_run, "mimo__pid__seed0")["code_version"].endswith("-new")
    assert main(["report", str(fake_run)]) == 0
    summary = (fake_run / "summary.md").read_text()
    assert "Code versions of the cells" in summary and "pid `" in summary
    assert "Cells of pid come from more than one code version" in summary


def test_the_code_version_follows_the_family_not_unrelated_files():
    from bench.versions import code_version, source_files
    pid = {p.relative_to(ROOT).as_posix() for p in source_files("pid")}
    assert "controllers/pid/config.py" in pid and "plants/scenarios.py" in pid and "bench/metrics.py" in pid
    assert not any(p.startswith(("controllers/ddpg", "controllers/mpc", "bench/report", "bench/cli")) for p in pid)
    assert "controllers/matmul.py" in {p.relative_to(ROOT).as_posix() for p in source_files("ddpg")}
    assert code_version("pid") != code_version("lmpc") and code_version("lmpc") == code_version("nmpc")


def test_pid_default_change_changes_its_code_version(tmp_path, monkeypatch):
    import bench.versions as v
    from bench.versions import source_files
    src = ROOT / "controllers" / "pid" / "config.py"
    text = src.read_text()
    assert "tau_c_factor: float = 1.0" in text
    copy = tmp_path / "config.py"
    copy.write_text(text.replace("tau_c_factor: float = 1.0", "tau_c_factor: float = 1.5"))
    files = [(v._name(f), f) for f in source_files("pid")]
    same = v._digest(tuple(files))
    assert v.code_version("pid") == "src-" + same
    commented = tmp_path / "commented.py"
    commented.write_text('"""another docstring"""\n# a comment\n' + text.split('"""', 2)[2])
    assert v._digest(tuple((n, commented if f == src else f) for n, f in files)) == same   # comments, docstrings
    assert v._digest(tuple((n, copy if f == src else f) for n, f in files)) != same


@pytest.mark.parametrize("spelling", ["siso/noise-1.0", "siso/noise-01", "siso/noise-1e0", "siso/noise-+1"])
def test_scenario_spellings_are_one_cell_with_one_noise_draw(spelling):
    from bench.experiment import plan_cells
    from bench.profiles import get_profile
    from plants.scenarios import canonical_scenario, make_world, scenario_names
    assert all(canonical_scenario(n) == n for n in scenario_names())     # today's cell ids unchanged
    cells = plan_cells(get_profile("quick"), controllers=["pid"], scenarios=[spelling, "siso/noise-1"])
    assert [c.id for c in cells] == ["siso__pid__seed0", "siso@noise-1__pid__seed0"]
    assert make_world(spelling, 3).noise_seed == make_world("siso/noise-1", 3).noise_seed


@pytest.mark.parametrize("name, why", [("siso/noise-1_0", "lower-case letters"), ("siso/noise-1\n", "lower-case"),
                                       ("siso/mismatch-gain-1e-320", "level 1e-320 outside"), ("siso/noise-1e-320", "below"),
                                       ("plant_change/change-gain-0", "outside"), ("siso/noise-" + "1" * 300, "long"),
                                       ("siso/noise-nan", "not a decimal"), ("plant_change/change-pole-1", "outside")])
def test_bad_scenario_levels_are_refused_before_anything_runs(name, why, tmp_path, capsys):
    out = tmp_path / "r"
    assert main(["run", "--scenario", name, "--profile", "quick", "--controller", "pid", "--out", str(out),
                 "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and why in err, err
    assert not out.exists()


def test_a_ddpg_cache_entry_copied_over_another_seeds_key_is_retrained(tmp_path, capsys):
    cache = tmp_path / "cache"
    controllers.make_controller("ddpg", "siso", cache_dir=str(cache), **DDPG_QUICK).prepare()
    one = controllers.make_controller("ddpg", "siso", cache_dir=str(cache), **{**DDPG_QUICK, "seed": 1})
    rec1 = one.prepare()
    (e0,) = [p for p in cache.glob("*.pt") if "_seed0_" in p.name]
    (e1,) = [p for p in cache.glob("*.pt") if "_seed1_" in p.name]
    e1.write_bytes(e0.read_bytes())                     # seed 0's agent under seed 1's key
    capsys.readouterr()
    again = controllers.make_controller("ddpg", "siso", cache_dir=str(cache), **{**DDPG_QUICK, "seed": 1}).prepare()
    assert "belongs to another key" in again["cache_invalid"] and "moved to" in capsys.readouterr().err
    assert again["learning_curve"] == rec1["learning_curve"]      # seed 1's own agent, trained again


@pytest.mark.parametrize("field", ["info", "learning_curve", "config", "key"])
def test_checkpoint_metadata_edits_are_refused(tmp_path, field):
    import torch
    path = _trained_checkpoint(tmp_path)
    payload = torch.load(path, weights_only=True)
    if field == "info":
        payload["info"]["train_s"] = 1e9                 # would become a metric
    elif field == "learning_curve":
        payload["learning_curve"][0]["return"] = 0.0
    elif field == "config":
        payload["config"]["seed"] = 7
    else:
        payload["key"] = {"training_key": "other"}
    torch.save(payload, path)
    with pytest.raises(ValueError, match="metadata"):
        controllers.make_controller("ddpg", "siso", checkpoint=str(path), **DDPG_QUICK).prepare()


def test_a_failed_checkpoint_save_leaves_no_temporary(tmp_path, monkeypatch):
    import torch
    from controllers.ddpg.checkpoint import save_checkpoint

    def full_disk(obj, f, *a, **k):
        Path(f).write_bytes(b"partial")
        raise OSError(28, "No space left on device")
    monkeypatch.setattr(torch, "save", full_disk)
    with pytest.raises(OSError):
        save_checkpoint(str(tmp_path / "a.pt"), agent_state={}, config={}, case="siso", scaling={})
    assert not list(tmp_path.iterdir())


def test_a_killed_worker_is_a_failed_cell_and_the_run_goes_on(tmp_path, monkeypatch):
    import fakes
    for k, e in list(controllers.REGISTRY.items()):
        fake = "fakes:FakeFixedPI" if e.deterministic else "fakes:FakePI"
        monkeypatch.setitem(controllers.REGISTRY, k, dataclasses.replace(e, target=fake))
    real = fakes.FakeFixedPI.prepare

    def oom(self, progress=False):
        if self.plant.name == "distillation":
            os.kill(os.getpid(), signal.SIGKILL)        # as the out-of-memory killer would
        return real(self, progress)
    monkeypatch.setattr(fakes.FakeFixedPI, "prepare", oom)
    out = tmp_path / "run"
    res = run_benchmark("quick", out, cases=["siso", "mimo", "hvac"], controllers=["pid", "lmpc"], jobs=2,
                        progress=False)
    assert sorted(res["failed"]) == ["mimo__lmpc__seed0", "mimo__pid__seed0"] and res["ran"] == 4
    err = (out / "errors" / "mimo__pid__seed0.txt").read_text()
    assert "SIGKILL" in err and "died" in err
    assert not (out / ".workers").exists()


def test_an_unreachable_ray_address_is_one_line_within_seconds(tmp_path, capsys):
    pytest.importorskip("ray")
    t0 = time.perf_counter()
    assert main(["run", "--profile", "quick", "--case", "siso", "--controller", "pid", "--executor", "ray",
                 "--address", "127.0.0.1:1", "--out", str(tmp_path / "r"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert time.perf_counter() - t0 < 30 and len(err.splitlines()) == 1 and "no Ray cluster reachable" in err


SLOW = '''
import time
from dataclasses import dataclass
import numpy as np
from controllers.base import Controller


@dataclass
class SlowConfig:
    seed: int = 0


class SlowP(Controller):
    name = "slow_p"
    config_class = SlowConfig
    deterministic = True

    def prepare(self, progress=False):
        time.sleep(120)
        return {}

    def act(self, m):
        return 0.5 * (self.plant.u_min + self.plant.u_max)
'''


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_sigterm_or_sigint_to_the_driver_stops_at_once_and_names_the_running_cells(tmp_path, sig):
    (tmp_path / "slow_ctrl.py").write_text(SLOW)
    env = {**os.environ, "PYTHONPATH": f"{ROOT}{os.pathsep}{tmp_path}"}
    out = tmp_path / "run"
    p = subprocess.Popen([sys.executable, "-m", "bench", "run", "--profile", "quick", "--controller",
                          "slow_ctrl:SlowP", "--case", "siso", "--case", "mimo", "--case", "hvac", "--jobs", "2",
                          "--out", str(out), "--quiet", "--no-report"], cwd=ROOT, env=env,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 60
    while time.time() < deadline and len(list((out / ".workers").glob("*.json"))) < 2:
        time.sleep(0.2)
    kids = _children(p.pid)
    t0 = time.perf_counter()
    p.send_signal(sig)                                   # the driver alone, not its process group
    _, err = p.communicate(timeout=60)
    assert time.perf_counter() - t0 < 10, err
    assert p.returncode == 130 and "interrupted: 2 running cells stopped" in err and "1 queued" in err, err
    time.sleep(0.5)
    assert not [k for k in kids if _alive(k)]


@pytest.mark.parametrize("content", ["[]", "null", '"text"', '{"cells": 3}', '{"cells": [["siso"]]}',
                                     '{"external_controllers": {"x": 1}}'])
@pytest.mark.parametrize("command", ["run", "report", "check", "paper"])
def test_a_config_json_of_the_wrong_shape_is_one_line(fake_run, content, command, capsys, tmp_path):
    (fake_run / "config.json").write_text(content)
    argv = {"run": ["run", "--profile", "quick", "--case", "siso", "--out", str(fake_run), "--quiet"],
            "report": ["report", str(fake_run)], "check": ["check", str(fake_run)],
            "paper": ["paper", str(fake_run), "--out", str(tmp_path / "paper")]}[command]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "config.json" in err, err


def test_an_edited_config_json_is_caught_by_its_checksum(fake_run, capsys):
    cfg = json.loads((fake_run / "config.json").read_text())
    cfg["profile_description"] = "edited"
    (fake_run / "config.json").write_text(json.dumps(cfg))
    assert main(["report", str(fake_run)]) == 2
    assert "does not match its checksum" in capsys.readouterr().err


@pytest.mark.parametrize("how", ["stray", "flip"])
def test_figures_read_finished_cells_not_the_trajectories_folder(fake_run, how):
    traj = fake_run / "trajectories"
    if how == "stray":
        (traj / "siso__ghost__seed0.npz").write_bytes(b"not a trajectory")
        (traj / "siso__pid__seed9.npz").write_bytes((traj / "siso__pid__seed0.npz").read_bytes()[:100])
    else:
        _break(traj / "siso__pid__seed0.npz", "flip")
    assert main(["report", str(fake_run)]) == 0


def test_a_user_controller_whose_module_is_gone_is_reported_by_name(tmp_path, capsys):
    (tmp_path / "gone_ctrl.py").write_text(SLOW.replace("time.sleep(120)", "pass").replace("slow_p", "gone_p"))
    sys.path.insert(0, str(tmp_path))
    try:
        out = tmp_path / "run"
        assert main(["run", "--profile", "quick", "--controller", "gone_ctrl:SlowP", "--case", "siso",
                     "--out", str(out), "--quiet"]) == 0
    finally:
        sys.path.remove(str(tmp_path))
    (tmp_path / "gone_ctrl.py").unlink()
    sys.modules.pop("gone_ctrl", None)
    controllers.REGISTRY.pop("gone_p", None)
    assert main(["report", str(out)]) == 0
    assert "gone_p" in (out / "summary.md").read_text()


def test_unwritable_outputs_are_one_line_before_any_work(fake_run, tmp_path, capsys):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        if os.access(ro, os.W_OK):
            pytest.skip("running as a user who can write a read-only folder")
        assert main(["paper", str(fake_run), "--out", str(ro / "paper")]) == 2
        assert "--out" in capsys.readouterr().err
        fake_run.chmod(0o555)
        try:
            assert main(["report", str(fake_run)]) == 2
            assert "not writable" in capsys.readouterr().err
        finally:
            fake_run.chmod(0o755)
    finally:
        ro.chmod(0o755)


def test_too_long_output_paths_are_one_line(fake_run, capsys):
    assert main(["run", "--profile", "quick", "--case", "siso", "--out", "x" * 300, "--quiet"]) == 2
    assert main(["paper", str(fake_run), "--out", "y" * 300]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all("too long" in line for line in err)


def test_a_file_system_error_during_a_command_is_one_line_naming_the_path(fake_run, monkeypatch, capsys):
    import bench.report

    def full(*a, **k):
        raise OSError(28, "No space left on device", str(fake_run / "summary.md"))
    monkeypatch.setattr(bench.report, "atomic_write_text", full)
    assert main(["report", str(fake_run)]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "summary.md: No space left on device" in err


def test_a_full_disk_keeps_the_failed_cells_traceback_on_stderr(fake_run, monkeypatch, capsys):
    import bench.experiment
    import fakes
    (fake_run / "cells" / "siso__pid__seed0.json").unlink()

    def boom(self, m):
        raise RuntimeError("solver exploded")

    real = bench.experiment.atomic_write_text

    def full(path, text):
        if Path(path).parent.name == "errors":
            raise OSError(28, "No space left on device", str(path))
        real(path, text)
    monkeypatch.setattr(fakes.FakeFixedPI, "act", boom)
    monkeypatch.setattr(bench.experiment, "atomic_write_text", full)
    res = run_benchmark("quick", fake_run, cases=["siso"], controllers=["pid"], jobs=1, progress=False)
    err = capsys.readouterr().err
    assert res["failed"] == ["siso__pid__seed0"] and "solver exploded" in err and "No space left" in err


def test_an_explicit_budget_scale_of_1_is_the_folder_without_it(fake_run):
    assert main(["run", "--profile", "quick", "--case", "siso", "--case", "mimo", "--out", str(fake_run),
                 "--budget-scale", "1", "--quiet", "--no-report"]) == 0


def test_interrupted_check_does_not_say_resume(monkeypatch, capsys):
    import bench.cli

    def interrupted(*a, **k):
        raise KeyboardInterrupt
    monkeypatch.setattr(bench.cli, "run_check_selection", interrupted)
    assert main(["check"]) == 130
    err = capsys.readouterr().err
    assert "resume" not in err and "scratch" in err
