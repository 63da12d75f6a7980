"""nmpc ipopt vs sqpmethod/qrqp: IAE rel diff, failures, act median µs per scenario (seed 0).

    nmpc_vs_ipopt.py [SCENARIOS] [EXTRA_JSON] [--seed N]   SCENARIOS: comma-separated, default every
    case's setpoints-* scenarios (the nominal plant on the grid's other setpoint schedules).
Protocol (bench/protocol.py): a case's nominal evaluation scenario (`siso`, `siso/nominal`) and a
seed outside the development seeds 0–9 are refused (exit 2, one line) before anything runs."""
import argparse, sys, json, numpy as np
sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parents[2]))
from bench import protocol
ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("scenarios", nargs="?", default=None, help="comma-separated scenario names")
ap.add_argument("extra", nargs="?", default="{}", help='per-solver config, e.g. {"ipopt": {...}}')
ap.add_argument("--seed", type=int, default=0, help="a development seed (default 0)")
a = ap.parse_args()
protocol.guard(seeds=[a.seed], scenarios=a.scenarios.split(",") if a.scenarios else [])
from plants.scenarios import make_world, scenario_names
cases = a.scenarios.split(",") if a.scenarios else [n for n in scenario_names()
                                                     if n.split("/", 1)[1].startswith("setpoints-")]
from controllers.mpc import NonlinearMPC, NonlinearMPCConfig
import bench.runner as runner
from bench.metrics import compute_metrics
extra = json.loads(a.extra)
for c in cases:
    out = {}
    for solver in ("ipopt", "sqpmethod"):
        case = make_world(c, a.seed)
        ctl = NonlinearMPC(case, NonlinearMPCConfig(solver=solver, **extra.get(solver, {})))
        ctl.prepare()
        tr = runner.run_closed_loop(case, ctl, seed=a.seed, name="nmpc")
        m = compute_metrics(tr)
        out[solver] = (m, tr, ctl.stats())
    mi, ms = out["ipopt"][0], out["sqpmethod"][0]
    keys = [k for k in mi if k.startswith("iae")]
    rel = max(abs(ms[k] - mi[k]) / max(abs(mi[k]), 1e-12) for k in keys)
    du = np.max(np.abs(out["ipopt"][1].u - out["sqpmethod"][1].u))
    print(f"{c:28s} iae {[round(mi[k],6) for k in keys]} rel {rel:.2e} max|du| {du:.2e} "
          f"act ipopt {mi['act_us_median']:.0f} sqp {ms['act_us_median']:.0f} µs  fails "
          f"{out['ipopt'][2].get('solve_failures')} / {out['sqpmethod'][2].get('solve_failures')} stats {out['sqpmethod'][2]}", flush=True)
