"""Slow learning checks of the DDPG controller (opt-in: ``python -m pytest -m slow tests/test_ddpg_learning.py``).

Standard profile, 3 seeds per case, each trained on the case's training episodes only and then
evaluated on the fixed scenario through the bench's runner:
  * siso, mimo, hvac: the evaluation ``offset`` averaged over seeds is within 2ε; the IQM of
    ``iae_norm`` with a 95 % bootstrap interval is printed (``-s`` shows it);
  * plant_change (online from scratch and pretrained on siso): ``t_learn`` and ``t_recover`` are
    printed beside the paper's ≈ 2700 s and ≈ 1500 s.
Each (case, seed) trains for ≈ 1.5 (siso) to ≈ 17 min (mimo) on one thread.
"""
from __future__ import annotations

import numpy as np
import pytest

import plants
from bench.metrics import compute_metrics
from bench.runner import run_closed_loop
from controllers import make_controller

pytestmark = pytest.mark.slow
SEEDS = (0, 1, 2)


@pytest.fixture(autouse=True)
def _opt_in(request):
    """Opt-in even without the project's ``-m 'not slow'`` default: run only when ``-m`` selects slow."""
    expr = request.config.getoption("-m") or ""
    if "slow" not in expr or "not slow" in expr:
        pytest.skip("slow learning test: opt in with -m slow")


def _iqm_ci(x: np.ndarray, n_boot: int = 2000, seed: int = 0) -> tuple[float, float, float]:
    def iqm(v: np.ndarray) -> float:
        v = np.sort(v)
        k = len(v) // 4
        return float(np.mean(v[k:len(v) - k])) if len(v) >= 4 else float(np.mean(v))
    rng = np.random.default_rng(seed)
    boots = [iqm(rng.choice(x, size=len(x), replace=True)) for _ in range(n_boot)]
    return iqm(x), float(np.percentile(boots, 2.5)), float(np.percentile(boots, 97.5))


def _run(case_name: str, seed: int, **cfg) -> tuple[dict, dict]:
    case = plants.make_case(case_name, seed=seed)
    ctrl = make_controller("ddpg", case, profile="standard", seed=seed, **cfg)
    info = ctrl.prepare()
    m = compute_metrics(run_closed_loop(case, ctrl, seed=seed))
    return info, m


#: Committed standard run (``results/development``), offset/ε for seeds 0–2: siso 1.54 (mean);
#: mimo 0.62, 0.92, 0.47 (mean 0.67; actions along the singular directions of the nominal
#: steady-state gain, critic Adam rate 1e−3, minibatch 256, checkpoint selection on training
#: episodes, γ = 0.95, input clip).  With per-input actions and the same profile mimo missed:
#: 2.24, 4.68, 4.22 (the input error lay along the plant's low-gain direction); with minibatch 128
#: 5.30, 3.17, 4.31; Table 1's critic rate and minibatch with σ annealed 0.2 → 0.02 3.93, 6.99, 6.35;
#: 60 000 steps with constant σ 25.0, 30.2, 16.0; without the input clip the critic diverged
#: (Q(s, μ(s)) +800…+2000 against returns −370…−730).  hvac (250 000 steps, annealed σ): 2.03,
#: 0.84, 1.52 (mean 1.46ε).


@pytest.mark.parametrize("case_name", [
    "siso",
    "mimo",
    "hvac",
])
def test_standard_profile_learns(case_name):
    eps = float(np.max(plants.make_case(case_name).eps))
    rows = []
    for seed in SEEDS:
        info, m = _run(case_name, seed)
        rows.append((seed, info["train_steps"], info["train_s"], m["iae_norm"], m["offset"], m["offset_over_eps"]))
        print(f"{case_name} seed {seed}: steps {info['train_steps']} in {info['train_s']:.0f} s, "
              f"iae_norm {m['iae_norm']:.3f}, offset {m['offset']:.4f} ({m['offset_over_eps']:.2f} ε)")
    iae = np.array([r[3] for r in rows])
    q, lo, hi = _iqm_ci(iae)
    print(f"{case_name}: iae_norm IQM {q:.3f} [95 % CI {lo:.3f}, {hi:.3f}]")
    mean_offset = float(np.mean([r[4] for r in rows]))
    assert mean_offset <= 2 * eps, f"{case_name}: mean offset {mean_offset:.4f} > 2ε = {2 * eps}"


@pytest.mark.parametrize("variant", ["online", "pretrained"])
def test_plant_change_reports_learning_times(variant):
    for seed in SEEDS:
        info, m = _run("plant_change", seed, variant=variant)
        print(f"plant_change {variant} seed {seed}: t_learn {m['t_learn']:.0f} s (paper ≈ 2700 s), "
              f"t_recover {m['t_recover']:.0f} s (paper ≈ 1500 s), offset {m['offset']:.4f}")
        assert np.isfinite(m["iae"])
