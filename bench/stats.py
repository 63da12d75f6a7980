"""Statistics across seeds: mean, interquartile mean and 95 % bootstrap confidence intervals
(rliable's recommendations, Agarwal et al. 2021; computed with scipy.stats)."""
from __future__ import annotations

import warnings

import numpy as np
from scipy import stats as st

__all__ = ["iqm", "bootstrap_ci", "summarise"]

#: bootstrap resamples and seed (fixed: the same metrics give the same intervals)
N_RESAMPLES = 2000
BOOT_SEED = 12345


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
