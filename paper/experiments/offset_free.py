"""An SB3 formulation (options of controllers.sb3.SB3Config) on a case's stressed scenarios, development seeds.

    offset_free.py CASE 'JSON_OPTIONS' --seeds 0,1,2 [--steps N] [--tag TAG]
e.g. offset_free.py siso '{"algo": "TD3", "integral": 20}'.  Trains once per seed at the standard
budget of CASE (or --steps), caches the models under results/experiments/offset_free/, runs every
stressed scenario of CASE and prints offset/ε and iae_norm per scenario and seed, and the count of
scenarios whose mean offset is within 2ε (the stress suite's "held").
Protocol (bench/protocol.py): development seeds only; the nominal evaluation scenario is not run."""
import argparse, json, sys, time
from pathlib import Path
sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
from bench import protocol
ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("case")
ap.add_argument("options", help="SB3Config fields as JSON")
ap.add_argument("--seeds", default="0,1,2")
ap.add_argument("--steps", type=int, default=None)
ap.add_argument("--only", default="", help="run only the stressed scenarios whose name contains this")
a = ap.parse_args()
seeds = [int(s) for s in a.seeds.split(",")]
# CASE alone means its stressed scenarios; CASE/nominal (or CASE/anything naming it) is refused
protocol.guard(seeds=seeds, scenarios=[a.case if "/" in a.case else a.case + "/"])
a.case = a.case.split("/")[0]
import numpy as np
from plants import make_case
from plants.scenarios import make_world, scenario_names
from controllers import make_controller
import bench.runner as runner
from bench.metrics import compute_metrics
opts = json.loads(a.options)
if a.steps:
    opts["train_steps"] = a.steps
cache = str(Path(__file__).resolve().parents[2] / "results" / "experiments" / "offset_free")
names = [n for n in scenario_names(a.case) if not protocol.is_nominal_scenario(n) and a.only in n]
table = {n: [] for n in names}
for seed in seeds:
    ctl = make_controller("sb3", make_case(a.case, seed=seed), profile="standard", seed=seed, cache_dir=cache, **opts)
    t0 = time.process_time()
    info = ctl.prepare()
    print(f"seed {seed}: trained/loaded in {time.process_time() - t0:.0f} CPU-s, {info.get('train_steps')} steps", flush=True)
    for n in names:
        m = compute_metrics(runner.run_closed_loop(make_world(n, seed), ctl, seed=seed, name="sb3"))
        table[n].append((m["offset_over_eps"], m["iae_norm"]))
        print(f"  {n:32s} offset/ε {m['offset_over_eps']:7.2f}  iae_norm {m['iae_norm']:7.2f}", flush=True)
held = 0
print(f"\n{a.options}  seeds {seeds}")
for n, rows in table.items():
    off = float(np.mean([r[0] for r in rows]))
    held += off <= 2.0
    print(f"{n:32s} mean offset/ε {off:7.2f}  per seed {' '.join(f'{r[0]:.2f}' for r in rows)}  iae_norm {np.mean([r[1] for r in rows]):.2f}")
print(f"held within 2ε: {held} of {len(table)}")
