"""nmpc ipopt vs sqpmethod/qrqp: IAE rel diff, failures, act median µs per case (seed 0)."""
import sys, json, numpy as np
sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parents[2]))
from controllers.mpc import NonlinearMPC, NonlinearMPCConfig
from plants import make_case
from plants.scenarios import make_world
import bench.runner as runner
from bench.metrics import compute_metrics
cases = sys.argv[1].split(",") if len(sys.argv) > 1 else ["siso", "mimo", "hvac", "plant_change"]
extra = json.loads(sys.argv[2]) if len(sys.argv) > 2 else {}
for c in cases:
    out = {}
    for solver in ("ipopt", "sqpmethod"):
        case = make_world(c, 0) if "/" in c else make_case(c, 0)
        ctl = NonlinearMPC(case, NonlinearMPCConfig(solver=solver, **extra.get(solver, {})))
        ctl.prepare()
        tr = runner.run_closed_loop(case, ctl, seed=0, name="nmpc")
        m = compute_metrics(tr)
        out[solver] = (m, tr, ctl.stats())
    mi, ms = out["ipopt"][0], out["sqpmethod"][0]
    keys = [k for k in mi if k.startswith("iae")]
    rel = max(abs(ms[k] - mi[k]) / max(abs(mi[k]), 1e-12) for k in keys)
    du = np.max(np.abs(out["ipopt"][1].u - out["sqpmethod"][1].u))
    print(f"{c:28s} iae {[round(mi[k],6) for k in keys]} rel {rel:.2e} max|du| {du:.2e} "
          f"act ipopt {mi['act_us_median']:.0f} sqp {ms['act_us_median']:.0f} µs  fails "
          f"{out['ipopt'][2].get('solve_failures')} / {out['sqpmethod'][2].get('solve_failures')} stats {out['sqpmethod'][2]}", flush=True)
