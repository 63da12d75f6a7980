"""CPU time per DDPG update at minibatch 256 (column sizes), fp32 against bf16, split into the
products, the bf16 conversions and each numba kernel (paper/decisions.md "DDPG in bfloat16").
Protocol (bench/protocol.py): no case, scenario or benchmark seed — synthetic replay data from fixed
torch generators (0, 1) — so there is nothing for its guard to refuse."""
import sys, time, torch, numpy as np
sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parents[2]))
from controllers.ddpg.config import DDPGConfig
from controllers.ddpg.fast import FastDDPG
from controllers.ddpg import fast as F
from controllers.ddpg.replay import ReplayMemory
from controllers.ddpg.networks import setup_torch
setup_torch()
B = 256
acc = {}
def timed(name, fn):
    def w(*a, **k):
        t0 = time.process_time(); r = fn(*a, **k); acc[name] = acc.get(name, 0) + time.process_time() - t0; return r
    return w
for prec in ("fp32", "bf16"):
    cfg = DDPGConfig("paper", precision=prec, batch_size=B)
    ns, nu = 4, 2
    gen = torch.Generator().manual_seed(0)
    replay = ReplayMemory(20000, ns, nu, gen)
    replay.data.copy_(torch.rand(20000, 2 * ns + nu + 1, generator=gen) * 2 - 1); replay.size = 20000
    f = FastDDPG(ns, nu, cfg, torch.Generator().manual_seed(1))
    for _ in range(50): f.update(replay.sample(B))
    acc.clear()
    for k in list(vars(F.K)):
        if k in F.K.__all__ and callable(getattr(F.K, k)): setattr(F.K, k, timed(k, getattr(F.K, k)))
    if prec == "bf16":
        f._to_bf16 = timed("to_bf16", f._to_bf16)
        orig_mm = torch.mm
        torch.mm = timed("torch.mm", orig_mm)
    f._update = timed("update", f._update)
    n = 300
    for _ in range(n): f.update(replay.sample(B))
    print(prec, {k: round(v / n * 1e6) for k, v in sorted(acc.items(), key=lambda kv: -kv[1])})
    import importlib; importlib.reload(F.K)
    if prec == "bf16": torch.mm = orig_mm
