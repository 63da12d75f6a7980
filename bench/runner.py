"""Closed-loop runner: any object with an ``act`` method on a case, timed the same way for all.

Each step ``t``: the bench measures ``y = h(x)``, hands ``Measurement(t, y, y_sp, d, x)`` to
``controller.act`` (timed with ``time.perf_counter_ns`` around the call only), validates and clips
the raw action to the bounds (counting a violation when clipping changed it), steps the true plant
in force at ``t`` with the disturbance readings ``d[t]`` and ``d[t+1]``, and — for learners — calls
``controller.observe`` with the next measurement (timed separately as learning time).
"""
from __future__ import annotations

import collections

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from controllers.base import Measurement

__all__ = ["Trajectory", "run_closed_loop", "WARMUP_CALLS", "on_sigint"]

#: set by ``on_sigint`` (the ``python -m bench`` process's SIGINT handler).  A Ctrl-C that lands
#: inside an IPOPT solve is caught by CasADi, which logs a warning and carries on — the interrupt
#: would be lost and the run would go on — so the closed loop checks this after every action.
_interrupted = False


def on_sigint(signum: int, frame: Any) -> None:
    """SIGINT handler: remember the interrupt, then interrupt as Python does."""
    global _interrupted
    _interrupted = True
    raise KeyboardInterrupt

#: act calls excluded from the timing statistics (first-call allocations, caches)
WARMUP_CALLS = 5


@dataclass
class Trajectory:
    """A closed-loop record; arrays have one row per step ``t = 0 … n−1`` (``y_final`` is the
    output after the last step)."""

    case: str
    controller: str
    seed: int
    dt: float
    t: np.ndarray          # step times in plant time units, (n,)
    y: np.ndarray          # (n, ny)
    y_sp: np.ndarray       # (n, ny)
    u_raw: np.ndarray      # (n, nu) what the controller returned
    u: np.ndarray          # (n, nu) what was applied (clipped to the bounds)
    d: np.ndarray          # (n, nd)
    x: np.ndarray          # (n, nx)
    act_ns: np.ndarray     # (n,) wall time of every act call
    learn_ns: np.ndarray   # (n,) wall time of every observe call (0 for non-learners)
    y_final: np.ndarray    # (ny,)
    eps: np.ndarray        # (ny,)
    segments: list[tuple[int, int]]
    events: list[int] = field(default_factory=list)
    u_min: np.ndarray = field(default_factory=lambda: np.zeros(0))
    u_max: np.ndarray = field(default_factory=lambda: np.zeros(0))
    y0: np.ndarray = field(default_factory=lambda: np.zeros(0))
    stats: dict[str, float] = field(default_factory=dict)

    @property
    def n(self) -> int:
        return len(self.t)

    @property
    def clipped(self) -> np.ndarray:
        """Steps where the raw action was outside the bounds."""
        return np.any(self.u_raw != self.u, axis=1)

    def arrays(self) -> dict[str, np.ndarray]:
        keys = ("t", "y", "y_sp", "u_raw", "u", "d", "x", "act_ns", "learn_ns", "y_final", "eps",
                "u_min", "u_max", "y0")
        out = {k: np.asarray(getattr(self, k)) for k in keys}
        out["segments"] = np.asarray(self.segments, dtype=np.int64).reshape(-1, 2)
        out["events"] = np.asarray(self.events, dtype=np.int64)
        return out

    def save(self, path: str) -> None:
        """Write as ``.npz`` atomically (a temporary file unique to this process, then rename)."""
        import json

        from .io import atomic_open
        meta = json.dumps({"case": self.case, "controller": self.controller, "seed": self.seed, "dt": self.dt,
                           "stats": self.stats})
        with atomic_open(path, "wb") as fh:
            np.savez_compressed(fh, meta=np.array(meta), **self.arrays())

    @classmethod
    def load(cls, path: str) -> "Trajectory":
        import json
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            a = {k: z[k] for k in z.files if k != "meta"}
        return cls(case=meta["case"], controller=meta["controller"], seed=meta["seed"], dt=meta["dt"],
                   stats=meta.get("stats", {}), segments=[tuple(map(int, s)) for s in a.pop("segments")],
                   events=[int(e) for e in a.pop("events")], **a)


class _Sensors:
    """What the controller is told each step, from the true state: the outputs (plus a world's
    unmeasured output disturbance), the measured states and disturbances, each with the world's
    sensor noise (:class:`plants.scenarios.World`; none for a plain case).  ``measurement_noise``
    is the older uniform noise option (one std on outputs and states, drawn from
    ``default_rng(seed)``)."""

    def __init__(self, case: Any, seed: int, measurement_noise: float) -> None:
        ny, nx = case.plant.ny, case.plant.nx
        self.dy = getattr(case, "output_disturbance", None)
        sy, sx, sd = (getattr(case, k, None) for k in ("noise_y", "noise_x", "noise_d"))
        if measurement_noise:
            sy, sx, sd = np.full(ny, measurement_noise), np.full(nx, measurement_noise), None
            self.rng = np.random.default_rng(seed)
        else:
            self.rng = np.random.default_rng(list(getattr(case, "noise_seed", ())) or seed)
        self.sy, self.sx, self.sd = (None if v is None or not np.any(v) else np.asarray(v, dtype=float)
                                     for v in (sy, sx, sd))
        sensor = getattr(case, "sensor", None)
        self.delay = int(getattr(sensor, "delay", 0) or 0)
        self.drift = getattr(sensor, "drift", None)
        self._late: collections.deque = collections.deque()
        #: the reading differs from the true output (noise, drift or dead time): the run records the true one
        self.noisy = any(v is not None for v in (self.sy, self.sx, self.sd)) or self.drift is not None or self.delay > 0

    def true_output(self, plant: Any, x: np.ndarray, t: int) -> np.ndarray:
        y = plant.output(x)
        return y if self.dy is None else y + self.dy[t]

    def measure(self, plant: Any, x: np.ndarray, y_sp: np.ndarray, d: np.ndarray, t: int) -> Measurement:
        """The reading at step ``t``: noise and sensor drift on the true values, then the world's
        dead time (the values read ``delay`` steps ago; the first reading until then); the
        setpoint is always the current one."""
        y, xm = self.true_output(plant, x, t), x.copy()
        if self.drift is not None:
            y = y + self.drift[min(t, len(self.drift) - 1)]
        if self.sy is not None:
            y = y + self.rng.normal(0.0, self.sy, y.shape)
        if self.sx is not None:
            xm = xm + self.rng.normal(0.0, self.sx, xm.shape)
        if self.sd is not None:
            d = d + self.rng.normal(0.0, self.sd, d.shape)
        if self.delay:
            self._late.append((y, d, xm))
            if len(self._late) > self.delay + 1:
                self._late.popleft()
            y, d, xm = self._late[0]
        return Measurement(t, y, y_sp, d, xm)


def run_closed_loop(case: Any, controller: Any, *, seed: int = 0, name: str | None = None,
                    measurement_noise: float = 0.0) -> Trajectory:
    """Run ``controller`` on ``case``'s evaluation scenario (``prepare()`` first if the controller
    has not been prepared, then ``reset()``).  ``case`` may be a stress scenario's
    :class:`plants.scenarios.World` (true plant, sensor noise, unmeasured disturbances); the
    recorded outputs are then the true ones, not the noisy readings.

    ``measurement_noise`` (std, output units, off by default; SPEC §1.1 optional noise) is drawn
    from ``numpy.random.default_rng(seed)``."""
    plant0 = case.plant
    n, nx, nu, ny, nd = case.n_steps, plant0.nx, plant0.nu, plant0.ny, plant0.nd
    sp, dist = case.setpoints, case.d
    sensors = _Sensors(case, seed, measurement_noise)
    du = getattr(case, "input_disturbance", None)
    actuator = getattr(case, "actuator", None)
    actuate = None if actuator is None or actuator.ideal else actuator.start()
    changes = dict(case.plants_by_step())
    plant = changes[0]

    T = np.arange(n) * case.dt
    Y, X = np.empty((n, ny)), np.empty((n, nx))
    U_raw, U = np.empty((n, nu)), np.empty((n, nu))
    act_ns, learn_ns = np.zeros(n, dtype=np.int64), np.zeros(n, dtype=np.int64)
    learns = bool(getattr(controller, "learns_online", False))
    observe = getattr(controller, "observe", None)

    x = np.array(case.x0, dtype=float)
    if hasattr(controller, "prepare"):
        controller.prepare()   # idempotent: designs/trains only if that has not happened yet
    if hasattr(controller, "reset"):
        controller.reset()
    clock = time.perf_counter_ns
    m = sensors.measure(plant, x, sp[0], dist[0], 0)
    for t in range(n):
        if t in changes:
            plant = changes[t]
        t0 = clock()
        u = controller.act(m)
        act_ns[t] = clock() - t0
        if _interrupted:
            raise KeyboardInterrupt
        u_raw, u_applied, _ = plant.check_action(u)
        Y[t] = sensors.true_output(plant, x, t) if sensors.noisy else m.y
        X[t], U_raw[t], U[t] = x, u_raw, u_applied
        u_plant = u_applied if actuate is None else actuate(u_applied)
        if du is not None:
            u_plant = np.clip(u_plant + du[t], plant.u_min, plant.u_max)
        x = plant.step(x, u_plant, dist[t], dist[t + 1])
        m = sensors.measure(plant, x, sp[min(t + 1, n - 1)], dist[t + 1], t + 1)
        if learns and observe is not None:
            t0 = clock()
            observe(m, u_applied)
            learn_ns[t] = clock() - t0
    stats = dict(controller.stats()) if hasattr(controller, "stats") else {}
    return Trajectory(
        case=case.name, controller=name or getattr(controller, "name", type(controller).__name__), seed=seed,
        dt=case.dt, t=T, y=Y, y_sp=sp.copy(), u_raw=U_raw, u=U, d=dist[:n].reshape(n, nd).copy(), x=X,
        act_ns=act_ns, learn_ns=learn_ns, y_final=sensors.true_output(plant, x, n), eps=np.asarray(case.eps, dtype=float),
        segments=[(s.start, s.stop) for s in case.segments], events=[e.t for e in case.events],
        u_min=np.asarray(plant0.u_min, dtype=float), u_max=np.asarray(plant0.u_max, dtype=float),
        y0=plant0.output(np.asarray(case.x0, dtype=float)), stats=stats,
    )
