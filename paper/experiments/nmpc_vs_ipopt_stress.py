"""nmpc default (sqpmethod + ipopt fallback) vs ipopt-only on every stressed scenario, seed 0.

    nmpc_vs_ipopt_stress.py [PREFIX] [--seed N]   e.g. siso/ or mimo/mismatch (the stressed scenarios only)
Protocol (bench/protocol.py): the nominal evaluation scenarios are not run; PREFIX naming one
(`siso`, `siso/nominal`) or a seed outside the development seeds 0–9 is refused (exit 2, one line)."""
import argparse, sys, numpy as np, time
sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parents[2]))
from bench import protocol
ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("prefix", nargs="?", default="", help="run the stressed scenarios whose name starts with it")
ap.add_argument("--seed", type=int, default=0, help="a development seed (default 0)")
a = ap.parse_args()
protocol.guard(seeds=[a.seed], scenarios=[a.prefix] if a.prefix else [])
from plants.scenarios import make_world, scenario_names
names = [n for n in scenario_names() if not protocol.is_nominal_scenario(n) and n.startswith(a.prefix)]
from controllers.mpc import NonlinearMPC, NonlinearMPCConfig
from plants import make_case
import bench.runner as runner
from bench.metrics import compute_metrics
worst = 0
for c in names:
    res = {}
    for label, cfg in (("ipopt", NonlinearMPCConfig(solver="ipopt")), ("sqp", NonlinearMPCConfig())):
        case = make_world(c, a.seed)
        ctl = NonlinearMPC(make_case(c.split("/")[0], a.seed), cfg); ctl.prepare()   # designed on the nominal case
        tr = runner.run_closed_loop(case, ctl, seed=a.seed, name="nmpc")
        res[label] = (compute_metrics(tr), ctl.stats())
    mi, ms = res["ipopt"][0], res["sqp"][0]
    keys = [k for k in mi if k.startswith("iae")]
    rel = max(abs(ms[k] - mi[k]) / max(abs(mi[k]), 1e-12) for k in keys)
    worst = max(worst, rel)
    print(f"{c:32s} rel {rel:.1e} act {mi['act_us_median']:6.0f} {ms['act_us_median']:6.0f}  fail ipopt {res['ipopt'][1]['solve_failures']:.0f} "
          f"sqp {res['sqp'][1]['solve_failures']:.0f} fb {res['sqp'][1]['fallback_solves']:.0f}", flush=True)
print("worst rel", worst)
