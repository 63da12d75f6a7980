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

import numpy as np
import pandas as pd

import plants

from .experiment import _single_thread
from .io import atomic_write_text
from .metrics import compute_metrics
from .profiles import case_names, controller_entry, controllers_for_case, get_profile
from .runner import run_closed_loop

__all__ = ["run_perf", "PERF_COLUMNS"]

PERF_COLUMNS = ["component", "case", "metric", "value"]


def run_perf(out: str | Path | None = None, cases: list[str] | None = None, controllers: list[str] | None = None,
             ddpg_seconds: float = 3.0, echo: Callable[[str], Any] = print, variant_runs: int = 3) -> pd.DataFrame:
    """Time every (controller, case) pair once (quick budget: the network of a learner, hence its
    action time, is the same in every profile) and each controller class's training throughput.
    A class's ``perf_variants`` are timed side by side with its default configuration:
    ``variant_runs`` closed-loop runs of each, alternating, medians of the per-run figures, and
    the variant's median over the default's (``act_median_ratio``)."""
    _single_thread()
    profile = get_profile("quick")
    rows: list[tuple[str, str, str, float]] = []
    timed: list[str] = []
    for case in cases or case_names():
        for ctrl in controllers or controllers_for_case(case):
            if not controller_entry(ctrl).applies_to(plants.make_case(case)):
                continue
            timed.append(ctrl)
            variants = dict(getattr(controller_entry(ctrl).cls(), "perf_variants", {}) or {})
            runs = variant_runs if variants else 1
            built = {label: _prepared(case, ctrl, profile, options)
                     for label, options in {None: {}, **variants}.items()}
            figures: dict[str | None, list[dict[str, float]]] = {label: [] for label in built}
            for r in range(runs):
                for label in (list(built) if r % 2 == 0 else list(reversed(list(built)))):
                    case_obj, c, _ = built[label]
                    m = compute_metrics(run_closed_loop(case_obj, c, seed=0, name=ctrl))
                    figures[label].append(m)
            for label, ms in figures.items():
                component = ctrl if label is None else f"{ctrl}[{label}]"
                for k in ("act_us_median", "act_us_p95", "act_us_max"):
                    rows.append((component, case, k, float(np.median([m[k] for m in ms]))))
                rows.append((component, case, "prepare_s", built[label][2]))
                med, p95 = (float(np.median([m[k] for m in ms])) for k in ("act_us_median", "act_us_p95"))
                line = f"{component:>16s} {case:>13s}  act median {med:9.1f} µs  p95 {p95:9.1f} µs"
                if label is not None:
                    base = float(np.median([m["act_us_median"] for m in figures[None]]))
                    rows.append((component, case, "act_median_ratio", med / base))
                    line += f"  = {med / base:.2f} × {ctrl}"
                echo(line)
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


def _prepared(case: str, ctrl: str, profile: Any, options: dict[str, Any]) -> tuple[Any, Any, float]:
    """``(case, prepared controller, prepare seconds)`` of ``ctrl`` on ``case`` (seed 0) with
    ``options`` over the profile's configuration."""
    import controllers
    case_obj = plants.make_case(case, seed=0)
    c = controllers.make_controller(ctrl, case_obj, **{**profile.controller_config(ctrl, 0), **options})
    t0 = time.perf_counter()
    c.prepare(progress=False)
    return case_obj, c, time.perf_counter() - t0
