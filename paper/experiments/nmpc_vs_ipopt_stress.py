"""nmpc default (sqpmethod + ipopt fallback) vs ipopt-only on every scenario, seed 0."""
import sys, numpy as np, time
sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parents[2]))
from controllers.mpc import NonlinearMPC, NonlinearMPCConfig
from plants import make_case
from plants.scenarios import make_world, scenario_names
import bench.runner as runner
from bench.metrics import compute_metrics
names = ["siso", "mimo", "hvac", "plant_change"] + list(scenario_names())
if len(sys.argv) > 1: names = [n for n in names if n.startswith(sys.argv[1])]
worst = 0
for c in names:
    res = {}
    for label, cfg in (("ipopt", NonlinearMPCConfig(solver="ipopt")), ("sqp", NonlinearMPCConfig())):
        case = make_world(c, 0) if "/" in c else make_case(c, 0)
        ctl = NonlinearMPC(make_case(c.split("/")[0], 0), cfg); ctl.prepare()   # designed on the nominal case
        tr = runner.run_closed_loop(case, ctl, seed=0, name="nmpc")
        res[label] = (compute_metrics(tr), ctl.stats())
    mi, ms = res["ipopt"][0], res["sqp"][0]
    keys = [k for k in mi if k.startswith("iae")]
    rel = max(abs(ms[k] - mi[k]) / max(abs(mi[k]), 1e-12) for k in keys)
    worst = max(worst, rel)
    print(f"{c:32s} rel {rel:.1e} act {mi['act_us_median']:6.0f} {ms['act_us_median']:6.0f}  fail ipopt {res['ipopt'][1]['solve_failures']:.0f} "
          f"sqp {res['sqp'][1]['solve_failures']:.0f} fb {res['sqp'][1]['fallback_solves']:.0f}", flush=True)
print("worst rel", worst)
