"""Updates/s of the fast DDPG update with the numba kernels compiled for 256-bit vectors (LLVM's
default tuning on this CPU) against 512-bit ones (``kernels._wide_vectors``, the default on an
AVX-512 CPU): ``benchmark_precisions`` in alternating subprocesses, each with its own numba cache,
plus a bit-for-bit check of the final weights (paper/decisions.md "Kernel vector width").

    .venv/bin/python paper/experiments/ddpg_vector_width.py [ROUNDS] [SECONDS] [pair]

Protocol (bench/protocol.py): no case, scenario or benchmark seed — update throughput on synthetic
replay data from fixed torch generators (0, 1) — so there is nothing for its guard to refuse.
"""
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import llvmlite.binding as ll
import numpy as np

ROOT = Path(__file__).resolve().parents[2]
CHILD = """
import hashlib, json, sys, torch
from controllers.ddpg.networks import setup_torch
setup_torch()
from controllers.ddpg.perf import benchmark_precisions
from controllers.ddpg.config import DDPGConfig
from controllers.ddpg.fast import FastDDPG
from controllers.ddpg.replay import ReplayMemory
out = benchmark_precisions(float(sys.argv[1]))
gen = torch.Generator().manual_seed(0)
rm = ReplayMemory(5000, 4, 2, gen); rm.data.uniform_(-1, 1, generator=gen); rm.size = 5000
f = FastDDPG(4, 2, DDPGConfig("paper"), torch.Generator().manual_seed(1))
for _ in range(200): f.update(rm.sample(32))
out["theta_sha"] = hashlib.sha256(f.theta.numpy().tobytes()).hexdigest()[:16]
print(json.dumps(out))
"""


def run(width: str, seconds: float, cache: str) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CPU_FEATURES"}
    env["NUMBA_CACHE_DIR"] = cache
    if width == "256":
        env["NUMBA_CPU_FEATURES"] = ll.get_host_cpu_features().flatten()
    p = subprocess.run([sys.executable, "-c", CHILD, str(seconds)], cwd=ROOT, env=env, capture_output=True,
                       text=True, check=True)
    return json.loads(p.stdout.strip().splitlines()[-1])


def run_pair(width: str, seconds: float, cache: str) -> list[dict]:
    """Two children at once (both cores busy, as in ``make bench``'s two workers)."""
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CPU_FEATURES"}
    env["NUMBA_CACHE_DIR"] = cache
    if width == "256":
        env["NUMBA_CPU_FEATURES"] = ll.get_host_cpu_features().flatten()
    procs = [subprocess.Popen([sys.executable, "-c", CHILD, str(seconds)], cwd=ROOT, env=env,
                              stdout=subprocess.PIPE, text=True) for _ in range(2)]
    return [json.loads(p.communicate()[0].strip().splitlines()[-1]) for p in procs]


def main() -> None:
    """``ROUNDS SECONDS [pair]``: with ``pair`` two children run at once per measurement."""
    rounds = int(sys.argv[1]) if len(sys.argv) > 1 else 3
    seconds = float(sys.argv[2]) if len(sys.argv) > 2 else 6.0
    pair = len(sys.argv) > 3 and sys.argv[3] == "pair"
    res: dict[str, list[dict]] = {"256": [], "512": []}
    with tempfile.TemporaryDirectory() as tmp:
        for w in ("256", "512"):                  # compile both once (not timed)
            run(w, 0.5, f"{tmp}/{w}")
        for r in range(rounds):
            for w in (("256", "512") if r % 2 == 0 else ("512", "256")):
                if pair:
                    res[w].extend(run_pair(w, seconds, f"{tmp}/{w}"))
                else:
                    res[w].append(run(w, seconds, f"{tmp}/{w}"))
    keys = [k for k in res["256"][0] if k.startswith("updates_per_s")]
    print(f"{'metric':28s} {'256-bit':>10s} {'512-bit':>10s} {'ratio':>7s}")
    for k in keys:
        a = float(np.median([d[k] for d in res["256"]]))
        b = float(np.median([d[k] for d in res["512"]]))
        print(f"{k:28s} {a:10.1f} {b:10.1f} {b / a:7.3f}")
    shas = {w: {d["theta_sha"] for d in res[w]} for w in res}
    print("weights after 200 updates identical:", shas["256"] == shas["512"] and len(shas["256"]) == 1, shas)


if __name__ == "__main__":
    main()
