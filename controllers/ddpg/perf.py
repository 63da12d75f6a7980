"""Throughput of the DDPG update and the action call (what ``python -m bench perf`` reports).

    >>> from controllers.ddpg.perf import benchmark_updates
    >>> benchmark_updates(3.0)
    {'updates_per_s_fast': …, 'updates_per_s_reference': …, 'act_us_median': …, …}

``benchmark_precisions`` times the portable fp32 products against MKL's and bf16 at minibatch 32 and
256 side by side.

One thread, ``torch.set_flush_denormal(True)``, the paper's networks (400–300, batch norm),
minibatch 32, the siso sizes (state ⟨y, y_sp⟩, one input); minibatches are drawn from a full
replay memory of random transitions, so sampling is included.  The networks are first trained
for a few hundred updates so the weights are not at their initial values.

Run as a script: ``python -m controllers.ddpg.perf [seconds]``.
"""
from __future__ import annotations

import time

import numpy as np
import torch

from .agent import NumpyPolicy, Scaling
from .config import DDPGConfig
from .fast import FastDDPG
from .networks import ReferenceDDPG, fold_policy, setup_torch
from .replay import ReplayMemory

__all__ = ["benchmark_updates", "benchmark_precisions", "PRODUCTS"]


def _rates(learner, replay: ReplayMemory, seconds: float, batch: int, windows: int = 5) -> list[float]:
    """Updates per second in ``windows`` consecutive windows of ``seconds / windows`` each (the
    machine is shared: the median of several windows is steadier than one long average)."""
    for _ in range(20):
        learner.update(replay.sample(batch))
    out = []
    for _ in range(windows):
        n, t0 = 0, time.perf_counter()
        while True:
            for _ in range(10):
                learner.update(replay.sample(batch))
            n += 10
            dt = time.perf_counter() - t0
            if dt >= seconds / windows:
                out.append(n / dt)
                break
    return out


def benchmark_updates(seconds: float = 3.0, *, act_calls: int = 5000) -> dict[str, float]:
    """Updates per second of the fast and the reference (autograd) implementation — the median
    of five windows over ``seconds`` of each, and the fast one's slowest and fastest window —
    and the median wall time of the numpy policy's action call in µs."""
    setup_torch()
    cfg = DDPGConfig("paper")
    ns, nu, B = 2, 1, cfg.batch_size
    gen = torch.Generator().manual_seed(0)
    replay = ReplayMemory(cfg.replay_size, ns, nu, gen)
    rows = torch.rand(cfg.replay_size, 2 * ns + nu + 1, generator=gen) * 2 - 1
    replay.data.copy_(rows)
    replay.size = cfg.replay_size
    fast = FastDDPG(ns, nu, cfg, torch.Generator().manual_seed(1))
    ref = ReferenceDDPG(ns, nu, cfg, torch.Generator().manual_seed(1))
    for _ in range(300):
        fast.update(replay.sample(B))
    fast_rates = _rates(fast, replay, seconds, B)
    ref_rates = _rates(ref, replay, seconds, B)
    fast_rate, ref_rate = float(np.median(fast_rates)), float(np.median(ref_rates))

    # one output, one input, unclipped inputs (the values do not change the cost of a call)
    sc = Scaling(np.zeros(ns), np.ones(ns), np.zeros(nu), np.ones(nu), ny=1, nd=0)
    policy = NumpyPolicy(fold_policy(fast.actor_params(), cfg.bn_eps, sc), sc)
    y, ysp = np.array([3.0]), np.array([4.0])
    ns_ = np.empty(act_calls, dtype=np.int64)
    clock = time.perf_counter_ns
    for _ in range(200):
        policy(y, ysp)
    for i in range(act_calls):
        t0 = clock()
        policy(y, ysp)
        ns_[i] = clock() - t0
    return {"updates_per_s_fast": fast_rate, "updates_per_s_fast_min": min(fast_rates),
            "updates_per_s_fast_max": max(fast_rates), "updates_per_s_reference": ref_rate,
            "speedup": fast_rate / ref_rate, "act_us_median": float(np.median(ns_)) / 1e3,
            "act_us_p95": float(np.percentile(ns_, 95)) / 1e3, "batch_size": float(B), "threads": 1.0,
            **benchmark_precisions(seconds)}


#: the product implementations ``benchmark_precisions`` compares: (precision, matmul) per name
PRODUCTS = {"portable": ("fp32", "portable"), "mkl": ("fp32", "mkl"), "bf16": ("bf16", "portable")}


def benchmark_precisions(seconds: float = 3.0, batches: tuple[int, ...] = (32, 256), rounds: int = 3,
                         ns: int = 4, nu: int = 2) -> dict[str, float]:
    """Updates/s of the fast implementation with each product implementation (``PRODUCTS``:
    the portable fp32 kernel, MKL's fp32 ``torch.mm``, bf16 on oneDNN where the CPU has bf16
    units) at each minibatch size (the column's sizes: 4 states, 2 inputs), measured side by side:
    ``rounds`` rotating windows of ``seconds / (len·rounds)`` each, medians.
    ``portable_cost_b<B>`` = MKL's rate / the portable one's (what portability costs);
    ``bf16_speedup_b<B>`` = bf16 / portable; ``bf16_supported`` 0 or 1."""
    from .fast import bf16_support
    names = [n for n in PRODUCTS if n != "bf16" or bf16_support() is None]
    out: dict[str, float] = {"bf16_supported": float("bf16" in names)}
    gen = torch.Generator().manual_seed(0)
    replay = ReplayMemory(20_000, ns, nu, gen)
    replay.data.copy_(torch.rand(20_000, 2 * ns + nu + 1, generator=gen) * 2 - 1)
    replay.size = 20_000
    for B in batches:
        learners = {n: FastDDPG(ns, nu, DDPGConfig("paper", precision=PRODUCTS[n][0], matmul=PRODUCTS[n][1],
                                                   batch_size=B), torch.Generator().manual_seed(1))
                    for n in names}
        for f in learners.values():   # away from the initial weights; buffers allocated
            for _ in range(50):
                f.update(replay.sample(B))
        rates: dict[str, list[float]] = {n: [] for n in names}
        for r in range(rounds):
            for n in names[r % len(names):] + names[:r % len(names)]:       # rotate the order
                rates[n].append(float(np.median(_rates(learners[n], replay, seconds / (len(names) * rounds), B,
                                                       windows=1))))
        for n in names:
            out[f"updates_per_s_{n}_b{B}"] = float(np.median(rates[n]))
        out[f"portable_cost_b{B}"] = out[f"updates_per_s_mkl_b{B}"] / out[f"updates_per_s_portable_b{B}"]
        if "bf16" in rates:
            out[f"bf16_speedup_b{B}"] = out[f"updates_per_s_bf16_b{B}"] / out[f"updates_per_s_portable_b{B}"]
    return out


if __name__ == "__main__":  # pragma: no cover
    import sys
    res = benchmark_updates(float(sys.argv[1]) if len(sys.argv) > 1 else 3.0)
    for k, v in res.items():
        print(f"{k:24s} {v:10.2f}")
