"""DDPG controller: equations, mechanisms, fast == autograd, checkpoints, closed loop (fast, ≤ ~60 s)."""
from __future__ import annotations

import copy
import dataclasses

import numpy as np
import pytest
import torch

import plants
from bench.metrics import compute_metrics
from bench.runner import run_closed_loop
from controllers import make_controller
from controllers.base import Measurement
from controllers.ddpg import CASE_PROFILES, PROFILES, DDPGConfig, DDPGController, changes_from_table1
from controllers.ddpg.agent import DDPGAgent, LearningSwitch, NumpyPolicy, Scaling
from controllers.ddpg.checkpoint import load_checkpoint
from controllers.ddpg.config import BOOKKEEPING
from controllers.ddpg.fast import FastDDPG
from controllers.ddpg.networks import Batch, ReferenceDDPG, fold_policy, invert_gradients, soft_update_
from controllers.ddpg.replay import ReplayMemory

torch.set_num_threads(1)


def _batch(gen: torch.Generator, ns: int, nu: int, B: int = 32, dtype=torch.float64) -> Batch:
    return Batch(s=torch.randn(B, ns, generator=gen, dtype=dtype),
                 a=torch.rand(B, nu, generator=gen, dtype=dtype) * 2.4 - 1.2,   # some outside ±1
                 r=torch.randn(B, 1, generator=gen, dtype=dtype),
                 s2=torch.randn(B, ns, generator=gen, dtype=dtype))


def _policy(learner, sc: Scaling) -> NumpyPolicy:
    return NumpyPolicy(fold_policy(learner.actor_params(), learner.cfg.bn_eps, sc), sc)


def _trained_fast(sc: Scaling, updates: int = 20) -> FastDDPG:
    """A fast learner whose weights and running statistics moved away from their initial values."""
    fast = FastDDPG(sc.ns, sc.nu, DDPGConfig(seed=0), torch.Generator().manual_seed(0))
    gen = torch.Generator().manual_seed(1)
    for _ in range(updates):
        fast.update(Batch(*(torch.randn(32, n, generator=gen) for n in (sc.ns, sc.nu, 1, sc.ns))))
    return fast


def _pair(ns: int = 3, nu: int = 2, dtype=torch.float64, **cfg):
    cfg = DDPGConfig(**cfg)
    ref = ReferenceDDPG(ns, nu, cfg, torch.Generator().manual_seed(0), dtype)
    fast = FastDDPG(ns, nu, cfg, torch.Generator().manual_seed(0), dtype)
    return cfg, ref, fast


# --- eq. 21 -----------------------------------------------------------------------------------

def test_eq21_hand_computed_normalised_bounds():
    p = torch.tensor([-1.0, -0.5, 0.0, 0.5, 1.0, -1.0, 1.5, -1.5])
    g = torch.tensor([2.0, 2.0, -1.0, -1.0, 3.0, -4.0, 1.0, -2.0])
    # increase → ×(1 − p)/2, decrease → ×(p + 1)/2
    expected = torch.tensor([2.0 * 1.0,     # at p_min, increasing: full gradient
                             2.0 * 0.75,    # inside
                             -1.0 * 0.5,    # inside, decreasing
                             -1.0 * 0.75,
                             0.0,           # at p_max, increasing: suppressed
                             0.0,           # at p_min, decreasing: suppressed
                             1.0 * -0.25,   # beyond p_max: inverted (pushes back inside)
                             -2.0 * -0.25])  # beyond p_min: inverted
    assert torch.allclose(invert_gradients(g, p), expected)


def test_eq21_hand_computed_physical_bounds():
    # steam flow bounds [0, 100]: p = 25 with an increasing gradient 4 → 4·75/100 = 3;
    # p = 25 with a decreasing gradient −4 → −4·25/100 = −1; p = 100 increasing → 0
    out = invert_gradients(torch.tensor([4.0, -4.0, 5.0]), torch.tensor([25.0, 25.0, 100.0]), 0.0, 100.0)
    assert torch.allclose(out, torch.tensor([3.0, -1.0, 0.0]))


def test_eq21_fast_identity_matches_definition():
    # fast.py uses ∇·(1 ∓ p)/2 = (∇ − |∇|·p)/2 for bounds ±1
    gen = torch.Generator().manual_seed(3)
    g, p = torch.randn(1000, generator=gen), torch.randn(1000, generator=gen) * 1.5
    assert torch.allclose(invert_gradients(g, p), (g - g.abs() * p) / 2, atol=1e-7)


# --- fast == autograd reference ---------------------------------------------------------------

@pytest.mark.parametrize("ns,nu", [(2, 1), (4, 2), (5, 1)])
def test_fast_update_equals_autograd_reference(ns, nu):
    cfg, ref, fast = _pair(ns, nu, actor_lr=1e-3, critic_lr=1e-3, tau=0.05, bn_momentum=0.1)
    gen = torch.Generator().manual_seed(1)
    for _ in range(4):
        b = _batch(gen, ns, nu)
        ref.update(b)
        fast.update(b)
    # gradients of the last update
    grads = {"actor": {k: p.grad for k, p in ref.actor.named_parameters()},
             "critic": {k: p.grad for k, p in ref.critic.named_parameters()}}
    fg = fast._dump(fast.G, "actor"), fast._dump(fast.G, "critic")
    for net, fgrad in zip(("actor", "critic"), fg):
        for k, v in grads[net].items():
            assert torch.allclose(fgrad[k], v, rtol=1e-5, atol=1e-9), (net, k)
    # parameters, running statistics and targets after 4 updates
    for target in (False, True):
        st = fast.state_modules(target=target)
        for net, mod in (("actor", ref.actor_t if target else ref.actor), ("critic", ref.critic_t if target else ref.critic)):
            for k, v in mod.state_dict().items():
                if k.endswith("num_batches_tracked"):
                    continue
                assert torch.allclose(st[net][k], v, rtol=1e-5, atol=1e-9), (target, net, k)


def test_fast_update_is_bitwise_independent_of_memory_layout():
    # the kernels are compiled per array layout; the rounding must not depend on it
    cfg = DDPGConfig()
    gen = torch.Generator().manual_seed(3)
    rows = torch.randn(6, 32, 2 * 2 + 1 + 1, generator=gen)
    a, b = (FastDDPG(2, 1, cfg, torch.Generator().manual_seed(0)) for _ in range(2))
    for x in rows:                                  # strided views (as replay.sample) vs contiguous copies
        a.update(Batch(s=x[:, :2], a=x[:, 2:3], r=x[:, 3:4], s2=x[:, 4:]))
        b.update(Batch(*(t.contiguous() for t in (x[:, :2], x[:, 2:3], x[:, 3:4], x[:, 4:]))))
    assert torch.equal(a.theta, b.theta) and torch.equal(a.theta_t, b.theta_t)


_COLD_WARM = """
import hashlib
from controllers.ddpg.networks import setup_torch
setup_torch()
import plants
from controllers import make_controller
c = make_controller("ddpg", plants.make_case("mimo", seed=0), profile="quick", seed=0, train_steps=600)
c.prepare()
print(hashlib.sha256(c.agent.learner.theta.numpy().tobytes()).hexdigest())
"""


def test_training_is_identical_with_a_cold_and_a_warm_numba_cache(tmp_path):
    # with fastmath kernels a run that compiled them gave other numbers than one that loaded them
    # from numba's cache (CI's first run failed the regression check on it)
    import os
    import subprocess
    import sys
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba")}
    runs = [subprocess.run([sys.executable, "-c", _COLD_WARM], env=env, capture_output=True, text=True,
                           timeout=300) for _ in range(2)]
    for r in runs:
        assert r.returncode == 0, r.stderr[-2000:]
    assert runs[0].stdout.split()[-1] == runs[1].stdout.split()[-1]


def test_training_is_identical_with_256_and_512_bit_vectors(tmp_path):
    # kernels._wide_vectors compiles with 512-bit vectors on an AVX-512 CPU: a speed setting that
    # must not change a bit (without re-association the vector width cannot change a rounding)
    import os
    import subprocess
    import sys
    import llvmlite.binding as ll
    if not ll.get_host_cpu_features().get("avx512f", False):
        pytest.skip("no AVX-512: the kernels are compiled with the default width only")
    narrow = ll.get_host_cpu_features().flatten()
    out = []
    script = _COLD_WARM + "import os\nprint(os.environ.get('NUMBA_CPU_FEATURES', '').endswith('-prefer-256-bit'))\n"
    for features in (None, narrow):
        env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CPU_FEATURES", "NUMBA_CPU_NAME")}
        env["NUMBA_CACHE_DIR"] = str(tmp_path / f"numba{len(out)}")
        if features is not None:
            env["NUMBA_CPU_FEATURES"] = features
        r = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, r.stderr[-2000:]
        out.append(r.stdout.split()[-2:])
    assert out[0][1] == "True" and out[1][1] == "False"   # wide by default, narrow when the user says so
    assert out[0][0] == out[1][0]


def test_fast_update_equals_reference_float32():
    cfg, ref, fast = _pair(2, 1, dtype=torch.float32)
    gen = torch.Generator().manual_seed(2)
    for _ in range(3):
        b = _batch(gen, 2, 1, dtype=torch.float32)
        ref.update(b)
        fast.update(b)
    st = fast.state_modules()
    for k, v in ref.critic.state_dict().items():
        if not k.endswith("num_batches_tracked"):
            assert torch.allclose(st["critic"][k], v, atol=1e-5), k


# --- target networks, soft update --------------------------------------------------------------

def test_critic_target_uses_target_networks():
    cfg, ref, fast = _pair(2, 1, gamma=0.9)
    K = 7.0
    with torch.no_grad():   # target critic ≡ K; the online critic differs
        ref.critic_t.l3.weight.zero_()
        ref.critic_t.l3.bias.fill_(K)
        ref.critic.l3.bias.fill_(-3.0)
        ref.actor_t.l3.bias.fill_(0.9)   # and the target actor differs from the online actor
    fast.load_modules(ref.actor, ref.critic, ref.actor_t, ref.critic_t)
    b = _batch(torch.Generator().manual_seed(4), 2, 1)
    with torch.no_grad():
        q = ref.critic(b.s, b.a, bn="batch")
    expected_bias_grad = float((2 * (q - (b.r[:, 0] + cfg.gamma * K))).mean())
    ref.update(b)
    fast.update(b)
    assert ref.critic.l3.bias.grad.item() == pytest.approx(expected_bias_grad, rel=1e-9)
    assert fast.G["critic.l3.wt"][-1, 0].item() == pytest.approx(expected_bias_grad, rel=1e-9)


def test_soft_update_moves_parameters_by_exactly_tau():
    cfg, ref, fast = _pair(2, 1, tau=0.01, actor_lr=1e-2, critic_lr=1e-2)
    before_t = fast.theta_t.clone()
    fast.update(_batch(torch.Generator().manual_seed(5), 2, 1))
    after, after_t = fast.theta, fast.theta_t
    assert torch.allclose(after_t, before_t + cfg.tau * (after - before_t), rtol=0, atol=1e-14)
    assert not torch.allclose(after, before_t)            # the online weights did move
    # the reference's soft update, module by module
    online = {k: v.clone() for k, v in ref.critic.state_dict().items()}
    with torch.no_grad():
        for p in ref.critic.parameters():
            p.add_(1.0)
    t_before = {k: v.clone() for k, v in ref.critic_t.state_dict().items()}
    soft_update_(ref.critic_t, ref.critic, 0.25)
    for k, v in ref.critic_t.state_dict().items():
        if v.is_floating_point():
            o = ref.critic.state_dict()[k]
            assert torch.allclose(v, t_before[k] + 0.25 * (o - t_before[k]), atol=1e-14), k
    del online


# --- §8.5 replay filter, §8.6 learning switch, §8.7 noise -------------------------------------

def test_replay_filter_drops_repeated_steady_state_tuples():
    rm = ReplayMemory(100, 2, 1, torch.Generator().manual_seed(0), filter_tol=1e-6)
    s = np.array([0.2, 0.2])
    a = np.array([0.1])
    assert rm.add(s, a, 1.0, s)            # first steady-state tuple is kept
    assert not rm.add(s, a, 1.0, s)        # the same again: dropped
    assert not rm.add(s + 1e-8, a, 1.0, s + 1e-8)
    assert rm.add(s, a + 0.01, 1.0, s)     # a different action: kept
    assert rm.add(s, a + 0.01, 0.0, s)     # a different reward: kept
    moving = np.array([0.3, 0.2])
    assert rm.add(s, a, -1.0, moving)      # not at steady state: kept ...
    assert rm.add(s, a, -1.0, moving)      # ... even when repeated
    assert len(rm) == 5 and rm.n_filtered == 2
    off = ReplayMemory(100, 2, 1, torch.Generator().manual_seed(0), filter_tol=None)
    assert off.add(s, a, 1.0, s) and off.add(s, a, 1.0, s)


def test_learning_switch_turns_off_when_tracking_and_back_on():
    eps = np.array([0.1])
    sw = LearningSwitch(eps, window=10, off=0.5, on=3.0, min_steps=20)
    ysp = np.array([2.0])
    for _ in range(15):                                   # tracking, but fewer than min_steps
        assert sw.update(np.array([2.01]), ysp)
    for _ in range(4):
        assert sw.update(np.array([2.01]), ysp)
    assert not sw.update(np.array([2.01]), ysp)           # 20 learning steps, mean |e|/ε = 0.1 < 0.5
    assert sw.toggles == [(20, False)]
    for _ in range(3):                                    # a disturbance: mean rises ...
        sw.update(np.array([2.5]), ysp)
    assert not sw.learning                                # ... but not yet above 3ε on average
    for _ in range(10):
        sw.update(np.array([2.5]), ysp)
    assert sw.learning and sw.toggles[-1][1] is True
    # a large error from the start never turns learning off
    sw2 = LearningSwitch(eps, window=5, off=0.5, on=3.0)
    assert all(sw2.update(np.array([3.0]), ysp) for _ in range(50))


def test_learning_switch_statistics_mean_vs_abs():
    """"mean" (running mean of the output against the setpoint) lets zero-mean exploration noise
    average out; "abs" (running mean of |e|) does not."""
    eps, ysp = np.array([0.1]), np.array([2.0])
    noisy = ysp + 0.15 * np.array([1.0, -1.0] * 50)           # |e| = 1.5ε every step, mean e = 0
    sw_mean = LearningSwitch(eps, window=20, off=0.5, on=3.0, statistic="mean")
    sw_abs = LearningSwitch(eps, window=20, off=0.5, on=3.0, statistic="abs")
    for y in noisy:
        sw_mean.update(np.array([y]), ysp)
        sw_abs.update(np.array([y]), ysp)
    assert not sw_mean.learning and sw_abs.learning
    assert sw_mean.toggles[0] == (20, False)
    with pytest.raises(ValueError, match="statistic"):
        LearningSwitch(eps, 10, 0.5, 3.0, statistic="median")


def _switched_off(**kw) -> LearningSwitch:
    """A switch (ε = 0.1, window 20) that has turned learning off after tracking."""
    sw = LearningSwitch(np.array([0.1]), window=20, off=0.5, on=3.0, min_steps=20, **kw)
    for _ in range(40):
        sw.update(np.array([2.0]), np.array([2.0]))
    assert not sw.learning and sw.toggles == [(20, False)]
    return sw


def test_learning_switch_persistent_offset_turns_learning_back_on():
    """Issue 17: a policy whose error settles at 2.7ε (below the 3ε large-error rule) — the large-error
    rule alone never resumes learning; the persistent-offset rule does, within its window."""
    ysp, held = np.array([2.0]), np.array([2.27])
    old = _switched_off()
    for _ in range(2000):
        old.update(held, ysp)
    assert not old.learning and old.mean_abs == pytest.approx(2.7)      # the bug: stuck off at 2.7ε
    for window in (50, 100):
        sw = _switched_off(persist_on=1.0, persist_window=window)
        steps = next(k for k in range(1, 10 * window) if sw.update(held, ysp))
        assert steps <= window and sw.toggles[-1] == (40 + steps, True) and sw.reasons[-1] == "persistent"
    # an offset appearing right after the switch-off: on once the window (counted from the off) is full
    sw = LearningSwitch(np.array([0.1]), window=20, off=0.5, on=3.0, min_steps=20, persist_on=1.0, persist_window=30)
    for _ in range(20):
        sw.update(ysp, ysp)
    assert not sw.learning
    steps = next(k for k in range(1, 300) if sw.update(held, ysp))
    assert steps == 30


def test_learning_switch_persist_outside_catches_a_cycle_through_the_band_edge():
    """Issue 17: a period-2 cycle at 1.1ε / 0.1ε (mean |e| 0.6ε, below the 1ε mean rule, but every
    other step outside ε, so never 50 steps within ε) stays off under the mean rule alone; with
    ``persist_outside=0.5`` it turns learning back on when the window is full."""
    ysp = np.array([2.0])
    cycle = (np.array([2.11]), np.array([2.01]))
    old = _switched_off(persist_on=1.0, persist_window=100)
    for k in range(2000):
        old.update(cycle[k % 2], ysp)
    assert not old.learning and old.toggles == [(20, False)]
    sw = _switched_off(persist_on=1.0, persist_window=100, persist_outside=0.5)
    steps = next(k for k in range(1, 1000) if sw.update(cycle[k % 2], ysp))
    assert steps == 100 and sw.reasons[-1] == "persistent"
    # a quarter of the steps outside ε is not a persistent offset at 0.5
    sw = _switched_off(persist_on=1.0, persist_window=100, persist_outside=0.5)
    for k in range(2000):
        assert not sw.update(cycle[0] if k % 4 == 0 else ysp, ysp)
    # sensor noise of std 0.8ε around the setpoint (≈ 21 % of the steps outside ε) does not either
    rng = np.random.default_rng(1)
    sw = _switched_off(persist_on=1.0, persist_window=100, persist_outside=0.5)
    for _ in range(5000):
        assert not sw.update(ysp + rng.normal(0.0, 0.08, 1), ysp)
    for bad in (0.0, 1.5):
        with pytest.raises(ValueError, match="persist_outside"):
            LearningSwitch(np.array([0.1]), 10, 0.5, 3.0, persist_on=1.0, persist_outside=bad)
    with pytest.raises(ValueError, match="persist_outside"):
        LearningSwitch(np.array([0.1]), 10, 0.5, 3.0, persist_outside=0.5)
    with pytest.raises(ValueError, match="switch_persist_outside"):
        DDPGConfig(switch_persist_outside=0.5)


def test_learning_switch_noise_inside_eps_does_not_turn_learning_on():
    rng = np.random.default_rng(0)
    ysp = np.array([2.0])
    for window in (50, 100):
        sw = _switched_off(persist_on=1.0, persist_window=window)
        for _ in range(20 * window):
            assert not sw.update(ysp + rng.uniform(-0.08, 0.08, 1), ysp)    # |e| ≤ 0.8ε
        assert sw.toggles == [(20, False)]
    # the large-error rule still works beside it, and the persistent rule is not needed for it
    sw = _switched_off(persist_on=1.0, persist_window=1000)
    steps = next(k for k in range(1, 100) if sw.update(np.array([2.5]), ysp))
    assert sw.reasons[-1] == "large" and steps < 20
    with pytest.raises(ValueError, match="persist_window"):
        LearningSwitch(np.array([0.1]), 10, 0.5, 3.0, persist_window=0)


def test_learning_switch_min_on_steps_prevents_flicker():
    """An error of alternating sign hovering at the large-error threshold (|e| ≈ 3ε, running mean of
    e ≈ 0): learning turns on and off again the next step; ``min_on_steps`` keeps each learning
    period at least that long."""
    ysp = np.array([2.0])

    def run(min_on):
        rng = np.random.default_rng(1)
        sw = LearningSwitch(np.array([0.1]), window=10, off=0.5, on=3.0, min_steps=10, min_on_steps=min_on)
        for _ in range(10):
            sw.update(ysp, ysp)
        assert not sw.learning
        for k in range(1000):
            sw.update(ysp + (1 if k % 2 else -1) * rng.uniform(0.29, 0.31, 1), ysp)
        return sw

    free, held = run(0), run(50)
    periods = lambda sw: [t_off - t_on for (t_on, on), (t_off, _) in zip(sw.toggles[1:], sw.toggles[2:]) if on]
    assert min(periods(free)) == 1 and len(free.toggles) > 50                 # flicker
    assert periods(held) and min(periods(held)) >= 50 and len(held.toggles) < len(free.toggles) / 4


def test_learning_switch_probe_tests_the_deterministic_policy():
    """With exploration noise of ±10ε the running mean never falls below 0.5ε; a probe stops
    learning every ``probe_every`` learning steps, and only the persistent rule decides at the end
    of its window: a tracking policy stays off, one with an offset of 2ε resumes."""
    rng = np.random.default_rng(3)
    ysp = np.array([2.0])
    noisy = lambda: ysp + 0.1 * (5.0 + 5.0 * rng.uniform(0, 1, 1))        # 5–10ε, never averages out
    plain = LearningSwitch(np.array([0.1]), window=20, off=0.5, on=3.0, min_steps=20, persist_on=1.0,
                           persist_window=30)
    for _ in range(500):
        assert plain.update(noisy(), ysp)
    for policy_error, stays_off in ((0.0, True), (0.2, False)):
        sw = LearningSwitch(np.array([0.1]), window=20, off=0.5, on=3.0, min_steps=20, persist_on=1.0,
                            persist_window=30, probe_every=100)
        for _ in range(100):
            sw.update(noisy(), ysp)           # learning, noise on
        assert not sw.learning and sw.toggles == [(100, False)] and sw.reasons == ["probe"]
        for k in range(1, 31):                # noise off: the policy's own error
            sw.update(ysp + policy_error, ysp)
            if k < 30:
                assert not sw.learning        # the large-error rule does not see the noisy steps before it
        assert sw.learning != stays_off
        assert sw.probes_done == 1 and sw.last_probe == pytest.approx(policy_error / 0.1)
        if not stays_off:
            assert sw.toggles[-1] == (130, True) and sw.reasons[-1] == "persistent"
        else:
            for _ in range(200):              # the probe passed: off as after any switch-off
                assert not sw.update(ysp, ysp)
            steps = next(k for k in range(1, 20) if sw.update(ysp + 1.0, ysp))   # a new error turns it on:
            assert steps == 4 and sw.reasons[-1] == "persistent"                # 4·10ε/30 > 1ε
    with pytest.raises(ValueError, match="probe_every"):
        LearningSwitch(np.array([0.1]), 10, 0.5, 3.0, probe_every=100)


def test_learning_switch_probe_after_off_waits_for_the_first_switch_off():
    """With ``probe_after_off`` no probe interrupts the first learning phase (noise of 5–10ε: the
    running mean never falls below 0.5ε); once learning has turned off and back on, probes run
    every ``probe_every`` learning steps as without the option."""
    rng = np.random.default_rng(3)
    ysp = np.array([2.0])
    noisy = lambda: ysp + 0.1 * (5.0 + 5.0 * rng.uniform(0, 1, 1))
    sw = LearningSwitch(np.array([0.1]), window=20, off=0.5, on=3.0, min_steps=20, persist_on=1.0,
                        persist_window=30, probe_every=100, probe_after_off=True)
    for _ in range(500):
        assert sw.update(noisy(), ysp)           # no probe before a first switch-off
    for _ in range(20):
        sw.update(ysp, ysp)                      # tracking: off by the §8.6 rule
    assert not sw.learning and sw.reasons == ["off"]
    k = next(k for k in range(1, 50) if sw.update(ysp + 1.0, ysp))     # an offset of 10ε: back on
    assert sw.reasons[-1] == "large" and k < 10
    for _ in range(100):
        sw.update(noisy(), ysp)
    assert not sw.learning and sw.reasons[-1] == "probe"                # probes resume with re-learning


def test_learning_switch_probe_abort_ends_a_clearly_failing_probe_early():
    """A probe whose policy error is 5ε (above the 3ε large-error rule): with probe_abort = 20 learning
    resumes after 20 probe steps; without it only at the end of the 30-step window; a
    probe with a small error is not cut short."""
    ysp = np.array([2.0])
    for abort, resume_at, reason in ((20, 120, "large"), (None, 130, "large")):
        sw = LearningSwitch(np.array([0.1]), window=20, off=0.5, on=3.0, min_steps=20, persist_on=1.0,
                            persist_window=30, probe_every=100, probe_abort=abort)
        for _ in range(100):
            sw.update(ysp + 0.8, ysp)            # learning (8ε: noise and a poor policy)
        assert sw.toggles == [(100, False)] and sw.reasons == ["probe"]
        steps = next(k for k in range(1, 100) if sw.update(ysp + 0.5, ysp))
        assert 100 + steps == resume_at and sw.reasons[-1] == reason
        assert sw.probes_done == 1 and sw.last_probe > 3.0        # an aborted probe is recorded too
    sw = LearningSwitch(np.array([0.1]), window=20, off=0.5, on=3.0, min_steps=20, persist_on=1.0,
                        persist_window=30, probe_every=100, probe_abort=20)
    for _ in range(100):
        sw.update(ysp + 0.8, ysp)
    for _ in range(30):
        sw.update(ysp + 0.05, ysp)               # 0.5ε: the probe passes, learning stays off
    assert not sw.learning and sw.toggles == [(100, False)]
    with pytest.raises(ValueError, match="switch_probe_abort"):
        DDPGConfig(switch_probe_abort=0)


def test_sample_recent_draws_only_the_latest_transitions():
    cfg = DDPGConfig("quick", batch_size=8, replay_size=50, replay_filter=False)
    agent = DDPGAgent(Scaling.for_plant(plants.make_case("siso").plant, False), cfg)
    for i in range(70):                                  # wraps round the 50-row memory
        agent.store(np.array([i, 0.0]), np.array([0.0]), float(i), np.array([i, 0.0]))
    b = agent.sample_recent(4000, 15)
    assert set(b.r.reshape(-1).tolist()) == set(float(i) for i in range(55, 70))
    assert set(agent.sample_recent(2000, 1000).r.reshape(-1).tolist()) == set(float(i) for i in range(20, 70))
    assert agent.learn(2, recent=15) == 2 and agent.updates == 2


def _short_plant_change(n: int = 400, change: int = 200):
    case = plants.make_case("plant_change", seed=0)
    return dataclasses.replace(case, segments=plants.cases.segments_from([[2.0]], n), d=np.zeros((n + 1, 0)),
                               events=(plants.PlantChange(t=change, gain_factor=2.0),))


def test_noise_and_learning_follow_the_switch():
    case = _short_plant_change()
    ctrl = make_controller("ddpg", case, profile="quick", seed=0, online_warmup_steps=40)
    ctrl.prepare()
    ctrl.reset()
    m = Measurement(0, np.array([1.0]), np.array([2.0]), np.zeros(0), np.array([1.0]))
    ctrl._warmup_left = 0
    ctrl.switch.learning = False                          # learning stopped → no noise, no storing
    u1, u2 = ctrl.act(m), ctrl.act(m)
    assert np.array_equal(u1, u2) and np.allclose(u1, ctrl.policy(m.y, m.y_sp))
    n_replay, n_upd = len(ctrl.agent.replay), ctrl.agent.updates
    ctrl.observe(m._replace(t=1), np.clip(u2, 0, 100))
    assert len(ctrl.agent.replay) == n_replay and ctrl.agent.updates == n_upd
    ctrl.switch.learning = True                           # learning → noise on
    assert not np.array_equal(ctrl.act(m), ctrl.act(m))


def test_online_minibatches_since_relearning_began():
    """``online_recent_since_relearn``: once learning turns back on after a switch-off, the online
    minibatches come from the transitions stored since then (at least the last N, capped by
    ``online_recent``); a failed probe's resume does not restart the window."""
    with pytest.raises(ValueError, match="online_recent_since_relearn"):
        DDPGConfig(online_recent_since_relearn=0)
    case = _short_plant_change()
    ctrl = make_controller("ddpg", case, profile="quick", seed=0, online_warmup_steps=0, batch_size=8,
                           switch_min_steps=1, switch_window=5, online_recent=300,
                           online_recent_since_relearn=8)
    ctrl.prepare()
    ctrl.reset()
    assert ctrl._recent() == 300                          # no re-learning yet: online_recent
    sp = np.array([2.0])
    for t in range(30):                                   # on the setpoint: the switch turns learning off
        m = Measurement(t, sp.copy(), sp, np.zeros(0), np.array([1.0]))
        ctrl.act(m)
        ctrl.observe(m._replace(t=t + 1), np.array([1.0]))
    assert not ctrl.switch.learning and ctrl._stored_at_relearn is None
    stored_before = ctrl._online_stored
    t = 30
    while not ctrl.switch.learning:                       # a large error: learning back on
        m = Measurement(t, sp + 1.0, sp, np.zeros(0), np.array([1.0]))
        ctrl.act(m)
        ctrl.observe(Measurement(t + 1, sp + 1.0, sp, np.zeros(0), np.array([1.0])), np.array([1.0]))
        t += 1
    assert ctrl._stored_at_relearn == stored_before and ctrl._recent() == 8     # nothing new yet: the last 8
    ctrl._online_stored += 20
    assert ctrl._recent() == 20
    ctrl._online_stored += 1000
    assert ctrl._recent() == 300                          # capped by online_recent
    # a probe that fails (the persistent rule resumes learning) does not restart the window
    probing = make_controller("ddpg", case, profile="quick", seed=0, online_warmup_steps=0, batch_size=8,
                              switch_min_steps=1, switch_window=5, switch_persist_on=1.0, switch_persist_window=10,
                              switch_probe_every=20, online_recent_since_relearn=8)
    probing.prepare()
    probing.reset()
    probing._stored_at_relearn = 7                          # as if a re-learning had begun
    t = 0
    while not (probing.switch.reasons and probing.switch.reasons[-1] == "probe"):
        m = Measurement(t, sp + 0.5, sp, np.zeros(0), np.array([1.0]))    # 5ε: learning, no switch-off
        probing.act(m)
        probing.observe(m._replace(t=t + 1), np.array([1.0]))
        t += 1
    while not probing.switch.learning:                      # the probe sees 5ε: fails, learning resumes
        m = Measurement(t, sp + 0.5, sp, np.zeros(0), np.array([1.0]))
        probing.act(m)
        probing.observe(m._replace(t=t + 1), np.array([1.0]))
        t += 1
    assert probing.switch.reasons[-1] in ("persistent", "large") and probing._stored_at_relearn == 7
    plain = make_controller("ddpg", case, profile="quick", seed=0, online_recent=300)
    plain.prepare()
    plain.reset()
    plain._stored_at_relearn = 0
    assert plain._recent() == 300                         # option off: online_recent as before


# --- configuration ---------------------------------------------------------------------------

def test_paper_profile_is_table1():
    c = DDPGConfig("paper")
    assert (c.batch_size, c.actor_lr, c.critic_lr, c.actor_weight_decay, c.critic_weight_decay, c.tau,
            c.replay_size, c.noise_sigma, c.gamma, c.warmup_steps) == (32, 1e-4, 1e-4, 0.0, 1e-2, 1e-3, 100_000,
                                                                    0.2, 0.99, 50_000)
    assert tuple(c.hidden) == (400, 300)
    assert DDPGConfig() == c


def test_profiles_and_overrides():
    q = DDPGConfig("quick", seed=3, train_steps=123)
    assert q.profile == "quick" and q.seed == 3 and q.train_steps == 123 and q.warmup_steps < 50_000
    with pytest.raises(ValueError, match="unknown DDPG profile"):
        DDPGConfig("fastest")
    with pytest.raises(ValueError, match="unknown"):
        make_controller("ddpg", "siso", profile="quick", learning_rate=1.0)
    with pytest.raises(ValueError, match="tau"):
        DDPGConfig(tau=0.0)
    ctrl = make_controller("ddpg", "plant_change", profile="quick", variant="pretrained")
    assert isinstance(ctrl, DDPGController) and ctrl.config.variant == "pretrained" and ctrl.learns_online
    assert make_controller("ddpg_pretrained", "plant_change", profile="quick").config == ctrl.config
    with pytest.raises(ValueError, match="pretrain_case"):
        make_controller("ddpg", "siso", variant="pretrained")
    no_pretrain = dataclasses.replace(plants.make_case("plant_change"), pretrain_case=None)
    with pytest.raises(ValueError, match="pretrain_case"):
        make_controller("ddpg", no_pretrain, variant="pretrained")
    assert not make_controller("ddpg", "siso", profile="quick").learns_online


def test_class_attributes():
    from controllers.registry import entry
    c = DDPGController
    assert (c.name, c.config_class, c.deterministic, c.learns_online, c.color) == ("ddpg", DDPGConfig, False, True,
                                                                                  "tab:red")
    assert entry("ddpg").learns_online and not entry("ddpg").deterministic
    # an instance learns online exactly when its case has plant changes
    assert make_controller("ddpg", "plant_change").learns_online and not make_controller("ddpg", "hvac").learns_online


def test_for_case_is_profile_then_case_values_then_overrides():
    siso = plants.make_case("siso")
    assert DDPGConfig.for_case("siso", "standard", seed=1) == DDPGConfig("standard", seed=1)
    assert DDPGConfig.for_case(siso, "standard", seed=1) == DDPGConfig("standard", seed=1)
    m = DDPGConfig.for_case("mimo", "standard", seed=1)
    assert (m.gamma, m.batch_size, m.critic_lr, m.action_basis, m.train_steps, m.select_every, m.seed) == (
        0.95, 256, 1e-3, "svd", 150_000, 10_000, 1)
    o = DDPGConfig.for_case("mimo", "standard", gamma=0.9, train_steps=2000)   # explicit values always win
    assert (o.gamma, o.train_steps, o.batch_size, o.warmup_steps) == (0.9, 2000, 256, 5_000)
    h = DDPGConfig.for_case("hvac", "standard")
    assert (h.reward, h.include_disturbances, h.noise_sigma_final) == ("linear", True, 0.02)
    assert DDPGConfig.for_case(plants.make_case("mimo"), "quick") == DDPGConfig("quick")
    # a case the profile tables do not know gets the profile's defaults
    toy = dataclasses.replace(siso, name="toy")
    assert DDPGConfig.for_case(toy, "standard") == DDPGConfig("standard")
    assert DDPGConfig.for_case("toy") == DDPGConfig()
    with pytest.raises(ValueError, match="unknown DDPG profile"):
        DDPGConfig.for_case("siso", "fastest")
    with pytest.raises(ValueError, match="unknown DDPG option"):
        DDPGConfig.for_case("siso", "standard", learning_rate=1.0)
    # pure: a new object each call, the profile tables untouched
    tables = copy.deepcopy((PROFILES, CASE_PROFILES))
    a, b = DDPGConfig.for_case("hvac", "standard", seed=2), DDPGConfig.for_case("hvac", "standard", seed=2)
    assert a == b and a is not b and (PROFILES, CASE_PROFILES) == tables
    a, b = (DDPGConfig.for_case("plant_change", "standard", variant="pretrained") for _ in range(2))
    assert a == b and a.online_recent_since_relearn == 32 and (PROFILES, CASE_PROFILES) == tables


def test_for_case_refuses_an_unknown_variant_in_a_case_profile(monkeypatch):
    monkeypatch.setitem(CASE_PROFILES["standard"], "toy", {"variants": {"pretrain": {"gamma": 0.9}}})
    with pytest.raises(ValueError, match=r"unknown variant\(s\) \['pretrain'\]"):
        DDPGConfig.for_case("toy", "standard")


def test_controller_uses_the_config_it_is_given():
    cfg = DDPGConfig("standard", seed=0)                  # the case-independent part: Table 1's γ, box actions
    before = cfg.to_dict()
    ctrl = DDPGController(plants.make_case("mimo"), cfg)
    assert ctrl.config is cfg and cfg.to_dict() == before
    assert ctrl.config.gamma == 0.99 and ctrl.scaling.u_map is None
    made, resolved = make_controller("ddpg", "mimo", profile="standard", seed=0), DDPGConfig.for_case(
        "mimo", "standard", seed=0)
    if made.precision_fallback is not None:              # a CPU without bf16 products: the recorded fallback
        assert resolved.precision == "bf16" and made.config.precision == "fp32"
        resolved = dataclasses.replace(resolved, precision="fp32")
    assert made.config == resolved
    assert DDPGController(plants.make_case("siso")).config == DDPGConfig()


def test_for_case_applies_the_variant_values_of_a_case_profile():
    # standard plant_change: the learning switch "P" for both variants; the pretrained one also
    # re-learns from the transitions stored since re-learning began and probes twice as often;
    # explicit keywords still win
    online = DDPGConfig.for_case("plant_change", "standard")
    pre = DDPGConfig.for_case("plant_change", "standard", variant="pretrained")
    assert online.switch_persist_outside == pre.switch_persist_outside == 0.5
    assert online.switch_probe_every == 300 and pre.switch_probe_every == 150
    assert online.online_recent_since_relearn is None and pre.online_recent_since_relearn == 32
    assert online.online_updates_per_step == pre.online_updates_per_step == 20
    assert DDPGConfig.for_case("plant_change", "standard", variant="pretrained",
                               online_recent_since_relearn=None).online_recent_since_relearn is None
    assert DDPGConfig.for_case("plant_change", "paper", variant="pretrained") == DDPGConfig(variant="pretrained")
    assert changes_from_table1(pre)["online_recent_since_relearn"] == (None, 32)


def test_changes_from_table1_are_those_of_the_config_used():
    assert changes_from_table1(DDPGConfig()) == {}
    std = changes_from_table1(DDPGConfig.for_case("mimo", "standard", seed=2, cache_dir="/tmp/agents"))
    # as the committed standard run's record (results/development/cells/mimo__ddpg__seed*.json)
    assert std == {"action_basis": ("box", "svd"), "batch_size": (32, 256), "critic_lr": (1e-4, 1e-3),
                   "gamma": (0.99, 0.95), "online_fresh_replay": (False, True), "online_noise_sigma": (None, 0.05),
                   "online_updates_per_step": (1, 10), "select_every": (0, 10_000),
                   "state_clip": (None, 2.0), "train_steps": (300_000, 150_000), "warmup_steps": (50_000, 5_000)}
    used = DDPGConfig.for_case("mimo", "standard", seed=2, train_steps=2000, validate_every=500, variant="pretrained",
                               checkpoint="x.pt", save_checkpoint="y.pt")
    ch = changes_from_table1(used)
    assert ch["train_steps"] == (300_000, 2000) and ch["batch_size"] == (32, 256)
    assert not set(ch) & BOOKKEEPING and "seed" in BOOKKEEPING and "validate_every" in BOOKKEEPING


#: ``training_key`` of the standard configurations since the products became portable
#: (``matmul="portable"``, always part of the key: agents trained with MKL's products are not
#: loaded for them); bookkeeping fields must not change it
_STANDARD_KEYS = {"siso": "ddpg_siso_seed0_b29f137149ec",
                  "mimo": "ddpg_mimo_seed0_b970b2d25069",
                  "hvac": "ddpg_hvac_seed0_4d5877fe2bed"}


@pytest.mark.parametrize("case_name", sorted(_STANDARD_KEYS))
def test_training_key_is_unchanged(case_name):
    cfg = DDPGConfig.for_case(case_name, "standard", seed=0)
    assert cfg.training_key(case_name, cfg.train_steps) == _STANDARD_KEYS[case_name]
    mkl = DDPGConfig.for_case(case_name, "standard", seed=0, matmul="mkl")
    assert mkl.training_key(case_name, cfg.train_steps) != _STANDARD_KEYS[case_name]
    again = DDPGConfig.for_case(case_name, "standard", seed=0, cache_dir="/tmp/agents", validate_every=10)
    assert again.training_key(case_name, cfg.train_steps) == _STANDARD_KEYS[case_name]
    if case_name == "siso":   # the pretrained plant_change variant loads the siso agent
        pre = DDPGConfig.for_case("plant_change", "standard", seed=0, variant="pretrained")
        assert pre.training_key("siso", pre.train_steps) == _STANDARD_KEYS["siso"]


def test_prepare_is_idempotent_and_records_explicit_overrides(monkeypatch):
    ctrl = make_controller("ddpg", "siso", profile="quick", seed=0, train_steps=300, warmup_steps=100, critic_lr=2e-4)
    with pytest.raises(RuntimeError, match="prepare"):
        ctrl.reset()
    info = ctrl.prepare()
    assert info["changes_from_table1"]["critic_lr"] == [1e-4, 2e-4]
    assert info["changes_from_table1"]["train_steps"] == [300_000, 300]
    agent, theta = ctrl.agent, ctrl.agent.learner.theta.clone()
    from controllers.ddpg import controller as controller_module
    monkeypatch.setattr(controller_module, "train_offline", lambda *a, **k: pytest.fail("prepare() trained again"))
    assert ctrl.prepare() is info
    assert ctrl.agent is agent and torch.equal(agent.learner.theta, theta)
    ctrl.reset()


def test_a_case_unknown_to_the_profiles_trains_on_itself():
    toy = dataclasses.replace(plants.make_case("siso", seed=0), name="toy")   # not a registered case name
    ctrl = make_controller("ddpg", toy, profile="standard", seed=0, train_steps=150, warmup_steps=100)
    assert ctrl.config == DDPGConfig("standard", seed=0, train_steps=150, warmup_steps=100)
    info = ctrl.prepare()
    ref = make_controller("ddpg", "siso", profile="standard", seed=0, train_steps=150, warmup_steps=100)
    assert info["learning_curve"] == ref.prepare()["learning_curve"]


def test_noise_annealing_schedule():
    """Table 1: constant σ.  With ``noise_sigma_final``: linear from σ at the end of the warm-up to
    the final value at the last step, and the training loop applies it."""
    from controllers.ddpg.train import noise_sigma_at
    c = DDPGConfig("quick", warmup_steps=100, train_steps=1100)
    assert all(noise_sigma_at(c, t, 1100) == 0.2 for t in (1, 100, 600, 1100))
    c = DDPGConfig("quick", warmup_steps=100, train_steps=1100, noise_sigma_final=0.02)
    assert noise_sigma_at(c, 50, 1100) == pytest.approx(0.2)
    assert noise_sigma_at(c, 600, 1100) == pytest.approx(0.11)
    assert noise_sigma_at(c, 1100, 1100) == pytest.approx(0.02)
    ctrl = make_controller("ddpg", "siso", profile="quick", seed=0, warmup_steps=100, train_steps=400,
                           noise_sigma_final=0.05)
    ctrl.prepare()
    assert ctrl.agent.noise.sigma == pytest.approx(0.05)
    with pytest.raises(ValueError, match="noise_sigma_final"):
        DDPGConfig(noise_sigma_final=-0.1)


def test_checkpoint_selection_keeps_the_best_validated_networks():
    """``select_every``: the agent ends with the full learner state (networks, targets, Adam moments
    and steps) of the step with the lowest score on the selection episodes — bit for bit the state
    of a run trained only up to that step without selection, so scoring does not disturb the
    training path — and the last step competes too."""
    from controllers.ddpg.train import validate
    kw = dict(profile="quick", seed=0, warmup_steps=100)
    ctrl = make_controller("ddpg", "siso", train_steps=700, select_every=150, select_episodes=3, **kw)
    info = ctrl.prepare()
    sel = info["selection"]
    assert [r["step"] for r in sel] == [150, 300, 450, 600, 700]   # 700: the last networks
    scores = [r["val_tail_err_over_eps"] for r in sel]
    assert len(set(scores)) > 1                          # the networks did change between selections
    assert info["selected_val_tail_err_over_eps"] == min(scores)
    again = validate(ctrl.agent, plants.make_case("siso"), ctrl.config, ctrl.reward_name, episodes=3)
    assert again["val_tail_err_over_eps"] == pytest.approx(min(scores), rel=1e-6)
    assert ctrl.agent.updates == 600                     # the reported update count stays the last step's
    ref = make_controller("ddpg", "siso", train_steps=info["selected_step"], **kw)
    ref.prepare()
    got, want = ctrl.agent.learner.state_dict(), ref.agent.learner.state_dict()
    assert got.keys() == want.keys()
    for k in got:
        assert torch.equal(torch.as_tensor(got[k]), torch.as_tensor(want[k])), k
    with pytest.raises(ValueError, match="select_episodes"):
        DDPGConfig(select_every=100, select_episodes=0)


def test_checkpoint_selection_never_picks_a_non_finite_score(monkeypatch):
    """A NaN score is recorded but never selected; if every score is non-finite training fails."""
    from controllers.ddpg import train
    real = train.validate
    calls = []

    def first_nan(*a, **k):
        calls.append(1)
        v = real(*a, **k)
        return {**v, "val_tail_err_over_eps": float("nan")} if len(calls) == 1 else v

    monkeypatch.setattr(train, "validate", first_nan)
    kw = dict(profile="quick", seed=0, warmup_steps=100, train_steps=400, select_every=150, select_episodes=2)
    info = make_controller("ddpg", "siso", **kw).prepare()
    assert np.isnan(info["selection"][0]["val_tail_err_over_eps"]) and info["selected_step"] != 150
    monkeypatch.setattr(train, "validate", lambda *a, **k: {"val_tail_err_over_eps": float("nan")})
    with pytest.raises(RuntimeError, match="non-finite"):
        make_controller("ddpg", "siso", **kw).prepare()


# --- acting: numpy policy == torch policy, reproducibility -----------------------------------

def test_numpy_policy_matches_torch_policy():
    case = plants.make_case("hvac")
    sc = Scaling.for_plant(case.plant, include_disturbances=True)
    fast = _trained_fast(sc)                              # running statistics away from (0, 1)
    y, ysp, d = np.array([31.0]), np.array([33.0]), np.array([0.7, 75.0, 6.0])
    z = fast.policy(torch.as_tensor(sc.state(y, ysp, d), dtype=torch.float32)[None])[0].numpy()
    assert np.allclose(_policy(fast, sc)(y, ysp, d), sc.to_phys(z), rtol=1e-4, atol=1e-3)


@pytest.mark.parametrize("case_name,kw", [
    ("siso", {}), ("mimo", {"clip": 2.0, "action_basis": "svd"}), ("hvac", {"include_disturbances": True}),
    ("mimo", {"clip": 2.0, "state_error": True, "error_scale": 0.2})])
def test_numpy_policy_is_identical_for_both_implementations(case_name, kw):
    """One folding (``networks.fold_policy``) for both learners: the same weights give the same
    float32 layers and bit-identical actions, through ``DDPGAgent.numpy_policy`` too."""
    plant = plants.make_case(case_name).plant
    sc = Scaling.for_plant(plant, **{"include_disturbances": False, **kw})
    cfg = DDPGConfig(seed=0)
    fast_agent, ref_agent = DDPGAgent(sc, cfg), DDPGAgent(sc, cfg, implementation="reference")
    fast_agent.learner = _trained_fast(sc)
    ref_agent.learner.actor.load_state_dict(fast_agent.learner.state_modules()["actor"], strict=False)
    for (Wf, bf), (Wr, br) in zip(fast_agent.folded_policy(), ref_agent.folded_policy()):
        assert Wf.dtype == np.float32 and np.array_equal(Wf, Wr) and np.array_equal(bf, br)
    pf, pr = fast_agent.numpy_policy(), ref_agent.numpy_policy()
    rng = np.random.default_rng(0)
    for _ in range(20):
        y, ysp = rng.uniform(-2, 12, plant.ny), rng.uniform(0, 10, plant.ny)
        d = rng.uniform(plant.d_min, plant.d_max) if sc.nd else None
        assert np.array_equal(pf(y, ysp, d), pr(y, ysp, d))


def test_svd_action_basis():
    """``action_basis="svd"``: ``u − u_mid = M·z`` with ``M``'s columns along the right singular
    vectors of the column's steady-state gain (high gain first), ``z = ±1`` the box's extent along
    each (so every box corner has |z| ≤ 1); both numpy policies fold ``M`` in; the online noise and
    the warm-up act through it; a checkpoint trained in one basis is refused in the other."""
    case = plants.make_case("mimo")
    sc = Scaling.for_plant(case.plant, include_disturbances=False, clip=2.0, action_basis="svd")
    K = np.array([[0.878, -0.864], [1.0819, -1.0958]])              # SPEC §1.2
    _, S, Vt = np.linalg.svd(K)
    V = sc.M / np.linalg.norm(sc.M, axis=0)
    assert np.allclose(np.abs(V.T @ Vt.T), np.eye(2), atol=1e-9)      # the singular directions, in order
    assert np.allclose(np.linalg.norm(sc.M, axis=0), 25 * np.abs(V).sum(axis=0))
    corners = np.array([[0, 0], [0, 50], [50, 0], [50, 50]], float)
    assert np.all(np.abs(sc.to_norm(corners)) <= 1 + 1e-12)
    assert np.allclose(sc.to_phys(sc.to_norm(corners)), corners)
    assert np.max(np.abs(sc.to_norm(corners))) == pytest.approx(1.0)
    one = Scaling.for_plant(plants.make_case("siso").plant, include_disturbances=False, action_basis="svd")
    assert np.allclose(one.M, np.diag(one.u_half))                    # one input: the box itself
    fast = _trained_fast(sc)
    y, ysp = np.array([2.9, 2.6]), np.array([3.0, 2.5])
    z = fast.policy(torch.as_tensor(sc.state(y, ysp), dtype=torch.float32)[None])[0].numpy()
    assert np.allclose(_policy(fast, sc)(y, ysp), sc.M @ z + sc.u_mid, rtol=1e-4, atol=1e-3)
    with pytest.raises(ValueError, match="action_basis"):
        DDPGConfig(action_basis="pca")


def test_svd_action_basis_training_and_checkpoint(tmp_path):
    kw = dict(profile="quick", seed=0, warmup_steps=50, train_steps=150)
    path = str(tmp_path / "svd.pt")
    ctrl = make_controller("ddpg", "mimo", action_basis="svd", save_checkpoint=path, **kw)
    ctrl.prepare()
    zs = np.array([ctrl.agent.random_z() for _ in range(2000)])
    u = ctrl.scaling.to_phys(zs)
    assert np.all((u >= -1e-9) & (u <= 50 + 1e-9))                   # warm-up: uniform over the box
    assert np.allclose(u.mean(axis=0), 25, atol=1.5)
    again = make_controller("ddpg", "mimo", action_basis="svd", checkpoint=path, **kw)
    again.prepare()
    y, ysp = np.array([1.0, 1.2]), np.array([1.5, 1.5])
    assert np.allclose(again.policy(y, ysp), ctrl.policy(y, ysp))
    with pytest.raises(ValueError, match="action map"):
        make_controller("ddpg", "mimo", checkpoint=path, **kw).prepare()


def test_state_clip_in_numpy_and_torch_policy():
    case = plants.make_case("mimo")
    sc = Scaling.for_plant(case.plant, include_disturbances=False, clip=2.0)
    fast = _trained_fast(sc)
    pol = _policy(fast, sc)
    y, ysp = np.array([40.0, -30.0]), np.array([2.0, 2.5])     # y far outside [0, 5]²: clipped to [-2.5, 7.5]
    s = sc.state(y, ysp)
    assert np.allclose(s, [2.0, -2.0, -0.2, 0.0])
    assert np.allclose(sc.obs(np.concatenate([y, ysp])), s)
    z = fast.policy(torch.as_tensor(s, dtype=torch.float32)[None])[0].numpy()
    assert np.allclose(pol(y, ysp), sc.to_phys(z), rtol=1e-4, atol=1e-3)
    assert np.allclose(pol(y, ysp), pol(np.array([7.5, -2.5]), ysp), rtol=1e-5, atol=1e-5)
    with pytest.raises(ValueError, match="state_clip"):
        DDPGConfig(state_clip=0.0)


def test_refresh_policy_in_place_equals_a_new_policy():
    """The online learner refreshes its numpy policy in place after each update: same object,
    same actions as a freshly folded policy; shape mismatches are refused."""
    case = plants.make_case("hvac")
    sc = Scaling.for_plant(case.plant, include_disturbances=True)
    agent = DDPGAgent(sc, DDPGConfig(seed=0))
    pol = agent.numpy_policy()
    gen = torch.Generator().manual_seed(1)
    for _ in range(5):
        agent.learner.update(Batch(*(torch.randn(32, n, generator=gen) for n in (sc.ns, sc.nu, 1, sc.ns))))
    y, ysp, d = np.array([31.0]), np.array([33.0]), np.array([0.7, 75.0, 6.0])
    before = pol(y, ysp, d)
    same = agent.refresh_policy(pol)
    assert same is pol
    assert np.array_equal(same(y, ysp, d), agent.numpy_policy()(y, ysp, d))
    assert not np.array_equal(same(y, ysp, d), before)
    with pytest.raises(ValueError, match="do not match"):
        pol.load_folded([(np.zeros((2, 2), np.float32), np.zeros(2, np.float32))] * 3)


def test_error_state_in_numpy_and_torch_policy():
    """§3.1's ⟨y, y − y_sp⟩: the second block is the error, centred at 0, half-width error_scale × the
    output half-width, clipped like the rest; numpy (folded) and torch policies agree."""
    case = plants.make_case("mimo")
    sc = Scaling.for_plant(case.plant, include_disturbances=False, clip=2.0, state_error=True, error_scale=0.2)
    fast = _trained_fast(sc)
    y, ysp = np.array([2.2, 0.5]), np.array([2.0, 2.5])
    s = sc.state(y, ysp)
    # y: (2.2 − 2.5)/2.5, (0.5 − 2.5)/2.5; e = y − y_sp = [0.2, −2.0] over 0.2·2.5 = 0.5 → [0.4, −4 → −2]
    assert np.allclose(s, [-0.12, -0.8, 0.4, -2.0])
    assert np.allclose(sc.obs(np.concatenate([y, ysp])), s)
    z = fast.policy(torch.as_tensor(s, dtype=torch.float32)[None])[0].numpy()
    assert np.allclose(_policy(fast, sc)(y, ysp), sc.to_phys(z), rtol=1e-4, atol=1e-3)
    assert sc.to_dict()["error"] is True
    with pytest.raises(ValueError, match="error_scale"):
        DDPGConfig(error_scale=0.0)


def test_training_is_reproducible():
    kw = dict(profile="quick", seed=5, train_steps=400, warmup_steps=100)
    a, b = make_controller("ddpg", "siso", **kw), make_controller("ddpg", "siso", **kw)
    ia, ib = a.prepare(), b.prepare()
    assert [e["return"] for e in ia["learning_curve"]] == [e["return"] for e in ib["learning_curve"]]
    assert torch.equal(a.agent.learner.theta, b.agent.learner.theta)
    c = make_controller("ddpg", "siso", **{**kw, "seed": 6})
    c.prepare()
    assert not torch.equal(a.agent.learner.theta, c.agent.learner.theta)


# --- checkpoints -----------------------------------------------------------------------------

def test_checkpoint_round_trip_and_errors(tmp_path):
    path = str(tmp_path / "siso.pt")
    kw = dict(profile="quick", seed=1, train_steps=300, warmup_steps=100)
    a = make_controller("ddpg", "siso", save_checkpoint=path, **kw)
    info = a.prepare()
    b = make_controller("ddpg", "siso", checkpoint=path, **kw)
    info_b = b.prepare()
    assert info_b["loaded_checkpoint"] == path and info_b["train_steps"] == info["train_steps"]
    assert torch.equal(a.agent.learner.theta, b.agent.learner.theta)
    m = Measurement(0, np.array([3.0]), np.array([5.0]), np.zeros(0), np.array([3.0]))
    a.reset(), b.reset()
    assert np.array_equal(a.act(m), b.act(m))
    # mismatched case
    with pytest.raises(ValueError, match="trained on case 'siso'"):
        make_controller("ddpg", "mimo", checkpoint=path, **kw).prepare()
    # corrupt and truncated files, a foreign torch file, a missing file
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint at all")
    with pytest.raises(ValueError, match="corrupt"):
        make_controller("ddpg", "siso", checkpoint=str(bad), **kw).prepare()
    trunc = tmp_path / "trunc.pt"
    trunc.write_bytes(open(path, "rb").read()[:200])
    with pytest.raises(ValueError, match="corrupt"):
        make_controller("ddpg", "siso", checkpoint=str(trunc), **kw).prepare()
    foreign = tmp_path / "foreign.pt"
    torch.save({"weights": torch.zeros(3)}, foreign)
    with pytest.raises(ValueError, match="not a DDPG checkpoint"):
        load_checkpoint(str(foreign), case="siso", ns=2, nu=1, hidden=(400, 300))
    with pytest.raises(ValueError, match="does not exist"):
        make_controller("ddpg", "siso", checkpoint=str(tmp_path / "none.pt"), **kw).prepare()
    with pytest.raises(ValueError, match="state/action sizes"):
        load_checkpoint(path, case="siso", ns=5, nu=1, hidden=(400, 300))
    # same sizes, other state layout (⟨y, y − y_sp⟩ vs ⟨y, y_sp⟩)
    with pytest.raises(ValueError, match="state_error differs"):
        make_controller("ddpg", "siso", checkpoint=path, state_error=True, **kw).prepare()


# --- closed loop through the bench's runner ---------------------------------------------------

@pytest.mark.parametrize("case_name", ["siso", "mimo", "hvac"])
def test_quick_profile_trains_and_evaluates(case_name):
    case = plants.make_case(case_name, seed=0)
    ctrl = make_controller("ddpg", case, profile="quick", seed=0)
    info = ctrl.prepare()
    assert info["train_steps"] == ctrl.config.train_steps and info["updates"] > 0
    assert info["learning_curve"] and {"return", "mean_abs_e", "step"} <= set(info["learning_curve"][0])
    import json
    json.dumps(info)                                      # JSON-serialisable for the run record
    traj = run_closed_loop(case, ctrl, seed=0)
    m = compute_metrics(traj)
    assert np.all(np.isfinite(traj.y)) and np.isfinite(m["iae_norm"]) and m["act_us_median"] > 0


def test_pretrained_variant_fresh_replay(tmp_path):
    path = str(tmp_path / "siso.pt")
    make_controller("ddpg", "siso", profile="quick", seed=0, train_steps=300, warmup_steps=100,
                    save_checkpoint=path).prepare()
    case = _short_plant_change()
    for fresh in (False, True):
        ctrl = make_controller("ddpg", case, profile="quick", seed=0, variant="pretrained", checkpoint=path,
                               online_fresh_replay=fresh)
        ctrl.prepare()
        assert len(ctrl.agent.replay) == 300                  # the siso transitions came with the checkpoint
        ctrl.reset()
        assert len(ctrl.agent.replay) == (0 if fresh else 300)


def test_cache_dir_reuses_training(tmp_path):
    kw = dict(profile="quick", seed=2, train_steps=300, warmup_steps=100, cache_dir=str(tmp_path))
    a = make_controller("ddpg", "siso", **kw)
    ia = a.prepare()
    assert "loaded_checkpoint" not in ia and len(list(tmp_path.glob("*.pt"))) == 1
    b = make_controller("ddpg", "siso", **kw)                              # a re-run loads it
    assert b.prepare()["loaded_checkpoint"].startswith(str(tmp_path))
    assert torch.equal(a.agent.learner.theta, b.agent.learner.theta)
    pre = make_controller("ddpg", _short_plant_change(), variant="pretrained", online_updates_per_step=2, **kw)
    ip = pre.prepare()                                                     # the pretrained variant too
    assert ip["loaded_checkpoint"] == b.train_info["loaded_checkpoint"]
    assert [e["return"] for e in ip["learning_curve"]] == [e["return"] for e in ia["learning_curve"]]
    c = make_controller("ddpg", "siso", **{**kw, "critic_lr": 2e-4})       # a training-relevant change retrains
    assert "loaded_checkpoint" not in c.prepare()


def test_pretrained_online_run_same_whether_trained_here_or_loaded(tmp_path):
    # bench's ddpg_pretrained loads the siso agent from cache_dir when the siso cell ran first;
    # run alone it trains in-process — the online run must not depend on which
    kw = dict(profile="quick", seed=1, variant="pretrained", train_steps=300, warmup_steps=100,
              online_updates_per_step=2)
    case = _short_plant_change()
    here = make_controller("ddpg", case, **kw)
    here.prepare()
    make_controller("ddpg", "siso", **{k: v for k, v in kw.items() if k != "variant"},
                    cache_dir=str(tmp_path)).prepare()
    loaded = make_controller("ddpg", case, **kw, cache_dir=str(tmp_path))
    assert "loaded_checkpoint" in loaded.prepare()
    ta, tb = run_closed_loop(case, here, seed=0), run_closed_loop(case, loaded, seed=0)
    assert np.array_equal(ta.u, tb.u) and np.array_equal(ta.y, tb.y)


@pytest.mark.parametrize("variant", ["online", "pretrained"])
def test_plant_change_online_learning_runs(variant):
    case = _short_plant_change()
    ctrl = make_controller("ddpg", case, profile="quick", seed=0, variant=variant, train_steps=400,
                           online_warmup_steps=50)
    info = ctrl.prepare()
    assert (info["train_steps"] == 0) == (variant == "online")
    traj = run_closed_loop(case, ctrl, seed=0)
    assert np.all(np.isfinite(traj.y)) and np.any(traj.learn_ns > 0)
    st = ctrl.stats()
    assert st["online_updates"] > 0
    m = compute_metrics(traj)
    assert "t_learn" in m and "t_recover" in m


# --- precision="bf16" -------------------------------------------------------------------------

needs_bf16 = pytest.mark.skipif(__import__("controllers.ddpg.fast", fromlist=["bf16_support"]).bf16_support()
                                is not None, reason="this CPU has no bf16 matrix instructions")


@needs_bf16
def test_bf16_products_are_the_bf16_products():
    """Each product of the bf16 path is exactly (a rounded to bf16) @ (b rounded to bf16), rounded
    to bf16 — transposed views and leading-row slices included."""
    fast = FastDDPG(3, 2, DDPGConfig(precision="bf16"), torch.Generator().manual_seed(0))
    gen = torch.Generator().manual_seed(1)
    a, w = torch.randn(64, 400, generator=gen), torch.randn(406, 300, generator=gen)
    for x, y in ((a, w[:400]), (a.t().contiguous().t(), w[:400]), (torch.randn(300, 64, generator=gen).t(), w.t()[:, :400])):
        out = torch.empty(x.shape[0], y.shape[1])
        fast._bf_of.clear()
        fast._mm_bf16(x, y, out)
        assert torch.equal(out, (x.bfloat16() @ y.bfloat16()).float())
    fast._bf_of.clear()
    fast._to_bf16(w)                          # the whole weight, then its leading rows: reused
    top = fast._to_bf16(w[:400])
    assert top.data_ptr() == fast._to_bf16(w).data_ptr() and torch.equal(top, w[:400].bfloat16())


@needs_bf16
def test_bf16_update_tracks_the_fp32_update():
    """Same initial weights and minibatches: after 20 updates the bf16 learner's parameters are
    within 1 % (relative norm) of the fp32 learner's, but not equal (the products did change)."""
    ns, nu = 4, 2
    learners = {p: FastDDPG(ns, nu, DDPGConfig(precision=p, batch_size=64), torch.Generator().manual_seed(0))
                for p in ("fp32", "bf16")}
    assert torch.equal(learners["fp32"].theta, learners["bf16"].theta)
    gen = torch.Generator().manual_seed(2)
    for _ in range(20):
        b = _batch(gen, ns, nu, B=64, dtype=torch.float32)
        for f in learners.values():
            f.update(b)
    t32, t16 = learners["fp32"].theta, learners["bf16"].theta
    rel = float((t16 - t32).norm() / t32.norm())
    assert 0 < rel < 1e-2, rel
    assert learners["bf16"].adam_m.dtype == learners["bf16"].theta.dtype == torch.float32   # fp32 master state


def test_bf16_is_keyed_recorded_and_refused_where_unsupported(monkeypatch: pytest.MonkeyPatch):
    cfg32, cfg16 = DDPGConfig("standard"), DDPGConfig("standard", precision="bf16")
    assert cfg32.training_key("mimo", 100) != cfg16.training_key("mimo", 100)
    assert cfg16.to_dict()["precision"] == "bf16"      # run configs and checkpoints carry it
    with pytest.raises(ValueError, match="precision must be"):
        DDPGConfig(precision="fp16")
    with pytest.raises(ValueError, match="fast implementation only"):
        DDPGAgent(Scaling.for_plant(plants.make_case("siso").plant, False), cfg16, implementation="reference")
    import controllers.ddpg.fast as fast_mod
    monkeypatch.setattr(fast_mod, "bf16_support", lambda: "this CPU has no bf16 matrix instructions (test)")
    with pytest.raises(ValueError, match="precision='bf16' is not available here: .*use precision='fp32'"):
        FastDDPG(2, 1, cfg16, torch.Generator().manual_seed(0))
    # the controller falls back to fp32, says so on stderr and in its record, keyed as fp32
    c = make_controller("ddpg", "siso", profile="quick", precision="bf16", train_steps=300, warmup_steps=200)
    assert c.config.precision == "fp32" and "fell back" in c.precision_fallback
    info = c.prepare()
    assert info["precision"] == "fp32" and "no bf16" in info["precision_fallback"]


def test_online_noise_decays_with_learning_steps_and_restarts_with_relearning():
    """``online_noise_decay`` = N: the online σ falls linearly to ``online_noise_floor``·σ over N
    learning steps, holds there, and starts again from σ when learning turns back on after a
    switch-off; without it σ stays constant."""
    for bad in (0, -3, 2.5, True):
        with pytest.raises(ValueError, match="online_noise_decay"):
            DDPGConfig(online_noise_decay=bad)
    with pytest.raises(ValueError, match="online_noise_floor"):
        DDPGConfig(online_noise_floor=1.5)
    case = _short_plant_change()
    ctrl = make_controller("ddpg", case, profile="quick", seed=0, online_warmup_steps=0, online_noise_sigma=0.1,
                           online_noise_decay=10, online_noise_floor=0.3, switch_min_steps=1, switch_window=5)
    ctrl.prepare()
    ctrl.reset()
    sp = np.array([2.0])
    sigmas = []
    for t in range(15):                                   # 5ε off the setpoint: learning stays on
        m = Measurement(t, sp + 0.5, sp, np.zeros(0), np.array([1.0]))
        ctrl.act(m)
        sigmas.append(ctrl.agent.noise.sigma)
        ctrl.observe(m._replace(t=t + 1), np.array([1.0]))
    assert np.allclose(sigmas[:11], 0.1 * np.maximum(0.3, 1 - np.arange(11) / 10))
    assert np.allclose(sigmas[10:], 0.03)
    t = 15
    while ctrl.switch.learning:                           # on the setpoint: learning (and noise) off
        m = Measurement(t, sp.copy(), sp, np.zeros(0), np.array([1.0]))
        ctrl.act(m)
        ctrl.observe(m._replace(t=t + 1), np.array([1.0]))
        t += 1
    while not ctrl.switch.learning:                       # a large error: learning back on
        m = Measurement(t, sp + 1.0, sp, np.zeros(0), np.array([1.0]))
        ctrl.act(m)
        ctrl.observe(m._replace(t=t + 1), np.array([1.0]))
        t += 1
    ctrl.act(Measurement(t, sp + 1.0, sp, np.zeros(0), np.array([1.0])))
    assert ctrl.agent.noise.sigma == pytest.approx(0.1)   # exploration restarts at σ
    plain = make_controller("ddpg", case, profile="quick", seed=0, online_warmup_steps=0, online_noise_sigma=0.1)
    plain.prepare()
    plain.reset()
    for t in range(12):
        m = Measurement(t, sp + 0.5, sp, np.zeros(0), np.array([1.0]))
        plain.act(m)
        assert plain.agent.noise.sigma == pytest.approx(0.1)
        plain.observe(m._replace(t=t + 1), np.array([1.0]))


def test_keep_best_puts_the_learner_back_to_its_best_probe():
    """``switch_keep_best``: the learner's state at the best probe since learning (re)started is kept;
    a worse probe restores it (networks, targets, Adam), a better one replaces it; re-learning after
    a switch-off forgets it."""
    with pytest.raises(ValueError, match="switch_keep_best"):
        DDPGConfig(switch_keep_best=True)
    case = _short_plant_change()
    ctrl = make_controller("ddpg", case, profile="quick", seed=0, online_warmup_steps=0, switch_persist_on=1.0,
                           switch_probe_every=20, switch_persist_window=10, switch_min_steps=1,
                           switch_keep_best=True)
    ctrl.prepare()
    ctrl.reset()
    learner = ctrl.agent.learner
    ctrl._keep_best(2.0)                                   # first probe: remembered
    kept = {k: v.clone() for k, v in learner.state_dict().items() if isinstance(v, torch.Tensor)}
    steps = dict(learner.adam_step)
    learner.theta.add_(0.5)                                # learning moves the weights, targets, Adam
    learner.theta_t.add_(0.1)
    learner.adam_m.add_(1.0)
    learner.adam_step["actor"] += 5
    ctrl._keep_best(3.0)                                   # worse: back to the best
    assert ctrl._rollbacks == 1 and learner.adam_step == steps
    for k, v in learner.state_dict().items():
        if isinstance(v, torch.Tensor):
            assert torch.equal(v, kept[k]), k
    assert np.allclose(ctrl.policy(np.array([1.0]), np.array([2.0])),
                       ctrl.agent.numpy_policy()(np.array([1.0]), np.array([2.0])))
    learner.theta.add_(0.25)
    ctrl._keep_best(1.5)                                   # better: the new best, nothing restored
    better = learner.theta.clone()
    learner.theta.add_(0.25)
    ctrl._keep_best(1.5)                                   # equal: nothing restored
    assert not torch.equal(learner.theta, better) and ctrl._rollbacks == 1
    ctrl._keep_best(4.0)
    assert torch.equal(learner.theta, better) and ctrl._rollbacks == 2
    assert ctrl.stats()["switch_rollbacks"] == 2.0
    # a whole online run from reset(): the first probe is the best so far, a worse one rolls back
    ctrl.reset()
    assert ctrl._best_state is None and ctrl._rollbacks == 0
    sp = np.array([2.0])
    errors = {0: 0.2, 1: 0.4, 2: 0.15}                     # the error seen in each probe: 2ε, 4ε, 1.5ε
    t = 0
    while ctrl.switch.probes_done < 3:
        m = Measurement(t, sp + errors.get(ctrl.switch.probes_done, 0.3) if ctrl.switch.probing else sp + 0.5,
                        sp, np.zeros(0), np.array([1.0]))
        ctrl.act(m)
        ctrl.observe(m._replace(t=t + 1), np.array([1.0]))
        t += 1
    assert ctrl._rollbacks == 1 and ctrl._best_probe == pytest.approx(1.5)
    # learning back on after a switch-off (here: a probe that passed) forgets the best state
    for _ in range(60):                                    # on the setpoint: learning off, the probe passes
        m = Measurement(t, sp.copy(), sp, np.zeros(0), np.array([1.0]))
        ctrl.act(m)
        ctrl.observe(m._replace(t=t + 1), np.array([1.0]))
        t += 1
    assert not ctrl.switch.learning and not ctrl.switch.probing and ctrl._best_probe == 0.0
    while not ctrl.switch.learning:
        m = Measurement(t, sp + 1.0, sp, np.zeros(0), np.array([1.0]))
        ctrl.act(m)
        ctrl.observe(m._replace(t=t + 1), np.array([1.0]))
        t += 1
    assert ctrl._best_state is None and ctrl._best_probe == float("inf")
