"""``python -m bench perf``: action time of every controller on every case, measured exactly as in
the runner (``perf_counter_ns`` around ``act``, warm-up excluded), one cell at a time, plus the
training throughput of every controller class that offers a ``benchmark_training(seconds) -> dict``
hook (DDPG: gradient updates/s).  Prints a table and writes ``perf.csv`` (component, case, metric,
value)."""
from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any, Callable

import pandas as pd

import plants

from .experiment import Cell, _single_thread, build_controller
from .io import atomic_write_text
from .metrics import compute_metrics
from .profiles import case_names, controller_entry, controllers_for_case, get_profile
from .runner import run_closed_loop

__all__ = ["run_perf", "PERF_COLUMNS"]

PERF_COLUMNS = ["component", "case", "metric", "value"]


def run_perf(out: str | Path | None = None, cases: list[str] | None = None, controllers: list[str] | None = None,
             ddpg_seconds: float = 3.0, echo: Callable[[str], Any] = print) -> pd.DataFrame:
    """Time every (controller, case) pair once (quick budget: the network of a learner, hence its
    action time, is the same in every profile) and each controller class's training throughput."""
    _single_thread()
    profile = get_profile("quick")
    rows: list[tuple[str, str, str, float]] = []
    timed: list[str] = []
    for case in cases or case_names():
        for ctrl in controllers or controllers_for_case(case):
            if not controller_entry(ctrl).applies_to(plants.make_case(case)):
                continue
            case_obj, c = build_controller(Cell(case, ctrl, 0), profile)
            timed.append(ctrl)
            t0 = time.perf_counter()
            c.prepare(progress=False)
            prep = time.perf_counter() - t0
            m = compute_metrics(run_closed_loop(case_obj, c, seed=0, name=ctrl))
            for k in ("act_us_median", "act_us_p95", "act_us_max"):
                rows.append((ctrl, case, k, m[k]))
            rows.append((ctrl, case, "prepare_s", prep))
            echo(f"{ctrl:>16s} {case:>13s}  act median {m['act_us_median']:9.1f} µs  p95 {m['act_us_p95']:9.1f} µs")
    classes = {}
    for ctrl in dict.fromkeys(timed):
        cls = controller_entry(ctrl).cls()
        classes.setdefault(cls, ctrl)
    for cls, ctrl in classes.items():
        hook = getattr(cls, "benchmark_training", None)
        if not callable(hook):
            continue
        component = f"{cls.name}_training"
        for k, v in hook(seconds=ddpg_seconds).items():
            if isinstance(v, (int, float)):
                rows.append((component, "-", k, float(v)))
                echo(f"{component:>16s} {'-':>13s}  {k} = {v:.1f}")
    df = pd.DataFrame(rows, columns=PERF_COLUMNS)
    if out is not None:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        atomic_write_text(out / "perf.csv", df.to_csv(index=False, float_format="%.6g"))
        echo(f"wrote {out / 'perf.csv'}")
    sys.stdout.flush()
    return df
