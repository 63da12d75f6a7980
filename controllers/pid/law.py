"""The discrete PID law of the ``pid`` controller, in plain Python floats.

One loop (Åström & Hägglund, *Advanced PID Control*, ISA 2006, §3.5 and §13: "PID with
anti-windup, derivative filter and setpoint weighting"), sample time ``h``, setpoint ``r`` and
measurement ``y`` in output units, action ``u`` in input units::

    P[k]   = K·(b·r[k] − y[k])                                  proportional, setpoint weight b
    D[k]   = a_d·D[k−1] − b_d·(y[k] − y[k−1])                   derivative on the measurement,
             a_d = T_f/(T_f + h),  b_d = K·T_d/(T_f + h)         first-order filter T_f = T_d/N,
                                                                backward difference
    v[k]   = P[k] + I[k] + D[k]                                 unbounded output
    u[k]   = sat(v[k], u_min, u_max)                            bounded output
    I[k+1] = I[k] + K·h/T_i·(r[k] − y[k]) + h/T_t·(u[k] − v[k]) forward-Euler integral with
                                                                back-calculation anti-windup

The gain ``K`` carries the sign of the process gain (a negative process gain needs a negative
controller gain).  ``T_d = 0`` gives a PI loop (the derivative state then stays 0).  For analysis
the unsaturated law is the linear feedback ``u = −C(z)·y`` (plus setpoint terms) with::

    C(z) = K + (K·h/T_i)/(z − 1) + b_d·(z − 1)/(z − a_d)

:class:`DecentralisedPID` is a set of such loops, one per input, each closing the output it is
paired with.  The same classes run inside :meth:`controllers.pid.PIDController.act` and inside the
tuning simulations of :mod:`controllers.pid.tuning`, so there is exactly one copy of the law.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

__all__ = ["LoopGains", "PIDLoop", "DecentralisedPID", "StaticModel", "tracking_time"]


@dataclass(frozen=True)
class LoopGains:
    """Gains of one loop, in the parallel (ideal) form of the module docstring.

    kp  proportional gain K [input unit per output unit], with the sign of the process gain
    ti  integral time T_i [plant time unit]
    td  derivative time T_d [plant time unit] (0: PI)
    """

    kp: float
    ti: float
    td: float = 0.0

    def __post_init__(self) -> None:
        if not math.isfinite(self.kp) or self.kp == 0.0:
            raise ValueError(f"loop gain kp must be finite and non-zero, got {self.kp!r}")
        if not (math.isfinite(self.ti) and self.ti > 0.0):
            raise ValueError(f"integral time ti must be finite and > 0, got {self.ti!r}")
        if not (math.isfinite(self.td) and self.td >= 0.0):
            raise ValueError(f"derivative time td must be finite and >= 0, got {self.td!r}")

    def as_dict(self) -> dict[str, float]:
        return {"kp": float(self.kp), "ti": float(self.ti), "td": float(self.td)}


def tracking_time(gains: LoopGains, dt: float, tracking_ratio: float) -> float:
    """Back-calculation time constant T_t [time unit].

    Åström & Hägglund (2006, §3.5) recommend T_t between T_d and T_i, with the rule of thumb
    ``T_t = sqrt(T_i·T_d)`` for a PID; for a PI (T_d = 0) that rule gives 0, so a PI uses
    ``T_t = tracking_ratio·T_i``.  T_t is kept ≥ h so that the tracking update ``h/T_t·(u − v)``
    never over-corrects (h/T_t ≤ 1)."""
    tt = math.sqrt(gains.ti * gains.td) if gains.td > 0.0 else tracking_ratio * gains.ti
    return max(dt, tt)


class PIDLoop:
    """One discrete PID loop with bounded output (see the module docstring).

    ``start(y, u0)`` initialises the states for a bumpless start from a steady input ``u0``: the
    integrator holds ``u0``, so the first output is ``u0`` plus the proportional response to the
    initial error, as if the loop had been in automatic at steady state before the setpoint
    changed.  ``update(r, y)`` returns the bounded action for one sample.  Plain floats only."""

    __slots__ = ("gains", "dt", "lo", "hi", "kp", "b", "bi", "ad", "bd", "ao", "i", "d", "y_old", "saturated")

    def __init__(self, gains: LoopGains, dt: float, u_min: float, u_max: float, *, filter_n: float,
                 setpoint_weight: float, tracking_ratio: float) -> None:
        self.gains = gains
        self.dt = h = float(dt)
        self.lo, self.hi = float(u_min), float(u_max)
        self.kp = float(gains.kp)
        self.b = float(setpoint_weight)
        self.bi = self.kp * h / gains.ti
        if gains.td > 0.0:
            tf = gains.td / filter_n
            self.ad = tf / (tf + h)
            self.bd = self.kp * gains.td / (tf + h)
        else:
            self.ad = self.bd = 0.0
        self.ao = h / tracking_time(gains, h, tracking_ratio)
        self.i = self.d = self.y_old = 0.0
        self.saturated = 0

    def start(self, y: float, u0: float) -> None:
        """Bumpless start: integrator at ``u0`` (clipped to the bounds), derivative at rest."""
        self.i = min(max(float(u0), self.lo), self.hi)
        self.d = 0.0
        self.y_old = float(y)
        self.saturated = 0

    def update(self, r: float, y: float) -> float:
        """One sample: setpoint ``r`` and measurement ``y`` (floats) -> bounded action."""
        d = self.ad * self.d - self.bd * (y - self.y_old)
        v = self.kp * (self.b * r - y) + self.i + d
        if v > self.hi:
            u = self.hi
            self.saturated += 1
        elif v < self.lo:
            u = self.lo
            self.saturated += 1
        else:
            u = v
        self.i += self.bi * (r - y) + self.ao * (u - v)
        self.d = d
        self.y_old = y
        return u

    def linear_feedback(self, z: np.ndarray) -> np.ndarray:
        """``C(z)`` of the unsaturated loop (module docstring) at complex points ``z``
        (``z = e^{jω·h}``, ω in rad per plant time unit)."""
        return self.kp + self.bi / (z - 1.0) + self.bd * (z - 1.0) / (z - self.ad)


@dataclass(frozen=True)
class StaticModel:
    """Steady-state map of the design model around its operating point, for the bumpless start:
    ``u_ss(y, d) = u_op + G0⁻¹·(y − y_op − Gd0·(d − d_op))`` with ``G0 = C(I − A)⁻¹B`` and
    ``Gd0 = C(I − A)⁻¹Bd`` (exact for the linear plants, first order for the heating coil)."""

    u_op: np.ndarray
    y_op: np.ndarray
    d_op: np.ndarray
    G0: np.ndarray
    Gd0: np.ndarray

    def steady_input(self, y: np.ndarray, d: np.ndarray | None = None) -> np.ndarray:
        dy = np.asarray(y, dtype=float) - self.y_op
        if d is not None and self.d_op.size:
            dy = dy - self.Gd0 @ (np.asarray(d, dtype=float) - self.d_op)
        return self.u_op + np.linalg.solve(self.G0, dy)


class DecentralisedPID:
    """One :class:`PIDLoop` per input ``j``, closing output ``pairing[j]``.

    ``start(y, d)`` sets every integrator to the steady input for the measured output (the
    :class:`StaticModel`), ``update(r, y)`` maps setpoint and measurement lists (floats, output
    order) to the list of bounded actions (input order)."""

    __slots__ = ("loops", "pairing", "static", "_pairs")

    def __init__(self, loops: Sequence[PIDLoop], pairing: Sequence[int], static: StaticModel) -> None:
        self.loops = tuple(loops)
        self.pairing = tuple(int(p) for p in pairing)
        self.static = static
        self._pairs = tuple(zip(self.loops, self.pairing))

    def start(self, y: Sequence[float], d: Sequence[float] | None = None) -> None:
        u0 = self.static.steady_input(np.asarray(y, dtype=float), None if d is None else np.asarray(d, dtype=float))
        for loop, p, u in zip(self.loops, self.pairing, u0.tolist()):
            loop.start(y[p], u)

    def update(self, r: Sequence[float], y: Sequence[float]) -> list[float]:
        return [loop.update(r[p], y[p]) for loop, p in self._pairs]

    @property
    def saturated(self) -> int:
        return sum(loop.saturated for loop in self.loops)
