"""Statistics of the benchmark.

Two levels:

- **per cell** (one case × scenario × controller, over seeds): mean, interquartile mean and 95 %
  percentile-bootstrap intervals — :func:`summarise`, used by every per-scenario table (scipy's
  vectorised bootstrap: thousands of cells, one call each);
- **aggregate** (over tasks and seeds, rliable; Agarwal et al., *Deep RL at the edge of the
  statistical precipice*, NeurIPS 2021): the interquartile mean with stratified-bootstrap 95 % CIs
  (:func:`aggregate_iqm`), performance profiles — the fraction of runs whose score is at most τ,
  with CIs (:func:`performance_profiles`) — and the probability of improvement P(A better than B)
  with CIs (:func:`probability_of_improvement`) for the pairs of :func:`comparison_pairs`.

A *task* is a ``(case, scenario)`` pair, a *run* is a seed.  The aggregate functions take a long
table ``case, scenario, controller, seed, <column>`` and the name of the score column, so they work
for any score; :func:`score_table` makes the benchmark's normalised score from the metrics table
(offset/ε capped at :data:`SCORE_CAP`).  Lower is better by default (``lower_is_better=False`` for
a score where higher is better).

The intervals bootstrap seeds within each task (rliable's default, ``task_bootstrap=False``): they
describe the uncertainty of rerunning the same tasks with other seeds; a deterministic controller
(the same result for every seed) gets a zero-width interval.  Every bootstrap starts from
:data:`BOOT_SEED`, per controller or pair, so the same metrics give the same intervals whatever else
is in the table.
"""
from __future__ import annotations

import contextlib
import warnings
from typing import Any, Iterator, Sequence

import numpy as np
import pandas as pd
from scipy import stats as st

__all__ = ["iqm", "bootstrap_ci", "summarise", "N_RESAMPLES", "BOOT_SEED", "SCORE_CAP", "SCORE_METRIC",
           "score_table", "task_label", "ordered_tasks", "task_sets", "score_matrix", "aggregate_iqm", "profile_taus", "performance_profiles",
           "probability_of_improvement", "role", "learners", "classical", "algorithm_family_agents", "comparison_pairs"]

#: bootstrap resamples and seed (fixed: the same metrics give the same intervals); the per-cell
#: intervals and rliable's aggregate ones use the same two numbers
N_RESAMPLES = 2000
BOOT_SEED = 12345
#: the metric behind the normalised score, and its cap: offset/ε ≤ 1 holds every setpoint within
#: the tracking band, 2 is the stress suite's "held" line; at 10ε the controller has lost the
#: setpoint, and how much further the plant drifts (33ε or 300ε) says more about the scenario's
#: scale than about the controller — uncapped, one such run would move a mean or a profile by more
#: than all the held runs together.  A non-finite value (a run that never settled) scores the cap.
SCORE_METRIC = "offset_over_eps"
SCORE_CAP = 10.0
#: the columns that identify a run in the long tables
KEYS = ("case", "scenario", "controller", "seed")


# --- per cell --------------------------------------------------------------------------------------

def iqm(values: np.ndarray) -> float:
    """Interquartile mean: the mean of the middle 50 % (25 % trimmed at each end)."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    return float(st.trim_mean(v, 0.25)) if v.size else float("nan")


def bootstrap_ci(values: np.ndarray, statistic: str = "mean", level: float = 0.95) -> tuple[float, float]:
    """Percentile bootstrap interval of the mean (or IQM) over seeds; a single value or identical
    values give a zero-width interval; non-finite values are dropped."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return float("nan"), float("nan")
    if v.size == 1 or np.all(v == v[0]):
        return float(v[0]), float(v[0])
    fn = (lambda a, axis: st.trim_mean(a, 0.25, axis=axis)) if statistic == "iqm" else np.mean
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = st.bootstrap((v,), fn, n_resamples=N_RESAMPLES, confidence_level=level, method="percentile",
                           random_state=np.random.default_rng(BOOT_SEED), vectorized=True)
    return float(res.confidence_interval.low), float(res.confidence_interval.high)


def summarise(values: np.ndarray) -> dict[str, float]:
    """``{"n", "n_finite", "mean", "ci_low", "ci_high", "iqm", "iqm_low", "iqm_high"}``."""
    v = np.asarray(values, dtype=float)
    fin = v[np.isfinite(v)]
    lo, hi = bootstrap_ci(fin)
    ilo, ihi = bootstrap_ci(fin, "iqm")
    return {"n": float(v.size), "n_finite": float(fin.size), "mean": float(fin.mean()) if fin.size else float("nan"),
            "ci_low": lo, "ci_high": hi, "iqm": iqm(fin), "iqm_low": ilo, "iqm_high": ihi}


# --- scores and tasks ------------------------------------------------------------------------------

def score_table(metrics: pd.DataFrame, metric: str = SCORE_METRIC, cap: float | None = SCORE_CAP,
                column: str = "score") -> pd.DataFrame:
    """The normalised score of every run: ``case, scenario, controller, seed, <column>``.

    ``metrics`` is a metrics table (``case, [scenario,] controller, seed, metric, value``; a
    missing scenario column is read from ``case`` as :func:`bench.check.with_scenario` does);
    the score is ``metric``'s value, capped at ``cap`` (None: no cap) and the cap where the value is
    not finite (a run that never met the metric's condition is the worst case).  With ``cap=None``
    non-finite values stay NaN, which the aggregate functions refuse."""
    from .check import with_scenario
    df = with_scenario(metrics)
    rows = df.loc[df.metric == metric, list(KEYS) + ["value"]].copy()
    v = rows.pop("value").to_numpy(dtype=float)
    if cap is not None:
        v = np.where(np.isfinite(v), np.minimum(v, cap), cap)
    rows[column] = v
    return rows.reset_index(drop=True)


def task_label(case: str, scenario: str) -> str:
    """``case/scenario``: how the tables and errors name a task."""
    return f"{case}/{scenario}"


def ordered_tasks(scores: pd.DataFrame) -> list[tuple[str, str]]:
    """The tasks of a score table: cases in registry order, nominal first, then the scenarios in
    the stress grid's order (unknown names sorted after)."""
    from .profiles import case_names, ordered
    out = []
    for case in ordered(scores.case, case_names()):
        present = set(scores.scenario[scores.case == case])
        try:
            from plants.scenarios import scenario_names
            grid = ["nominal"] + [s.split("/", 1)[1] for s in scenario_names(case)]
        except Exception:   # an unknown case: no grid
            grid = ["nominal"]
        seen = [s for s in dict.fromkeys(grid) if s in present]
        out += [(case, s) for s in seen + sorted(present - set(seen))]
    return out


def task_sets(scores: pd.DataFrame) -> list[tuple[str, str, list[tuple[str, str]]]]:
    """The task sets the reports aggregate over, ``[(key, title, tasks)]``: ``"nominal"``, the
    nominal scenario of every case in the table, then — when the table has stress scenarios —
    ``"all"``, every task (nominal and stress), in :func:`ordered_tasks` order."""
    every = ordered_tasks(scores)
    nominal = [t for t in every if t[1] == "nominal"]
    out = [("nominal", "nominal cases", nominal)] if nominal else []
    if len(every) > len(nominal):
        out.append(("all", "every scenario (nominal and stress)", every))
    return out


def score_matrix(scores: pd.DataFrame, controller: str, column: str = "score",
                 tasks: Sequence[tuple[str, str]] | None = None) -> tuple[np.ndarray, list[int], list[tuple[str, str]]]:
    """``(matrix, seeds, tasks)``: ``controller``'s scores as rliable takes them, a
    ``(runs × tasks)`` array — rows the seeds present on every one of the tasks (ascending),
    columns ``tasks`` (default: every task the controller ran, in :func:`ordered_tasks` order) that the
    controller ran; tasks it did not run are left out (compare ``len(tasks)``).  Non-finite scores
    raise ``ValueError`` (map failures to a worst score first, as :func:`score_table` does)."""
    sub = scores[scores.controller == controller]
    have = set(zip(sub.case, sub.scenario))
    wanted = ordered_tasks(sub) if tasks is None else [tuple(t) for t in tasks]
    kept = [t for t in wanted if t in have]
    if not kept:
        return np.zeros((0, 0)), [], []
    seeds: set[int] | None = None
    for case, scen in kept:
        s = set(sub.seed[(sub.case == case) & (sub.scenario == scen)].astype(int))
        seeds = s if seeds is None else seeds & s
    order = sorted(seeds or ())
    table = sub.assign(seed=sub.seed.astype(int)).groupby(["seed", "case", "scenario"])[column].mean()
    idx = pd.MultiIndex.from_tuples([(s, c, sc) for s in order for c, sc in kept], names=["seed", "case", "scenario"])
    m = table.reindex(idx).to_numpy(dtype=float).reshape(len(order), len(kept))
    if not np.all(np.isfinite(m)):
        bad = sorted({task_label(*kept[j]) for j in np.nonzero(~np.isfinite(m))[1]})
        raise ValueError(f"{controller}: non-finite {column!r} on {', '.join(bad)}; give every run a finite score "
                         "(score_table caps failures)")
    return m, order, kept


# --- rliable ---------------------------------------------------------------------------------------

@contextlib.contextmanager
def _seeded(seed: int) -> Iterator[None]:
    """rliable's stratified bootstraps draw their indices from numpy's global generator (its
    ``random_state`` argument does not reach them): seed it for the block, then put back the
    state the caller had."""
    saved = np.random.get_state()
    np.random.seed(seed)
    try:
        yield
    finally:
        np.random.set_state(saved)


def _interval(data: np.ndarray | list[np.ndarray], func: Any, reps: int, seed: int,
              level: float = 0.95) -> tuple[np.ndarray, np.ndarray]:
    """rliable's point estimate and stratified-bootstrap percentile interval of ``func`` on one
    score matrix (or a list of independent ones): ``(point, (2, ...) interval)``."""
    from rliable import library as rly
    with _seeded(seed), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        point, ci = rly.get_interval_estimates({"x": data}, func, method="percentile", reps=reps,
                                               confidence_interval_size=level)
    return np.asarray(point["x"], dtype=float), np.asarray(ci["x"], dtype=float)


def _controllers(scores: pd.DataFrame, controllers: Sequence[str] | None) -> list[str]:
    from .profiles import controller_names, ordered
    return list(controllers) if controllers is not None else ordered(scores.controller, controller_names())


def aggregate_iqm(scores: pd.DataFrame, column: str = "score", controllers: Sequence[str] | None = None,
                  tasks: Sequence[tuple[str, str]] | None = None, reps: int = N_RESAMPLES,
                  seed: int = BOOT_SEED) -> pd.DataFrame:
    """The interquartile mean over every run of every task (``rliable.metrics.aggregate_iqm``)
    per controller, with its stratified-bootstrap 95 % interval
    (``rliable.library.get_interval_estimates``, seeds resampled within each task).

    ``scores``: a long table ``case, scenario, controller, seed, <column>``; ``controllers``:
    default every controller of the table (registry order); ``tasks``: the ``(case, scenario)``
    pairs to aggregate over (default: every task each controller ran).  Returns one row per
    controller: ``controller, seeds, tasks, tasks_wanted, iqm, iqm_low, iqm_high`` (``tasks`` the
    number it ran of the ``tasks_wanted``; rows with ``tasks < tasks_wanted`` aggregate a subset
    and do not compare with the full rows)."""
    from rliable import metrics
    wanted = None if tasks is None else [tuple(t) for t in tasks]
    rows = []
    for ctrl in _controllers(scores, controllers):
        m, seeds, kept = score_matrix(scores, ctrl, column, wanted)
        row: dict[str, Any] = {"controller": ctrl, "seeds": len(seeds), "tasks": len(kept),
                               "tasks_wanted": len(wanted) if wanted is not None else len(kept)}
        if m.size:
            point, ci = _interval(m, lambda s: np.array([metrics.aggregate_iqm(s)]), reps, seed)
            row.update(iqm=float(point[0]), iqm_low=float(ci[0, 0]), iqm_high=float(ci[1, 0]))
        else:
            row.update(iqm=np.nan, iqm_low=np.nan, iqm_high=np.nan)
        rows.append(row)
    return pd.DataFrame(rows, columns=["controller", "seeds", "tasks", "tasks_wanted", "iqm", "iqm_low", "iqm_high"])


def profile_taus(cap: float = SCORE_CAP, n: int = 61, low: float = 1e-2) -> np.ndarray:
    """Thresholds of the performance profiles: ``n`` log-spaced values from ``low`` to ``cap``
    (at τ = cap every capped score counts, the profile is 1)."""
    return np.logspace(np.log10(low), np.log10(cap), n)


def performance_profiles(scores: pd.DataFrame, taus: Sequence[float] | None = None, column: str = "score",
                         controllers: Sequence[str] | None = None, tasks: Sequence[tuple[str, str]] | None = None,
                         lower_is_better: bool = True, reps: int = N_RESAMPLES,
                         seed: int = BOOT_SEED) -> dict[str, dict[str, Any]]:
    """Run-score performance profiles (``rliable.library.create_performance_profile``): per
    controller, the fraction of its runs (seeds × tasks) whose score is at most τ for every τ of
    ``taus`` (default :func:`profile_taus`) — or above τ with ``lower_is_better=False``, rliable's
    own direction — with stratified-bootstrap 95 % intervals.

    Returns ``{controller: {"taus", "profile", "low", "high", "seeds", "tasks"}}`` (arrays the
    length of ``taus``), controllers as in :func:`aggregate_iqm`."""
    from rliable import library as rly
    tau = np.asarray(profile_taus() if taus is None else taus, dtype=float)
    if lower_is_better:
        def at_most(s: np.ndarray, t: np.ndarray) -> np.ndarray:    # rliable counts scores > τ
            return np.mean(s.reshape(-1, 1) <= np.asarray(t).reshape(1, -1), axis=0)
        custom = at_most
    else:
        custom = None
    out = {}
    wanted = None if tasks is None else [tuple(t) for t in tasks]
    for ctrl in _controllers(scores, controllers):
        m, seeds, kept = score_matrix(scores, ctrl, column, wanted)
        if not m.size:
            continue
        with _seeded(seed), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            prof, ci = rly.create_performance_profile({"x": m}, tau, custom_profile_func=custom, reps=reps)
        out[ctrl] = {"taus": tau, "profile": np.asarray(prof["x"], dtype=float), "low": np.asarray(ci["x"][0]),
                     "high": np.asarray(ci["x"][1]), "seeds": len(seeds), "tasks": len(kept)}
    return out


def _poi_statistic(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """``rliable.metrics.probability_of_improvement`` of two score matrices, vectorised over the
    tasks: per task the Mann–Whitney U of ``x > y`` over ``n_x·n_y`` (ties count one half, so two
    identical columns give 0.5, as rliable's special case does), averaged over the tasks.  The
    bootstrap evaluates it thousands of times per pair; scipy's ``mannwhitneyu`` per task (what
    rliable calls) costs about a millisecond a call, which would make the report's rows take an
    hour.  ``tests/test_stats.py`` pins it to rliable's function."""
    gt = (x[:, None, :] > y[None, :, :]).sum(axis=(0, 1))
    eq = (x[:, None, :] == y[None, :, :]).sum(axis=(0, 1))
    return np.array([np.mean((gt + 0.5 * eq) / (x.shape[0] * y.shape[0]))])   # U / (n_x n_y), as scipy's


def probability_of_improvement(scores: pd.DataFrame, pairs: Sequence[tuple[str, str]], column: str = "score",
                               tasks: Sequence[tuple[str, str]] | None = None, lower_is_better: bool = True,
                               reps: int = N_RESAMPLES, seed: int = BOOT_SEED,
                               exact: bool = False) -> pd.DataFrame:
    """P(A better than B) for every pair ``(A, B)`` with its 95 % interval, rliable's average
    probability of improvement: over the tasks both ran (of ``tasks``, default all), the
    probability that a random run of A scores better than a random run of B on the task (ties
    half), averaged over the tasks; the interval resamples each controller's seeds within each task
    independently (``rliable.library.get_interval_estimates`` on the two matrices, i.e. its
    ``StratifiedIndependentBootstrap``).  0.5: no difference; near 1: A better almost always.

    rliable scores "better" as *higher*: with ``lower_is_better`` (the default) both matrices are
    negated before they reach it.  The point estimate is ``rliable.metrics.probability_of_improvement``;
    the bootstrap uses its vectorised twin :func:`_poi_statistic` unless ``exact=True``
    (rliable's function in every resample too: the same interval, about 1000× slower).

    Returns ``a, b, tasks, seeds_a, seeds_b, p, p_low, p_high`` (a pair without a common task has
    ``tasks = 0`` and NaNs)."""
    from rliable import metrics
    sign = -1.0 if lower_is_better else 1.0
    wanted = None if tasks is None else [tuple(t) for t in tasks]
    rows = []
    for a, b in pairs:
        ta = set(score_matrix(scores, a, column, wanted)[2])
        common = [t for t in score_matrix(scores, b, column, wanted)[2] if t in ta]
        row: dict[str, Any] = {"a": a, "b": b, "tasks": len(common)}
        if common:
            x, sa, _ = score_matrix(scores, a, column, common)
            y, sb, _ = score_matrix(scores, b, column, common)
            x, y = sign * x, sign * y
            func = metrics.probability_of_improvement if exact else _poi_statistic
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                p = float(metrics.probability_of_improvement(x, y))
            _, ci = _interval([x, y], lambda u, v: np.atleast_1d(func(u, v)), reps, seed)
            row.update(seeds_a=len(sa), seeds_b=len(sb), p=p, p_low=float(ci[0, 0]), p_high=float(ci[1, 0]))
        else:
            row.update(seeds_a=0, seeds_b=0, p=np.nan, p_low=np.nan, p_high=np.nan)
        rows.append(row)
    return pd.DataFrame(rows, columns=["a", "b", "tasks", "seeds_a", "seeds_b", "p", "p_low", "p_high"])


# --- who is compared with whom (from the controller registry) --------------------------------------

def _entry(name: str) -> Any:
    """The registry entry of a bench name (a ``family_arg`` name resolves too), None if unknown."""
    from controllers.registry import REGISTRY, resolve
    if name in REGISTRY:
        return REGISTRY[name]
    try:
        return resolve(name)
    except ValueError:
        return None


def role(name: str) -> str | None:
    """What a bench name is, from the registry: ``"classical"``, ``"paper_agent"`` or ``"learner"``
    (:func:`bench.profiles.controller_role` where the project has it; else ``"classical"`` for an
    entry declared ``deterministic`` and ``"learner"`` for any other); None for an unknown name."""
    e = _entry(name)
    if e is None:
        return None
    try:
        from .profiles import controller_role
    except ImportError:
        return "classical" if e.deterministic else "learner"
    try:
        return controller_role(name)
    except (KeyError, ValueError):
        return "classical" if e.deterministic else "learner"


def learners(controllers: Sequence[str]) -> list[str]:
    """The registered controllers of ``controllers`` that learn (role not ``"classical"``: the
    paper's DDPG and its variants, the SB3 rows, any later formulation), in the given order."""
    return [c for c in controllers if role(c) not in (None, "classical")]


def classical(controllers: Sequence[str]) -> list[str]:
    """The registered classical controllers of ``controllers`` (role ``"classical"``: the
    deterministic designs — PID, linear and nonlinear MPC)."""
    return [c for c in controllers if role(c) == "classical"]


def algorithm_family_agents(controllers: Sequence[str]) -> list[str]:
    """The learners of ``controllers`` that belong to an algorithm family: their configuration
    has an ``algo`` field (the Stable-Baselines3 rows: ``td3``, ``sac``, ``sb3_ddpg``,
    ``sb3_ppo`` …)."""
    return [c for c in learners(controllers) if "algo" in _entry(c).config_fields()]


def comparison_pairs(controllers: Sequence[str]) -> list[tuple[str, str]]:
    """The pairs the benchmark reports P(A better than B) for, among ``controllers``: every
    learner against every classical controller (in registry order), then the paper's DDPG
    (``controllers.registry.PAPER_AGENT``) against every algorithm-family agent."""
    from controllers.registry import PAPER_AGENT
    from .profiles import controller_names, ordered
    ctrls = ordered(controllers, controller_names())
    pairs = [(a, b) for a in learners(ctrls) for b in classical(ctrls)]
    if PAPER_AGENT in ctrls:
        pairs += [(PAPER_AGENT, s) for s in algorithm_family_agents(ctrls) if s != PAPER_AGENT]
    return pairs
