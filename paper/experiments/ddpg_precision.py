"""DDPG standard profile per (scenario, seed, precision): train on the nominal case (or load from
cache), score on the selection set (20 fixed training episodes, SELECT_SEED) and on a scenario that
is not the evaluation one (e.g. siso/noise-1, siso/setpoints-wide).
Usage: ddpg_precision.py SCENARIO SEED PRECISION [AGENT_CACHE]  -> one JSON line (the cache holds the
trained agents; an agent already there is loaded, not retrained).
Protocol (bench/protocol.py): SEED a development seed 0–9, SCENARIO not a case's nominal evaluation
scenario (`siso`, `siso/nominal`); either exits 2 with one line."""
import json, sys, time
sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parents[2]))
from bench import protocol
if len(sys.argv) < 4:
    sys.exit(__doc__)
scenario, prec = sys.argv[1], sys.argv[3]
try:
    seed = int(sys.argv[2])
except ValueError:
    sys.exit(f"ddpg_precision.py: SEED must be an integer, got {sys.argv[2]!r}")
protocol.guard(seeds=[seed], scenarios=[scenario])
from controllers.ddpg.networks import setup_torch
setup_torch()
import plants
from plants.scenarios import make_world
from controllers import make_controller
from controllers.ddpg.train import validate, SELECT_SEED
from bench.profiles import get_profile
from bench.runner import run_closed_loop
from bench.metrics import compute_metrics
case_name = scenario.split("/", 1)[0]
cache = sys.argv[4] if len(sys.argv) > 4 else "results/precision_agents"
case = plants.make_case(case_name, seed=seed)
cfg = dict(get_profile("standard").controller_config("ddpg", seed))
cfg.update(cache_dir=cache, precision=prec)
c = make_controller("ddpg", case, **cfg)
t0 = time.perf_counter()
info = c.prepare()
prep = time.perf_counter() - t0
sel = validate(c.agent, case, c.config, c.reward_name, episodes=20, seed=SELECT_SEED)["val_tail_err_over_eps"]
m = compute_metrics(run_closed_loop(make_world(scenario, seed), c, seed=seed, name="ddpg"))
print(json.dumps({"scenario": scenario, "seed": seed, "precision": prec, "train_s": info.get("train_s"), "prepare_s": prep,
                  "selection_tail_err_over_eps": sel, "selected_val": info.get("selected_val_tail_err_over_eps"),
                  "selected_step": info.get("selected_step"), "offset_over_eps": m["offset_over_eps"], "iae_norm": m["iae_norm"],
                  "updates_per_s": (info.get("updates") or 0) / max(info.get("train_s") or 1, 1e-9)}), flush=True)
