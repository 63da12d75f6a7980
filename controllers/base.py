"""The one interface every controller implements (prepare, reset, act, and for online learners
observe), plus the measurement record the bench hands to it."""
from __future__ import annotations

import dataclasses
import math
from typing import Any, NamedTuple

import numpy as np

__all__ = ["Measurement", "Controller", "check_measurement", "check_field_types", "MEASUREMENT_LIMIT"]


class Measurement(NamedTuple):
    """What every controller receives each step — the same for all of them.

    t      step index (plant sample times)
    y      measured outputs, shape (ny,)
    y_sp   setpoints, shape (ny,)
    d      measured disturbances, shape (nd,) (empty for plants without)
    x      measured states, shape (nx,) (all states of the plants here are sensors; for the
           heating coil this adds T_wo, SPEC §1.3)
    """

    t: int
    y: np.ndarray
    y_sp: np.ndarray
    d: np.ndarray
    x: np.ndarray


#: largest magnitude a measured value may have: far outside every plant's range, and small enough
#: that no controller's arithmetic overflows on it (at ≈ 1e307 PID and the QP returned NaN)
MEASUREMENT_LIMIT = 1e9


def check_measurement(m: Measurement, ny: int, nd: int | None = None, nx: int | None = None) -> None:
    """Raise ``ValueError`` for a NaN/inf, a value beyond ±``MEASUREMENT_LIMIT`` or a wrongly
    shaped measurement or setpoint (validated at the boundary; ``nd``/``nx``: also the shapes of
    the disturbance and state readings, for controllers that use them).  Fast path ≈ 0.6 µs
    (plain-float checks), so every controller can afford it."""
    for name, n in (("d", nd), ("x", nx)):
        if n is not None and np.shape(getattr(m, name)) != (n,):
            raise ValueError(f"measurement {name} must have shape ({n},), got {np.shape(getattr(m, name))}")
    try:
        y, sp = m.y.tolist(), m.y_sp.tolist()
        ok = (len(y) == ny and len(sp) == ny and np.ndim(m.y) == 1 and np.ndim(m.y_sp) == 1
              and sum(map(abs, y + sp + m.d.tolist() + m.x.tolist())) <= MEASUREMENT_LIMIT)  # NaN: False
    except (AttributeError, TypeError, ValueError):
        ok = False
    if ok:
        return
    for name in ("y", "y_sp", "d", "x"):
        try:
            v = np.asarray(getattr(m, name), dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f"measurement {name}={getattr(m, name)!r} at t={m.t} is not numeric") from None
        if not np.all(np.isfinite(v)):
            raise ValueError(f"measurement {name}={v.tolist()} at t={m.t} contains NaN/inf")
        if v.size and np.max(np.abs(v)) > MEASUREMENT_LIMIT:
            raise ValueError(f"measurement {name}={v.tolist()} at t={m.t} is beyond ±{MEASUREMENT_LIMIT:g}, "
                             "outside any plant's range")
    if all(isinstance(v, np.ndarray) for v in (m.y, m.y_sp)) and m.y.shape == m.y_sp.shape == (ny,):
        return  # every value within the limit, only their sum is not
    raise ValueError(f"measurement y and y_sp must be numpy arrays of shape ({ny},), got "
                     f"{type(m.y).__name__} {np.shape(m.y)}, {type(m.y_sp).__name__} {np.shape(m.y_sp)}")


def check_field_types(config: Any) -> None:
    """Every field of a configuration dataclass has the type its annotation names and every number
    is finite — a NaN learning rate, a string where a count belongs — else one-line ``ValueError``
    naming the field.  Annotations are read as text (``float | None``, ``int``, ``bool``, ``str``;
    anything else must be a sequence of integers, e.g. layer sizes)."""
    for f in dataclasses.fields(config):
        v, kinds = getattr(config, f.name), str(f.type).replace(" ", "").split("|")
        if v is None and "None" in kinds:
            continue
        if "float" in kinds:
            ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
            want = "a finite number"
        elif "int" in kinds:
            ok, want = isinstance(v, int) and not isinstance(v, bool), "an integer"
        elif "bool" in kinds:
            ok, want = isinstance(v, bool), "True or False"
        elif "str" in kinds:
            ok, want = isinstance(v, str), "a string"
        else:  # layer sizes
            ok = isinstance(v, (tuple, list)) and all(isinstance(h, int) and not isinstance(h, bool) for h in v)
            want = "a sequence of integers"
        if not ok:
            raise ValueError(f"{f.name} must be {want}{' or None' if 'None' in kinds else ''}, got {v!r}")


class Controller:
    """Base class.  Constructors only store configuration (``self.config``, a dataclass) and
    what they derive from the case's nominal plant; ``repr`` shows the configuration.

    The same verbs mean the same thing for every controller:

    - ``prepare(progress=False) -> dict`` the controller's documented design procedure on data
      that is not the evaluation scenario (PID tuning, MPC set-up, DDPG training).  Idempotent:
      the first call designs, later calls return the same record without redoing it.  Returns
      what the bench records (e.g. ``{"tuning_s": …, "gains": …}`` or ``{"train_steps": …,
      "train_s": …, "learning_curve": [...]}``); JSON-serialisable.
    - ``reset()`` clears run state only (integrators, estimators, warm starts) before a closed-loop
      run; it never designs — call ``prepare()`` first (the bench's runner does)
    - ``act(m) -> u`` the raw action in physical units, shape (nu,); the bench clips it to the
      bounds and counts a violation when it had to
    - ``observe(m_next, u_applied)`` after the plant step (online learners only; untimed by the
      bench's act timer — the learning cost is timed separately)
    - ``stats()`` counters the bench records as metrics (e.g. solver failures)

    Class attributes, declared once here and read by the registry, the bench, its figures and
    the regression check:

    - ``name`` the bench name; ``config_class`` the configuration dataclass (``None``: no options)
    - ``deterministic`` the result does not depend on the seed (only on the case's own seed);
      the regression check then uses the tight tolerance
    - ``cpu_independent`` a learner whose numbers are bit-identical on every x86-64 CPU model (its
      products do not go through a BLAS that picks kernels by CPU; ``controllers/matmul.py``): the
      regression check compares it exactly against a baseline recorded on any CPU
    - ``learns_online`` the controller may learn during the evaluation run (``observe`` is called)
    - ``label``, ``color`` legend text and matplotlib colour in figures (defaults: the name, a
      palette colour)
    - ``perf_variants`` ``{variant: options}`` that ``bench perf`` times side by side with the
      default configuration, with the ratio (e.g. nmpc's IPOPT against its default solver)
    """

    name: str = "controller"
    config_class: type | None = None
    deterministic: bool = False
    cpu_independent: bool = False
    learns_online: bool = False
    label: str | None = None
    color: str | None = None
    perf_variants: dict[str, dict[str, Any]] = {}

    def __init__(self, case: Any, config: Any) -> None:
        self.case = case
        self.plant = case.plant
        self.config = config

    def prepare(self, progress: bool = False) -> dict[str, Any]:
        return {}

    def reset(self) -> None:
        pass

    def act(self, m: Measurement) -> np.ndarray:
        raise NotImplementedError

    def observe(self, m_next: Measurement, u_applied: np.ndarray) -> None:
        pass

    def stats(self) -> dict[str, float]:
        return {}

    def describe(self) -> dict[str, Any]:
        """Configuration (and derived design, e.g. tuned gains) for the run's record."""
        cfg = dataclasses.asdict(self.config) if dataclasses.is_dataclass(self.config) else dict(self.config or {})
        return {"controller": self.name, "case": self.case.name, "config": cfg}

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.config!r})"
