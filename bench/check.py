"""Regression check of a run's metrics against a committed baseline.

Tolerances are per metric and per kind of controller: tight for the controllers whose class
declares ``deterministic = True`` (the same code gives the same numbers up to floating-point noise
across machines: OSQP, CasADi and LAPACK round differently on different CPUs), exact for learners
(one code, one seed, one bit pattern), none for wall times (shared, noisy machines).  A baseline
row naming a controller that is not registered is an error, not a loose tolerance.

One baseline (``results/baseline/<cpu>/metrics.csv``, ``<cpu>`` the CPU model that recorded it, as
LLVM names the host, e.g. ``znver3``).  The learners that declare ``cpu_independent`` (the DDPG
family: its products go through ``controllers/matmul.py``, not a BLAS that picks its kernel by CPU
model) are compared exactly on every CPU, so ``make test`` fails on a learner regression anywhere.
The other learners (the SB3 rows: PyTorch's ``nn.Linear`` on MKL) are exact on the CPU model that
recorded the baseline; on another one their differences are listed, not counted
(``split_learner_differences``).
"""
from __future__ import annotations

import fnmatch
import functools
import math
import platform
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from .profiles import controller_entry

__all__ = ["Tolerance", "tolerance_for", "compare", "Failure", "BASELINE_DIR", "UNKNOWN_CPU", "host_cpu",
           "baseline_path", "select_baseline", "same_cpu_baseline", "split_learner_differences", "with_scenario"]

#: the committed baselines, one folder per CPU model (relative to the project, not to the working directory)
BASELINE_DIR = Path(__file__).resolve().parents[1] / "results" / "baseline"


#: prefix of the name of a CPU that LLVM cannot identify: such a machine never counts as having
#: its own baseline (two unknown CPUs need not round alike)
UNKNOWN_CPU = "generic"


@functools.lru_cache(maxsize=1)
def host_cpu() -> str:
    """This machine's CPU model as LLVM (and numba) names it, e.g. ``"sapphirerapids"``;
    ``"generic-<architecture>"`` where llvmlite cannot tell."""
    try:
        import llvmlite.binding as ll
        name = ll.get_host_cpu_name()
    except (ImportError, RuntimeError, OSError):
        name = ""
    if not name or name == UNKNOWN_CPU:
        return f"{UNKNOWN_CPU}-{platform.machine() or 'unknown'}"
    return name


def baseline_path(cpu: str, root: Path | None = None) -> Path:
    """Where the baseline recorded on CPU model ``cpu`` lives (under ``root``, default ``BASELINE_DIR``)."""
    return (BASELINE_DIR if root is None else root) / cpu / "metrics.csv"


def select_baseline(cpu: str | None = None, root: Path | None = None) -> tuple[Path | None, bool]:
    """``(baseline, same_cpu)``: this CPU's committed baseline and True; else the first committed
    one (by CPU name) and False — its learner metrics are not comparable here; ``(None, False)``
    when none is committed."""
    cpu = cpu or host_cpu()
    root = BASELINE_DIR if root is None else root
    own = baseline_path(cpu, root)
    if own.is_file() and not cpu.startswith(UNKNOWN_CPU):
        return own, True
    others = sorted(root.glob("*/metrics.csv"))
    return (others[0], False) if others else (None, False)


def same_cpu_baseline(baseline: Path, cpu: str, root: Path | None = None) -> bool:
    """Whether ``baseline`` counts as recorded on this CPU: a committed one (under ``root``) only
    if it is this CPU's and the CPU is known; any other file (a user's) always."""
    root = BASELINE_DIR if root is None else root
    try:
        rel = baseline.resolve().relative_to(root.resolve())
    except ValueError:
        return True
    return len(rel.parts) == 2 and rel.parts[0] == cpu and not cpu.startswith(UNKNOWN_CPU)


def split_learner_differences(failures: list["Failure"]) -> tuple[list["Failure"], list["Failure"]]:
    """``(counted, listed)``: on another CPU the value of a learner that is not
    ``cpu_independent`` outside its tolerance (or NaN: e.g. a settling that never happens) is
    listed, not counted; a missing cell or metric, and every failure of a deterministic or
    CPU-independent controller, still counts."""
    listed = [f for f in failures if f.why.startswith(("outside tolerance", "NaN in the run"))
              and not controller_entry(f.controller).cpu_independent]
    return [f for f in failures if f not in listed], listed


@dataclass(frozen=True)
class Tolerance:
    rel: float
    abs: float

    def ok(self, value: float, reference: float) -> bool:
        if math.isnan(reference) or math.isnan(value):
            return math.isnan(reference) and math.isnan(value)
        if math.isinf(reference) or math.isinf(value):
            return value == reference
        return abs(value - reference) <= self.abs + self.rel * abs(reference)


#: metrics never checked: wall-clock times
UNCHECKED = ("act_us_*", "learn_us_*", "*_s", "updates_per_s*")
#: (pattern, deterministic tolerance, learner tolerance); first match wins
_EXACT = Tolerance(0.0, 0.0)
TOLERANCES: list[tuple[str, Tolerance, Tolerance]] = [
    ("bound_violations", _EXACT, _EXACT),
    ("solve_failures", _EXACT, _EXACT),
    ("unsettled_steps", _EXACT, _EXACT),
    ("t_learn", Tolerance(0.0, 1.0), _EXACT),
    ("t_recover", Tolerance(0.0, 1.0), _EXACT),
    ("settling_time", Tolerance(1e-6, 1.0), _EXACT),
    ("train_steps", _EXACT, _EXACT),
    # the oracle's figures come from HiGHS/IPOPT, whose last digits may depend on the CPU: a learner's
    # ratio is checked to the solvers' tolerance (its IAE itself stays exact)
    ("iae_oracle", Tolerance(1e-6, 1e-9), Tolerance(1e-6, 1e-9)),
    ("iae_preview", Tolerance(1e-6, 1e-9), Tolerance(1e-6, 1e-9)),
    ("iae_ratio", Tolerance(1e-6, 1e-9), Tolerance(1e-6, 1e-9)),
    ("*", Tolerance(1e-5, 1e-8), _EXACT),
]


def tolerance_for(controller: str, metric: str) -> Tolerance | None:
    """The tolerance of ``metric`` for ``controller``; None for metrics that are not checked."""
    if any(fnmatch.fnmatch(metric, p) for p in UNCHECKED):
        return None
    det = controller_entry(controller).deterministic
    for pattern, t_det, t_ddpg in TOLERANCES:
        if fnmatch.fnmatch(metric, pattern):
            return t_det if det else t_ddpg
    return None  # pragma: no cover (the "*" row matches everything)


def with_scenario(df: pd.DataFrame) -> pd.DataFrame:
    """A metrics table with the ``scenario`` column (tables written before the stress suite have
    none: their rows are the nominal scenario)."""
    if "scenario" in df.columns:
        return df
    return df.assign(scenario="nominal")[["case", "scenario", "controller", "seed", "metric", "value"]]


@dataclass(frozen=True)
class Failure:
    case: str
    scenario: str
    controller: str
    seed: int
    metric: str
    value: float | None
    reference: float | None
    why: str

    def __str__(self) -> str:
        where = self.case if self.scenario == "nominal" else f"{self.case}@{self.scenario}"
        return (f"{where}/{self.controller}/seed{self.seed} {self.metric}: "
                f"{self.why} (run {self.value!r}, baseline {self.reference!r})")


def compare(run: pd.DataFrame, baseline: pd.DataFrame) -> list[Failure]:
    """Every checked metric of the baseline must be present in the run and within tolerance;
    cells absent from the run are reported once each."""
    run, baseline = with_scenario(run), with_scenario(baseline)
    key = ["case", "scenario", "controller", "seed", "metric"]
    merged = baseline.merge(run, on=key, how="left", suffixes=("_base", "_run"), indicator="presence")
    run_cells = set(map(tuple, run[["case", "scenario", "controller", "seed"]].drop_duplicates().values.tolist()))
    failures: list[Failure] = []
    missing_cells: set[tuple] = set()
    for r in merged.itertuples(index=False):
        cell = (r.case, r.scenario, r.controller, int(r.seed))
        tol = tolerance_for(r.controller, r.metric)
        if tol is None:
            continue
        if cell not in run_cells:
            if cell not in missing_cells:
                missing_cells.add(cell)
                failures.append(Failure(*cell, "*", None, None, "cell missing from the run"))
            continue
        if pd.isna(r.value_run) and not pd.isna(r.value_base):
            why = "metric missing from the run" if r.presence == "left_only" else "NaN in the run"
            failures.append(Failure(*cell, r.metric, None, float(r.value_base), why))
            continue
        if not tol.ok(float(r.value_run), float(r.value_base)):
            failures.append(Failure(*cell, r.metric, float(r.value_run), float(r.value_base),
                                    f"outside tolerance ±({tol.abs:g} + {tol.rel:g}·|baseline|)"))
    return failures


#: how far below an oracle figure a controller's IAE may lie before it counts (the solvers' tolerance)
BOUND_TOL = 1e-6


def bound_failures(run: pd.DataFrame) -> tuple[list[Failure], list[Failure]]:
    """The oracle checked as a bound on every cell of ``run``: ``(failures, carried)``.  A cell
    whose IAE is below the full-preview bound ``iae_preview`` is a failure (no input sequence can
    do that: an oracle solve failed); one below the segment-by-segment ``iae_oracle`` but not the
    bound is listed in ``carried`` — it ended a segment in a state that suited the next setpoint
    better than the oracle's end state did."""
    run = with_scenario(run)
    wide = run[run.metric.isin(["iae", "iae_oracle", "iae_preview"])].pivot_table(
        index=["case", "scenario", "controller", "seed"], columns="metric", values="value", aggfunc="first")
    failures: list[Failure] = []
    carried: list[Failure] = []
    if not {"iae", "iae_oracle", "iae_preview"} <= set(wide.columns):
        return failures, carried
    for key, r in wide.iterrows():
        iae, star, preview = float(r["iae"]), float(r["iae_oracle"]), float(r["iae_preview"])
        if not (math.isfinite(iae) and math.isfinite(star) and math.isfinite(preview)):
            continue
        if iae < preview * (1.0 - BOUND_TOL) - 1e-9:
            failures.append(Failure(*key[:3], int(key[3]), "iae", iae, preview,
                                    "below the full-preview oracle bound (an oracle solve failed)"))
        elif iae < star * (1.0 - BOUND_TOL) - 1e-9:
            carried.append(Failure(*key[:3], int(key[3]), "iae", iae, star,
                                   "below the segment-by-segment oracle, above the full-preview bound (a segment "
                                   "ended in a state that suited the next one better)"))
    return failures, carried
