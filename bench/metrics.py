"""Metrics of SPEC §4 as pure functions of a trajectory.

Conventions (one place): the error is ``e[t] = y[t] − y_sp[t]`` for ``t = 0 … n−1`` with ``y[t]`` the
output measured when the action at ``t`` is chosen; sums are multiplied by ``dt`` (plant time
units: s, or min for the distillation column).  A "step" is the change of setpoint at the start of
each segment; the first step starts from the initial output ``y0``.
"""
from __future__ import annotations

from typing import Any

import numpy as np

__all__ = [
    "iae", "ise", "iae_norm", "offset", "settling_times", "overshoots", "input_tv", "bound_violations",
    "timing", "hold_time", "plant_change_metrics", "compute_metrics", "OFFSET_TAIL", "HOLD_STEPS",
]

#: fraction of each segment (its end) over which the steady-state offset is averaged
OFFSET_TAIL = 0.2
#: K of t_learn / t_recover: the output must stay within ε for this many consecutive steps
HOLD_STEPS = 50


def _err(y: np.ndarray, y_sp: np.ndarray) -> np.ndarray:
    return np.asarray(y, dtype=float) - np.asarray(y_sp, dtype=float)


def iae(y: np.ndarray, y_sp: np.ndarray, dt: float) -> np.ndarray:
    """Σ|e|·dt per output."""
    return np.sum(np.abs(_err(y, y_sp)), axis=0) * dt


def ise(y: np.ndarray, y_sp: np.ndarray, dt: float) -> np.ndarray:
    """Σe²·dt per output."""
    return np.sum(_err(y, y_sp) ** 2, axis=0) * dt


def step_sizes(y_sp: np.ndarray, segments: list[tuple[int, int]], y0: np.ndarray) -> np.ndarray:
    """Setpoint change at the start of each segment, shape (n_segments, ny); the first from y0."""
    y_sp = np.asarray(y_sp, dtype=float)
    prev = np.asarray(y0, dtype=float)
    out = []
    for start, _ in segments:
        out.append(y_sp[start] - prev)
        prev = y_sp[start]
    return np.array(out)


def iae_norm(y: np.ndarray, y_sp: np.ndarray, dt: float, segments: list[tuple[int, int]], y0: np.ndarray) -> float:
    """Total IAE divided by the sum of |setpoint step sizes| over steps and outputs."""
    total_step = float(np.sum(np.abs(step_sizes(y_sp, segments, y0))))
    return float(np.sum(iae(y, y_sp, dt)) / total_step) if total_step > 0 else float("nan")


def offset(y: np.ndarray, y_sp: np.ndarray, segments: list[tuple[int, int]], tail: float = OFFSET_TAIL) -> np.ndarray:
    """Mean |e| over the last ``tail`` fraction of each segment, shape (n_segments, ny)."""
    e = np.abs(_err(y, y_sp))
    out = []
    for start, stop in segments:
        k = max(1, int(round(tail * (stop - start))))
        out.append(e[stop - k:stop].mean(axis=0))
    return np.array(out)


def _stays_within(inside: np.ndarray) -> int | None:
    """Index from which ``inside`` (bool, 1-D) is True to the end, or None."""
    if not inside[-1]:
        return None
    outside = np.flatnonzero(~inside)
    return 0 if outside.size == 0 else int(outside[-1] + 1)


def settling_times(y: np.ndarray, y_sp: np.ndarray, segments: list[tuple[int, int]], eps: np.ndarray,
                   dt: float) -> np.ndarray:
    """Per segment: time from the step until every output stays within ε to the segment's end
    (NaN if it never settles), shape (n_segments,)."""
    e = np.abs(_err(y, y_sp))
    out = []
    for start, stop in segments:
        inside = np.all(e[start:stop] <= eps, axis=1)
        k = _stays_within(inside)
        out.append(np.nan if k is None else k * dt)
    return np.array(out)


def overshoots(y: np.ndarray, y_sp: np.ndarray, segments: list[tuple[int, int]], y0: np.ndarray) -> np.ndarray:
    """Per segment and output: peak excursion beyond the new setpoint in the step's direction, in
    percent of the step size (0 if none; NaN for an output whose setpoint did not change)."""
    y = np.asarray(y, dtype=float)
    steps = step_sizes(y_sp, segments, y0)
    out = np.full(steps.shape, np.nan)
    for i, (start, stop) in enumerate(segments):
        for j in range(steps.shape[1]):
            s = steps[i, j]
            if abs(s) < 1e-12:
                continue
            beyond = (y[start:stop, j] - y_sp[start, j]) * np.sign(s)
            out[i, j] = max(0.0, float(beyond.max())) / abs(s) * 100.0
    return out


def input_tv(u: np.ndarray) -> np.ndarray:
    """Σ|u[t] − u[t−1]| per input."""
    return np.sum(np.abs(np.diff(np.asarray(u, dtype=float), axis=0)), axis=0)


def bound_violations(u_raw: np.ndarray, u_min: np.ndarray, u_max: np.ndarray) -> int:
    """Steps where the controller's raw output was outside the bounds before clipping."""
    u_raw = np.asarray(u_raw, dtype=float)
    return int(np.sum(np.any((u_raw < u_min) | (u_raw > u_max), axis=1)))


def timing(ns: np.ndarray, warmup: int) -> dict[str, float]:
    """Median, 95th percentile and max in µs of the calls after the first ``warmup``."""
    a = np.asarray(ns, dtype=float)[warmup:] / 1e3
    if a.size == 0:
        return {"median": float("nan"), "p95": float("nan"), "max": float("nan")}
    return {"median": float(np.median(a)), "p95": float(np.percentile(a, 95)), "max": float(a.max())}


def hold_time(y: np.ndarray, y_sp: np.ndarray, eps: np.ndarray, start: int, stop: int, k: int) -> int | None:
    """First step ``t`` in ``[start, stop)`` from which every output stays within ε for ``k``
    consecutive steps, counted from ``start``; None if never."""
    inside = np.all(np.abs(_err(y, y_sp))[start:stop] <= eps, axis=1).astype(int)
    if inside.size < k:
        return None
    run = np.convolve(inside, np.ones(k, dtype=int), mode="valid")
    hits = np.flatnonzero(run == k)
    return None if hits.size == 0 else int(hits[0])


def plant_change_metrics(y: np.ndarray, y_sp: np.ndarray, eps: np.ndarray, dt: float, change: int,
                         k: int = HOLD_STEPS) -> dict[str, float]:
    """``t_learn`` (first time within ε for k steps, from t = 0), ``t_recover`` (the same after the
    change, counted from the change; NaN if never), and IAE before and after the change."""
    n = len(y)
    tl = hold_time(y, y_sp, eps, 0, change, k)
    tr = hold_time(y, y_sp, eps, change, n, k)
    return {
        "t_learn": np.nan if tl is None else tl * dt,
        "t_recover": np.nan if tr is None else tr * dt,
        "iae_before": float(np.sum(iae(y[:change], y_sp[:change], dt))),
        "iae_after": float(np.sum(iae(y[change:], y_sp[change:], dt))),
    }


def compute_metrics(traj: Any, warmup: int | None = None) -> dict[str, float]:
    """All scalar metrics of SPEC §4 for one trajectory (names as in the metrics table)."""
    from .runner import WARMUP_CALLS
    warmup = WARMUP_CALLS if warmup is None else warmup
    y, sp, dt, segs, eps = traj.y, traj.y_sp, traj.dt, traj.segments, traj.eps
    out: dict[str, float] = {}
    per_out_iae, per_out_ise = iae(y, sp, dt), ise(y, sp, dt)
    out["iae"] = float(per_out_iae.sum())
    out["ise"] = float(per_out_ise.sum())
    if len(per_out_iae) > 1:
        for j, (a, b) in enumerate(zip(per_out_iae, per_out_ise)):
            out[f"iae_y{j + 1}"], out[f"ise_y{j + 1}"] = float(a), float(b)
    out["iae_norm"] = iae_norm(y, sp, dt, segs, traj.y0)
    off = offset(y, sp, segs)
    out["offset"] = float(off.max())
    out["offset_over_eps"] = float((off / eps).max())
    for i, row in enumerate(off):
        out[f"offset_seg{i + 1}"] = float(row.max())
    st = settling_times(y, sp, segs, eps, dt)
    out["settling_time"] = float(np.mean(st)) if not np.any(np.isnan(st)) else float("nan")
    out["unsettled_steps"] = float(np.sum(np.isnan(st)))
    ov = overshoots(y, sp, segs, traj.y0)
    out["overshoot"] = float(np.nanmax(ov)) if np.any(~np.isnan(ov)) else 0.0
    out["input_tv"] = float(input_tv(traj.u).sum())
    out["bound_violations"] = float(bound_violations(traj.u_raw, traj.u_min, traj.u_max))
    tm = timing(traj.act_ns, warmup)
    out["act_us_median"], out["act_us_p95"], out["act_us_max"] = tm["median"], tm["p95"], tm["max"]
    if np.any(traj.learn_ns):
        out["learn_us_median"] = timing(traj.learn_ns, warmup)["median"]
    if traj.events:
        out.update(plant_change_metrics(y, sp, eps, dt, traj.events[0]))
    for k, v in traj.stats.items():
        out[k] = float(v)
    return out
