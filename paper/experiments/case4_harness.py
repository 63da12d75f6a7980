"""Scratch harness for issue 17 (case 4): online DDPG on NON-evaluation plant-change scenarios.

python harness.py TAG --sp 4 --change gain=0.5 --seeds 0 1 --variant online [--opt key=value ...]
python harness.py TAG --tuning-set --seeds 0 1 2 [--pairs 0 1 2] [--opt ...]   # the documented set
Appends one JSON line per run to results/case4/results.jsonl (folder: $CASE4_OUT).
Summary per tag: case4_summary.py TAG ...  (paper/decisions.md "Case 4").
Protocol (bench/protocol.py): seeds 0–9 only, and never the evaluation scenario (setpoint 2, gain × 2
at t = 3000 s); either exits 2 with one line before anything runs."""
from __future__ import annotations

import argparse, dataclasses, json, os, sys, time
sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parents[2]))
import numpy as np

from bench import protocol

HERE = os.environ.get("CASE4_OUT", os.path.join("results", "case4"))   # made when a run starts


#: the tuning set of plant changes (setpoint, change), none of them the evaluation scenario
#: (setpoint 2, gain ×2): sessions 6–8 used the first four, session 9 all six
TUNING_SET = ((3.0, "gain=2.5"), (5.0, "gain=0.5"), (4.0, "pole=0.7"), (6.0, "gain=1.5"),
              (2.5, "gain=2.5"), (7.0, "gain=2"))


def scenario(sp: float, change: dict, seed: int, n: int = 6000, t_change: int = 3000):
    import plants
    from plants.cases import PlantChange, segments_from
    case = plants.make_case("plant_change", seed=seed)
    return dataclasses.replace(case, segments=segments_from([[sp]], n), d=np.zeros((n + 1, 0)),
                               events=(PlantChange(t_change, **change),))


def parse_change(s: str) -> dict:
    out, params = {}, {}
    for part in s.split(","):
        k, v = part.split("=")
        if k == "gain":
            out["gain_factor"] = float(v)
        else:
            params[k] = float(v)
    if params:
        out["params"] = params
    return out


def noise_free_offset(ctrl, plant, y0, sp, steps=300):
    """Steady |e|/ε of the current deterministic policy on ``plant`` from y0 (noise off)."""
    x = np.array([y0], float)
    spv = np.array([sp])
    for _ in range(steps):
        u = np.clip(ctrl.policy(x, spv), plant.u_min, plant.u_max)
        x = plant.step(x, u)
    return float(abs(x[0] - sp) / 0.1)


def run(tag, sp, change_s, seed, variant, opts):
    from controllers import make_controller
    from bench.runner import run_closed_loop
    from bench.metrics import compute_metrics
    change = parse_change(change_s)
    case = scenario(sp, change, seed)
    kw = dict(profile="standard", seed=seed, variant=variant, **opts)
    if variant == "pretrained":
        kw["cache_dir"] = os.path.join(HERE, "agents")
    ctrl = make_controller("ddpg", case, **kw)
    ctrl.prepare()
    # diagnostics: wrap observe
    log = {"learning": [], "probe": []}
    orig_observe = ctrl.observe
    step = {"t": 0}

    def observe(m, u):
        orig_observe(m, u)
        t = step["t"]; step["t"] += 1
        log["learning"].append(bool(ctrl.switch.learning))
        if t % 100 == 99:
            log["probe"].append((t + 1, noise_free_offset(ctrl, case.plant_at(t + 1), float(m.y[0]), sp),
                                 len(ctrl.agent.replay)))
    ctrl.observe = observe
    t0 = time.time()
    traj = run_closed_loop(case, ctrl, seed=seed)
    wall = time.time() - t0
    m = compute_metrics(traj)
    e = (traj.y[:, 0] - sp) / 0.1
    rec = {"tag": tag, "sp": sp, "change": change_s, "seed": seed, "variant": variant, "opts": opts,
           "t_learn": m["t_learn"], "t_recover": m["t_recover"], "wall_s": round(wall, 1),
           "toggles": ctrl.switch.toggles, "reasons": getattr(ctrl.switch, "reasons", []), "stats": ctrl.stats(),
           "end_abs_e": float(np.abs(e[-200:]).mean()), "pre_abs_e": float(np.abs(e[2800:3000]).mean()),
           "probe": log["probe"]}
    with open(os.path.join(HERE, "results.jsonl"), "a") as fh:
        fh.write(json.dumps(rec, default=float) + "\n")
    np.savez_compressed(os.path.join(HERE, "traj", f"{tag}_sp{sp}_{change_s}_{variant}_s{seed}.npz"),
                        y=traj.y[:, 0], u=traj.u[:, 0], learning=np.array(log["learning"]))
    print(f"{tag} sp={sp} {change_s} {variant} seed={seed}: t_learn={m['t_learn']} t_recover={m['t_recover']} "
          f"end|e|/eps={rec['end_abs_e']:.2f} toggles={ctrl.switch.toggles[:12]} wall={wall:.0f}s", flush=True)
    return rec


def parse_opt(s):
    k, v = s.split("=", 1)
    try:
        v = json.loads(v)
    except json.JSONDecodeError:
        pass
    return k, v


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("tag")
    ap.add_argument("--sp", type=float, nargs="+", default=[4.0])
    ap.add_argument("--change", nargs="+", default=["gain=0.5"])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--variant", default="online")
    ap.add_argument("--opt", nargs="*", default=[])
    ap.add_argument("--tuning-set", action="store_true", help="the TUNING_SET pairs instead of --sp × --change")
    ap.add_argument("--pairs", type=int, nargs="+", default=None, help="with --tuning-set: these pairs only")
    a = ap.parse_args()
    if a.tuning_set:
        pairs = [TUNING_SET[i] for i in (a.pairs if a.pairs is not None else range(len(TUNING_SET)))]
    else:
        pairs = [(sp, ch) for sp in a.sp for ch in a.change]
    # development seeds only, and no pair that rebuilds the evaluation scenario (bench/protocol.py)
    protocol.guard(seeds=a.seeds)
    protocol.guard(case=[scenario(sp, parse_change(ch), 0) for sp, ch in pairs])
    os.makedirs(os.path.join(HERE, "traj"), exist_ok=True)
    opts = dict(parse_opt(s) for s in a.opt)
    for sp, ch in pairs:
        for seed in a.seeds:
            run(a.tag, sp, ch, seed, a.variant, opts)
