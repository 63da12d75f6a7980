"""The plant abstraction shared by every controller and the bench.

A plant is discrete time::

    x[t+1] = f(x[t], u[t], d[t], d[t+1])        y[t] = h(x[t])

``f`` and ``h`` are written once, with plain arithmetic and the two helpers
:func:`fmax` and :func:`vec`, so the same code runs on numpy arrays (simulation,
gymnasium) and on CasADi symbols (NMPC, linearisation).  ``d_next`` (the
disturbance reading one step later) is only needed by plants whose output has a
direct term in a disturbance *change* (the heating coil); it defaults to ``d``,
which is also what a controller predicting with constant disturbances uses.
"""
from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass, field
from typing import Any, ClassVar, Mapping, Sequence

import casadi as ca
import numpy as np

from .linear import LinearModel

__all__ = ["Plant", "fmax", "fmin", "exp", "log", "sqrt", "vec", "is_symbolic", "rk4"]


def is_symbolic(*values: Any) -> bool:
    """True when any value is a CasADi symbol or matrix."""
    return any(isinstance(v, (ca.SX, ca.MX, ca.DM)) for v in values)


def fmax(a: Any, b: Any) -> Any:
    """Element-wise maximum that works for floats, numpy arrays and CasADi symbols."""
    if is_symbolic(a, b):
        return ca.fmax(a, b)
    return np.maximum(a, b)


def fmin(a: Any, b: Any) -> Any:
    """Element-wise minimum for floats, numpy arrays and CasADi symbols."""
    if is_symbolic(a, b):
        return ca.fmin(a, b)
    return np.minimum(a, b)


def exp(a: Any) -> Any:
    """``e^a`` for floats, numpy arrays and CasADi symbols (Arrhenius terms, …)."""
    return ca.exp(a) if is_symbolic(a) else np.exp(a)


def log(a: Any) -> Any:
    """Natural logarithm for floats, numpy arrays and CasADi symbols."""
    return ca.log(a) if is_symbolic(a) else np.log(a)


def sqrt(a: Any) -> Any:
    """Square root for floats, numpy arrays and CasADi symbols."""
    return ca.sqrt(a) if is_symbolic(a) else np.sqrt(a)


def rk4(fc: Any, x: Any, u: Any, d: Any, dt: float, substeps: int = 1) -> Any:
    """One sample of a continuous-time model ``dx/dt = fc(x, u, d)`` by ``substeps`` fixed steps
    of the classical Runge–Kutta scheme (order 4), ``u`` and ``d`` held over the sample.  Written
    in plain arithmetic, so a plant's ``f`` returning ``rk4(self.fc, x, u, d, self.dt)`` runs on
    numpy and on CasADi symbols alike (the MPCs, the linearisation and the oracle see the same
    discrete map as the simulation)::

        def fc(self, x, u, d=None):            # dx/dt, with vec/exp/fmax from plants.base
            return vec(-self.params["k"] * exp(-self.params["E"] / x[1]) * x[0] + u[0], ...)

        def f(self, x, u, d=None, d_next=None):
            return rk4(self.fc, x, u, d, self.dt, substeps=4)
    """
    if substeps < 1:
        raise ValueError(f"substeps must be ≥ 1, got {substeps!r}")
    h = float(dt) / int(substeps)
    for _ in range(int(substeps)):
        k1 = fc(x, u, d)
        k2 = fc(x + 0.5 * h * k1, u, d)
        k3 = fc(x + 0.5 * h * k2, u, d)
        k4 = fc(x + h * k3, u, d)
        x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return x


def vec(*items: Any) -> Any:
    """Stack scalars into a column: numpy 1-D array, or CasADi column for symbols."""
    if is_symbolic(*items):
        return ca.vertcat(*items)
    return np.array([float(v) for v in items]) if all(np.ndim(v) == 0 for v in items) else np.stack(items)


@dataclass(frozen=True, repr=False)
class Plant:
    """Base class.  Subclasses set the class attributes below and implement :meth:`f` and
    :meth:`h`.  Parameters live in ``params`` (a plain mapping); :meth:`with_params` derives a
    changed plant without touching the original."""

    params: Mapping[str, float] = field(default_factory=dict)

    # --- filled in by subclasses (class attributes) ---
    name: ClassVar[str] = "plant"
    dt: ClassVar[float] = 1.0
    time_unit: ClassVar[str] = "s"
    state_names: ClassVar[tuple[str, ...]] = ()
    state_units: ClassVar[tuple[str, ...]] = ()
    input_names: ClassVar[tuple[str, ...]] = ()
    input_units: ClassVar[tuple[str, ...]] = ()
    output_names: ClassVar[tuple[str, ...]] = ()
    output_units: ClassVar[tuple[str, ...]] = ()
    disturbance_names: ClassVar[tuple[str, ...]] = ()
    disturbance_units: ClassVar[tuple[str, ...]] = ()
    default_params: ClassVar[Mapping[str, float]] = {}
    #: parameters that :meth:`scaled_gain` multiplies
    gain_params: ClassVar[tuple[str, ...]] = ()
    #: parameters that set the dynamics' speed (time constant, pole, heat transfer): what
    #: :meth:`randomized` varies besides the gain
    time_params: ClassVar[tuple[str, ...]] = ()

    def __post_init__(self) -> None:
        merged = dict(self.default_params)
        unknown = set(self.params) - set(merged)
        if unknown:
            raise ValueError(
                f"unknown option(s) {sorted(unknown)} for plant {self.name!r}; "
                f"allowed: {sorted(merged)}"
            )
        for k, v in self.params.items():
            try:
                ok = not isinstance(v, bool) and isinstance(v, (int, float, np.floating, np.integer)) \
                    and math.isfinite(float(v))
            except OverflowError:  # an int beyond the float range
                ok = False
            if not ok:
                raise ValueError(f"plant {self.name!r} option {k}={v!r} must be a finite number")
            merged[k] = float(v)
        object.__setattr__(self, "params", dict(merged))
        self._validate_params()

    def _validate_params(self) -> None:
        """Subclasses check physical sense of their parameters here."""

    # --- sizes and bounds ---
    @property
    def nx(self) -> int:
        return len(self.state_names)

    @property
    def nu(self) -> int:
        return len(self.input_names)

    @property
    def ny(self) -> int:
        return len(self.output_names)

    @property
    def nd(self) -> int:
        return len(self.disturbance_names)

    u_min: ClassVar[np.ndarray] = np.zeros(0)
    u_max: ClassVar[np.ndarray] = np.zeros(0)
    #: range of outputs reachable from the documented operating region (observation bounds)
    y_min: ClassVar[np.ndarray] = np.zeros(0)
    y_max: ClassVar[np.ndarray] = np.zeros(0)
    #: the documented operating region of the outputs (and setpoints): training setpoints and
    #: initial states lie inside it; learners normalise their inputs with it.  ``None``: the
    #: reachable range ``y_min … y_max``
    operating_min: ClassVar[np.ndarray | None] = None
    operating_max: ClassVar[np.ndarray | None] = None
    #: nominal initial state and disturbance
    x0: ClassVar[np.ndarray] = np.zeros(0)
    d_nominal: ClassVar[np.ndarray] = np.zeros(0)

    def operating_range(self) -> tuple[np.ndarray, np.ndarray]:
        """``(lo, hi)`` of the outputs over the documented operating region (see ``operating_min``)."""
        lo = self.y_min if self.operating_min is None else self.operating_min
        hi = self.y_max if self.operating_max is None else self.operating_max
        return np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)

    # --- the model ---
    def f(self, x: Any, u: Any, d: Any = None, d_next: Any = None) -> Any:
        raise NotImplementedError

    def h(self, x: Any) -> Any:
        raise NotImplementedError

    @classmethod
    def from_options(cls, **options: float) -> "Plant":
        """Build from keyword options (what :func:`plants.make_plant` passes)."""
        return cls(params=options)

    # --- derived plants ---
    def with_params(self, **changes: float) -> "Plant":
        """A copy with some parameters changed (the original is untouched)."""
        return dataclasses.replace(self, params={**self.params, **changes})

    def scaled_gain(self, factor: float) -> "Plant":
        """A copy whose steady-state gain is multiplied by ``factor`` (case 4: factor 2)."""
        if not np.isfinite(factor) or factor <= 0:
            raise ValueError(f"gain factor must be a positive finite number, got {factor!r}")
        return self.with_params(**{k: self.params[k] * factor for k in self.gain_params})

    def randomized(self, rng: np.random.Generator, gain_spread: float, time_spread: float) -> "Plant":
        """A copy for domain randomisation: the gain × U[1 − gain_spread, 1 + gain_spread] (one
        factor, as :meth:`scaled_gain`), each of ``time_params`` × U[1 − time_spread, 1 + time_spread]."""
        plant = self.scaled_gain(float(rng.uniform(1.0 - gain_spread, 1.0 + gain_spread))) if gain_spread else self
        if time_spread and self.time_params:
            f = rng.uniform(1.0 - time_spread, 1.0 + time_spread, len(self.time_params))
            plant = plant.with_params(**{k: plant.params[k] * float(v) for k, v in zip(self.time_params, f)})
        return plant

    # --- numeric helpers ---
    def step(self, x: np.ndarray, u: np.ndarray, d: np.ndarray | None = None,
             d_next: np.ndarray | None = None) -> np.ndarray:
        """One numpy step; ``u`` must already be inside the bounds (see :meth:`check_action`)."""
        return np.asarray(self.f(x, u, self._d(d), None if d_next is None else d_next), dtype=float).reshape(self.nx)

    def output(self, x: np.ndarray) -> np.ndarray:
        return np.asarray(self.h(x), dtype=float).reshape(self.ny)

    def _d(self, d: Any) -> Any:
        if d is None:
            return self.d_nominal
        return d

    def check_action(self, u: Any) -> tuple[np.ndarray, np.ndarray, bool]:
        """Validate a controller's action.  Returns ``(u_raw, u_applied, clipped)``.

        A wrong shape or a NaN/inf raises ``ValueError``; an out-of-bounds action is clipped to
        the bounds and reported through ``clipped``, never silently."""
        try:
            raw = np.asarray(u)
        except (TypeError, ValueError) as exc:  # e.g. a ragged sequence
            raise ValueError(f"action for {self.name!r} must be real numbers, got {u!r}") from exc
        if raw.dtype.kind not in "iuf":  # strings, complex, bool, objects (None, …) are not actions
            raise ValueError(f"action for {self.name!r} must be real numbers, got {u!r} (dtype {raw.dtype})")
        a = raw.astype(float)
        if a.ndim == 0 and self.nu == 1:
            a = a.reshape(1)
        if a.shape != (self.nu,):
            raise ValueError(
                f"action for {self.name!r} must have shape ({self.nu},) "
                f"[{', '.join(self.input_names)}], got shape {a.shape}"
            )
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action for {self.name!r} must be finite, got {a.tolist()}")
        applied = np.clip(a, self.u_min, self.u_max)
        return a, applied, bool(np.any(applied != a))

    def steady_state(self, u: np.ndarray, d: np.ndarray | None = None, *, tol: float = 1e-10,
                     max_iter: int = 50) -> np.ndarray:
        """Steady state ``x = f(x, u, d)`` for constant ``u`` and ``d`` by Newton's method on the
        CasADi Jacobian from ``x0`` (exact in one step for the affine plants).  Where the full
        steps fail (a singular Jacobian, no convergence — e.g. a square root whose steps overshoot
        into a clamped region) it starts again with backtracking steps (halved until the residual
        falls by a quarter of the step fraction and ``I − ∂f/∂x`` stays invertible there);
        ``RuntimeError`` if that fails too."""
        u = np.asarray(u, dtype=float).reshape(self.nu)
        d = np.asarray(self._d(d), dtype=float).reshape(self.nd)
        x0 = np.array(self.x0, dtype=float)
        try:
            return self._newton(x0, u, d, tol, max_iter, damped=False)
        except RuntimeError as exc:
            try:
                return self._newton(x0, u, d, tol, 4 * max_iter, damped=True)
            except RuntimeError:
                raise exc from None

    def _newton(self, x: np.ndarray, u: np.ndarray, d: np.ndarray, tol: float, max_iter: int,
                damped: bool) -> np.ndarray:
        eye = np.eye(self.nx)

        def residual(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            A, _, _, _, fx = self._jacobians(x, u, d)
            return np.array(fx, dtype=float).reshape(self.nx) - x, np.array(A, dtype=float)
        r, A = residual(x)
        for _ in range(max_iter):
            if np.max(np.abs(r)) < tol:
                return x
            try:
                step = np.linalg.solve(eye - A, r)
            except np.linalg.LinAlgError:
                raise RuntimeError(f"{self.name}: no steady state for u={u}, d={d}: I − ∂f/∂x is singular at "
                                   f"x={x} (a flat region of f?)") from None
            if not damped:
                x = x + step
                r, A = residual(x)
                continue
            norm, alpha = float(np.max(np.abs(r))), 1.0
            for _ in range(30):
                r_new, A_new = residual(x + alpha * step)
                if (np.all(np.isfinite(r_new)) and float(np.max(np.abs(r_new))) <= (1.0 - 0.25 * alpha) * norm
                        and np.linalg.cond(eye - A_new) < 1e12):    # not into a flat (clamped) region
                    break
                alpha *= 0.5
            x, r, A = x + alpha * step, r_new, A_new
        if np.max(np.abs(r)) < tol:
            return x
        raise RuntimeError(f"{self.name}: no steady state after {max_iter} Newton steps for u={u}, d={d}")

    def steady_states(self, u: np.ndarray, d: np.ndarray | None = None, *, starts: Sequence[np.ndarray] = (),
                      n_starts: int = 24, seed: int = 0, tol: float = 1e-10, max_iter: int = 50) -> list[np.ndarray]:
        """Every steady state ``x = f(x, u, d)`` that Newton's method reaches from ``x0``, the given
        ``starts`` and ``n_starts`` random points (each state × U[0, 2] of ``x0``'s, or U[−1, 1]
        where it is 0; ``numpy.random.default_rng(seed)``), distinct to 1e−6 relative, in the order
        found.  A nonlinear plant can have several (a CSTR has three for some coolant
        temperatures); :meth:`steady_state` returns the one reached from ``x0`` only."""
        u = np.asarray(u, dtype=float).reshape(self.nu)
        d = np.asarray(self._d(d), dtype=float).reshape(self.nd)
        x0 = np.array(self.x0, dtype=float)
        rng = np.random.default_rng(seed)
        scale = np.where(x0 != 0.0, np.abs(x0), 1.0)
        guesses = [x0, *(np.asarray(s, dtype=float).reshape(self.nx) for s in starts)]
        guesses += [np.where(x0 != 0.0, x0 * rng.uniform(0.0, 2.0, self.nx), rng.uniform(-1.0, 1.0, self.nx))
                    for _ in range(int(n_starts))]
        eye, found = np.eye(self.nx), []
        for x in guesses:
            x = x.copy()
            for _ in range(max_iter):
                A, _, _, _, fx = self._jacobians(x, u, d)
                r = np.array(fx, dtype=float).reshape(self.nx) - x
                if not np.all(np.isfinite(r)):
                    break
                if np.max(np.abs(r)) < tol:
                    if not any(np.all(np.abs(x - y) <= 1e-6 * np.maximum(scale, np.abs(y))) for y in found):
                        found.append(x)
                    break
                try:
                    x = x + np.linalg.solve(eye - np.array(A, dtype=float), r)
                except np.linalg.LinAlgError:
                    break
        return found

    # --- CasADi ---
    def casadi_function(self) -> ca.Function:
        """``F(x, u, d) -> x_next`` as a CasADi Function (constant disturbance over the step)."""
        x = ca.SX.sym("x", self.nx)
        u = ca.SX.sym("u", self.nu)
        d = ca.SX.sym("d", max(self.nd, 0))
        return ca.Function(f"{self.name}_f", [x, u, d], [self.f(x, u, d)], ["x", "u", "d"], ["x_next"])

    @functools.cached_property
    def _jacobians(self) -> ca.Function:
        """CasADi Function ``(x, u, d) -> (A, B, Bd, C, f)``, built once per plant object."""
        x = ca.SX.sym("x", self.nx)
        u = ca.SX.sym("u", self.nu)
        d = ca.SX.sym("d", self.nd)
        fx = self.f(x, u, d)
        hx = self.h(x)
        return ca.Function(f"{self.name}_jacobians", [x, u, d],
                           [ca.jacobian(fx, x), ca.jacobian(fx, u), ca.jacobian(fx, d), ca.jacobian(hx, x), fx])

    def linearize(self, x_op: np.ndarray, u_op: np.ndarray, d_op: np.ndarray | None = None) -> LinearModel:
        """Exact Jacobians of ``f`` and ``h`` from CasADi at an operating point."""
        d_op = np.asarray(self._d(d_op), dtype=float).reshape(self.nd)
        x_op = np.asarray(x_op, dtype=float).reshape(self.nx)
        u_op = np.asarray(u_op, dtype=float).reshape(self.nu)
        A, B, Bd, C, f0 = (np.array(m, dtype=float) for m in self._jacobians(x_op, u_op, d_op))
        return LinearModel(A=A, B=B.reshape(self.nx, self.nu), Bd=Bd.reshape(self.nx, self.nd),
                           C=C.reshape(self.ny, self.nx), x_op=x_op, u_op=u_op, d_op=d_op,
                           f_op=f0.reshape(self.nx) - x_op, dt=self.dt)

    def __getstate__(self) -> dict[str, Any]:
        # CasADi caches are rebuilt on demand; only the parameters define a plant
        return {"params": dict(self.params)}

    def __setstate__(self, state: dict[str, Any]) -> None:
        object.__setattr__(self, "params", state["params"])

    def describe(self) -> dict[str, Any]:
        """Names, units, bounds and parameters, for run configurations and docs."""
        return {
            "name": self.name, "dt": self.dt, "time_unit": self.time_unit,
            "states": dict(zip(self.state_names, self.state_units)),
            "inputs": dict(zip(self.input_names, self.input_units)),
            "outputs": dict(zip(self.output_names, self.output_units)),
            "disturbances": dict(zip(self.disturbance_names, self.disturbance_units)),
            "u_min": np.asarray(self.u_min).tolist(), "u_max": np.asarray(self.u_max).tolist(),
            "params": dict(self.params),
        }

    def __repr__(self) -> str:
        changed = {k: v for k, v in self.params.items() if self.default_params.get(k) != v}
        return f"{type(self).__name__}({', '.join(f'{k}={v!r}' for k, v in changed.items())})"


def as_array(values: Sequence[float]) -> np.ndarray:
    a = np.array(values, dtype=float)
    a.setflags(write=False)
    return a
