"""Stress scenarios (SPEC §7): a case whose *simulated* world differs from what the controllers are
designed on.

A scenario is named ``<case>/<family>-<level>`` (``<case>/nominal`` is the case itself) and is fully
determined by its name and the seed.  :func:`make_world` returns a :class:`World` — a
:class:`~plants.cases.Case` whose ``plant`` is the *true* (possibly mismatched) plant, with the
sensor noise, unmeasured disturbances, setpoint schedule or plant changes of the scenario.  Only
the bench's closed loop reads a world; controllers are built from ``make_case(case, seed)`` — the
nominal case and its own tuning/training data — so nothing a controller can reach holds the
stressed plant.

Families (levels: the documented grid that ``python -m bench scenarios`` lists and the stress suite
runs; any level inside the stated range is accepted by name).  A case the tables below do not name
(a plug-in's) gets a grid derived from what it declares: mismatch of its plant's ``gain_params``
and ``time_params`` groups × 0.8 and × 1.2, noise 0.5/1/2·ε, input steps ±0.05 × span, an input
drift to 0.1 × span, an output step of 10ε, every sensor/actuator family, and — when it has plant
changes — the change family at gain × 0.5 and × 1.5:

=====================  ==========================================================================
``mismatch-<p>-<f>``   true plant parameter ``p`` multiplied by ``f`` (paper machine: ``gain``,
                       ``pole``; distillation: ``gain`` (all of K), ``tau``, ``k11`` … ``k22``
                       element-wise — refused if it flips the sign of det K; heating coil:
                       ``valve`` (valve_gain), ``ua`` (heat-transfer coefficients))
``noise-<l>``          Gaussian sensor noise, std ``l·ε`` on every output and measured state,
                       ``l·d_step_std`` (one step of their random walk) on measured
                       disturbances; seeded by (seed, name)
``input-step-<l>``     unmeasured input disturbance: ``l`` × the input span added to every input
                       from half-way through the second setpoint segment (the actuator saturates
                       at its bounds)
``input-drift-<l>``    the same, rising linearly from 0 at t = 0 to ``l`` × span at the end
``output-step-<l>``    unmeasured output disturbance: ``l·ε`` added to every output from half-way
                       through the second segment
``setpoints-<name>``   another setpoint schedule over the operating range (near the output
                       bounds; for the column along its low-gain direction); segments that cannot
                       be held at steady state within the input bounds are flagged (``infeasible``)
``change-<p>-<v>``     case 4 only: at t = 3000 s the gain is multiplied by ``v`` (``gain``) or the
                       pole set to ``v`` (``pole``) instead of the gain doubling
``delay-<k>``          measurement dead time: every measured value (outputs, states, measured
                       disturbances) reaches the controller ``k`` samples late (1–10; the first
                       ``k`` samples repeat the initial measurement); setpoints are not delayed
``sensor-drift-<l>``   the output sensors drift linearly from 0 at t = 0 to ``l·ε`` at the end:
                       the controller sees the drifted reading, the scored output is the true one
``actuator-lag-<τ>``   a first-order actuator between command and plant, time constant ``τ``
                       samples: ``u_p[t] = u_p[t−1] + (1 − e^{−1/τ})·(u[t] − u_p[t−1])``, starting at
                       the first command
``rate-limit-<r>``     the actuator moves at most ``r`` × the input span per sample, starting at the
                       first command
=====================  ==========================================================================

The sensor and actuator models are public parts of the world (:class:`Sensor`,
:class:`Actuator`): what the controller sees and what the plant gets.  The oracle
(``bench/oracle.py``) knows the true plant but not an actuator model: for the actuator families
its figure is the bound of an ideal actuator — still a lower bound, since every input sequence a
lagged or rate-limited actuator delivers lies within the bounds.
"""
from __future__ import annotations

import dataclasses
import math
import re
import zlib
from decimal import Decimal
from dataclasses import dataclass
from typing import Callable

import numpy as np

from .cases import Case, PlantChange, segments_from
from .linear import steady_state_for_output
from .registry import case_names, make_case

__all__ = ["World", "Family", "FAMILIES", "Sensor", "Actuator", "scenario_names", "make_world", "parse_scenario",
           "canonical_scenario", "describe_scenario"]


@dataclass(frozen=True)
class Sensor:
    """What the controller's sensors add to the true values: ``delay`` samples of dead time on
    every measured value and an output ``drift`` (``(n_steps + 1, ny)``, added to the reading)."""

    delay: int = 0
    drift: np.ndarray | None = None

    @property
    def ideal(self) -> bool:
        return self.delay == 0 and self.drift is None


@dataclass(frozen=True)
class Actuator:
    """Between the (clipped) command and the plant: a first-order ``lag`` of time constant ``lag``
    samples and a ``rate`` limit in input units per sample (None: none); both start at the first
    command.  :meth:`start` returns a stateful ``apply(u) -> u_plant``."""

    lag: float | None = None
    rate: np.ndarray | None = None

    @property
    def ideal(self) -> bool:
        return self.lag is None and self.rate is None

    def start(self) -> Callable[[np.ndarray], np.ndarray]:
        alpha = None if self.lag is None else 1.0 - math.exp(-1.0 / self.lag)
        rate = None if self.rate is None else np.asarray(self.rate, dtype=float)
        state: list[np.ndarray] = []

        def apply(u: np.ndarray) -> np.ndarray:
            if not state:
                state.append(np.array(u, dtype=float))
                return state[0].copy()
            prev = state[0]
            target = np.asarray(u, dtype=float)
            nxt = prev + alpha * (target - prev) if alpha is not None else target
            if rate is not None:
                nxt = prev + np.clip(nxt - prev, -rate, rate)
            state[0] = nxt
            return nxt.copy()
        return apply


@dataclass(frozen=True, repr=False)
class World(Case):
    """A case as simulated in a scenario: ``plant`` and ``events`` are the true ones.

    noise_y, noise_x, noise_d   sensor noise std per output, state, disturbance (None: none)
    noise_seed                  seeds the noise (``numpy.random.default_rng(noise_seed)``)
    input_disturbance           (n_steps, nu) added to the applied input before the plant step
    output_disturbance          (n_steps + 1, ny) added to the plant's output (what is tracked)
    infeasible                  indices of segments whose setpoint the true plant cannot hold at
                                steady state within the input bounds (at nominal disturbances)
    sensor, actuator            the sensor and actuator models (ideal by default)
    """

    scenario: str = "nominal"
    noise_y: np.ndarray | None = None
    noise_x: np.ndarray | None = None
    noise_d: np.ndarray | None = None
    noise_seed: tuple[int, ...] = ()
    input_disturbance: np.ndarray | None = None
    output_disturbance: np.ndarray | None = None
    infeasible: tuple[int, ...] = ()
    sensor: Sensor = Sensor()
    actuator: Actuator = Actuator()


@dataclass(frozen=True)
class Family:
    """A parametrised family: ``build(case, level) -> World``; ``levels`` per case name (the
    grid); ``default(case) -> levels`` for a case the table does not name (a plug-in's: derived
    from what its plant and case declare; None: no levels); ``valid`` the accepted range of a
    numeric level (None: named levels only)."""

    name: str
    description: str
    levels: dict[str, tuple]
    build: Callable[[Case, object], World]
    valid: tuple[float, float] | None = None
    default: Callable[[Case], tuple] | None = None

    def levels_for(self, case: str) -> tuple:
        """The grid of ``case``: the table's entry, else ``default`` of the case."""
        if case in self.levels:
            return tuple(self.levels[case])
        return tuple(self.default(make_case(case))) if self.default is not None else ()


def _world(case: Case, scenario: str, **changes) -> World:
    base = {f.name: getattr(case, f.name) for f in dataclasses.fields(Case)}
    base.update(changes)
    return World(scenario=scenario, **base)


def _disturbance_start(case: Case) -> int:
    seg = case.segments[1] if len(case.segments) > 1 else case.segments[0]
    return (seg.start + seg.stop) // 2 if len(case.segments) > 1 else case.n_steps // 2


def _infeasible(case: Case) -> tuple[int, ...]:
    """Segments whose setpoint the (true) plant cannot hold at steady state within its bounds."""
    plant, bad = case.plant, []
    d = plant.d_nominal if plant.nd else None
    for i, seg in enumerate(case.segments):
        x, u = steady_state_for_output(plant, seg.setpoint, d)
        span = plant.u_max - plant.u_min
        inside = np.all(u >= plant.u_min - 1e-9 * span) and np.all(u <= plant.u_max + 1e-9 * span)
        held = np.all(np.abs(plant.output(x) - seg.setpoint) <= 0.1 * case.eps)
        if not (inside and held):
            bad.append(i)
    return tuple(bad)


# --- the families ----------------------------------------------------------------------------------

#: parameter name in a scenario -> (plant parameter(s), how the factor applies)
_MISMATCH = {
    "paper_machine": {"gain": ("gain",), "pole": ("pole",)},
    "distillation": {"gain": ("k11", "k12", "k21", "k22"), "tau": ("tau",), "k11": ("k11",), "k12": ("k12",),
                     "k21": ("k21",), "k22": ("k22",)},
    "heating_coil": {"valve": ("valve_gain",), "ua": ("ua_gain",)},
}


def _mismatch_table(plant) -> dict[str, tuple[str, ...]]:
    """The mismatch parameters of a plant: the table's, else the groups the plant declares
    (``gain``: its ``gain_params``, ``time``: its ``time_params``)."""
    if plant.name in _MISMATCH:
        return _MISMATCH[plant.name]
    return {k: v for k, v in (("gain", tuple(plant.gain_params)), ("time", tuple(plant.time_params))) if v}


def _mismatch_default(case: Case) -> tuple:
    return tuple((p, f) for p in _mismatch_table(case.plant) for f in (0.8, 1.2))


def _mismatch(case: Case, level: object) -> World:
    param, factor = level  # type: ignore[misc]
    plant = case.plant
    table = _mismatch_table(plant)
    if param not in table:
        raise ValueError(f"scenario mismatch-{param}: plant {plant.name!r} has no mismatch parameter {param!r}; "
                         f"allowed: {sorted(table)}")
    true = plant.with_params(**{k: plant.params[k] * factor for k in table[param]})
    if plant.name == "distillation" and np.sign(np.linalg.det(true.K)) != np.sign(np.linalg.det(plant.K)):
        raise ValueError(f"scenario mismatch-{param}-{factor:g} flips the sign of det K (no linear controller "
                         "could stay stable); choose a smaller error")
    world = _world(case, "", plant=true)
    return dataclasses.replace(world, infeasible=_infeasible(world))


def _noise(case: Case, level: object) -> World:
    lv = float(level)  # type: ignore[arg-type]
    p = case.plant
    eps_x = np.full(p.nx, float(np.min(case.eps)))
    d_unit = np.asarray(getattr(p, "d_step_std", np.zeros(p.nd)), dtype=float)
    return _world(case, "", noise_y=lv * np.asarray(case.eps, dtype=float), noise_x=lv * eps_x,
                  noise_d=lv * d_unit if p.nd else None)


def _input_disturbance(case: Case, level: object, drift: bool) -> World:
    p, n = case.plant, case.n_steps
    span = np.asarray(p.u_max - p.u_min, dtype=float)
    du = np.zeros((n, p.nu))
    if drift:
        du[:] = np.linspace(0.0, 1.0, n)[:, None] * float(level) * span  # type: ignore[arg-type]
    else:
        du[_disturbance_start(case):] = float(level) * span  # type: ignore[arg-type]
    return _world(case, "", input_disturbance=du)


def _output_step(case: Case, level: object) -> World:
    dy = np.zeros((case.n_steps + 1, case.plant.ny))
    dy[_disturbance_start(case):] = float(level) * np.asarray(case.eps, dtype=float)  # type: ignore[arg-type]
    return _world(case, "", output_disturbance=dy)


#: named setpoint schedules per case: (setpoints, segment length)
_SETPOINTS: dict[str, dict[str, tuple[list[list[float]], int]]] = {
    "siso": {"low": ([[0.5], [1.5], [0.2]], 100), "high": ([[9.0], [11.0], [13.0]], 100),
             "wide": ([[1.0], [9.0], [1.0]], 100)},
    "plant_change": {"high": ([[8.0]], 6000)},
    "mimo": {"hard": ([[2.0, 2.0], [2.4, 2.0], [2.0, 2.4]], 200), "high": ([[4.5, 4.5], [4.8, 4.4]], 200),
             "low": ([[0.2, 0.2], [0.5, 0.3]], 200)},
    "hvac": {"low": ([[30.0], [27.0], [29.0]], 200), "high": ([[35.0], [38.0], [36.0]], 200)},
}


def _setpoints(case: Case, level: object) -> World:
    table = _SETPOINTS.get(case.name, {})
    if level not in table:
        raise ValueError(f"scenario setpoints-{level} is unknown for case {case.name!r}; allowed: "
                         f"{[f'setpoints-{k}' for k in table]}")
    sps, length = table[level]  # type: ignore[index]
    segs = segments_from(sps, length)
    n = segs[-1].stop
    d = case.d
    if d.shape[0] < n + 1:  # a longer run: continue the disturbance walk with the case's seed
        from .cases import disturbance_walk
        d = disturbance_walk(case.plant, case.plant.d_nominal, n, np.random.default_rng(case.seed)) \
            if case.plant.nd else np.zeros((n + 1, 0))
    world = _world(case, "", segments=segs, d=d[: n + 1])
    return dataclasses.replace(world, infeasible=_infeasible(world))


def _change(case: Case, level: object) -> World:
    if not case.events:
        raise ValueError(f"change-* scenarios apply to cases with a plant change, not {case.name!r}")
    param, value = level  # type: ignore[misc]
    t = case.events[0].t
    if param == "gain":
        ev = PlantChange(t=t, gain_factor=float(value))
    elif param == "pole" and "pole" in case.plant.params:
        if not 0.0 <= value < 1.0:
            raise ValueError(f"scenario change-pole-{value:g}: the pole must lie in [0, 1)")
        ev = PlantChange(t=t, params={"pole": float(value)})
    else:
        raise ValueError(f"scenario change-{param}: allowed parameters: ['gain', 'pole']")
    return _world(case, "", events=(ev,))


def _delay(case: Case, level: object) -> World:
    k = float(level)  # type: ignore[arg-type]
    if k != int(k):
        raise ValueError(f"scenario delay-{k:g}: the dead time is a whole number of samples")
    return _world(case, "", sensor=Sensor(delay=int(k)))


def _sensor_drift(case: Case, level: object) -> World:
    n = case.n_steps
    drift = np.linspace(0.0, 1.0, n + 1)[:, None] * float(level) * np.asarray(case.eps, dtype=float)  # type: ignore
    return _world(case, "", sensor=Sensor(drift=drift))


def _actuator_lag(case: Case, level: object) -> World:
    return _world(case, "", actuator=Actuator(lag=float(level)))  # type: ignore[arg-type]


def _rate_limit(case: Case, level: object) -> World:
    span = np.asarray(case.plant.u_max - case.plant.u_min, dtype=float)
    return _world(case, "", actuator=Actuator(rate=float(level) * span))  # type: ignore[arg-type]


FAMILIES: dict[str, Family] = {f.name: f for f in (
    Family("mismatch", "true plant parameter × factor (model error the controllers do not know)",
           {"siso": (("gain", 0.7), ("gain", 1.3), ("pole", 0.75), ("pole", 1.25)),
            "mimo": (("gain", 0.8), ("gain", 1.2), ("tau", 0.7), ("tau", 1.5), ("k11", 0.98), ("k11", 1.02)),
            "hvac": (("valve", 0.8), ("valve", 1.25), ("ua", 0.8), ("ua", 1.25)),
            "plant_change": (("gain", 0.7), ("gain", 1.3))},
           _mismatch, (0.05, 20.0), _mismatch_default),
    Family("noise", "Gaussian sensor noise, std level·ε on outputs and measured states",
           {"siso": (0.5, 1.0, 2.0), "mimo": (0.5, 1.0, 2.0), "hvac": (0.5, 1.0, 2.0), "plant_change": (1.0,)},
           _noise, (0.0, 50.0), lambda c: (0.5, 1.0, 2.0)),
    Family("input-step", "unmeasured input step of level × the input span, half-way through segment 2",
           {"siso": (0.05, -0.05), "mimo": (0.05,), "hvac": (-0.05,), "plant_change": ()},
           lambda c, lv: _input_disturbance(c, lv, drift=False), (-1.0, 1.0), lambda c: (0.05, -0.05)),
    Family("input-drift", "unmeasured input drift rising to level × the input span at the end",
           {"siso": (0.1,), "mimo": (0.05,), "hvac": (0.1,), "plant_change": ()},
           lambda c, lv: _input_disturbance(c, lv, drift=True), (-1.0, 1.0), lambda c: (0.1,)),
    Family("output-step", "unmeasured output step of level·ε, half-way through segment 2",
           {"siso": (10.0,), "mimo": (4.0,), "hvac": (10.0,), "plant_change": ()},
           _output_step, (-1000.0, 1000.0), lambda c: (10.0,)),
    Family("setpoints", "another setpoint schedule over the operating range (infeasible segments flagged)",
           {k: tuple(v) for k, v in _SETPOINTS.items()}, _setpoints, None),
    Family("change", "case 4 with another plant change at t = 3000 s (gain × v, or the pole set to v)",
           {"plant_change": (("gain", 0.5), ("gain", 1.5), ("gain", 3.0), ("pole", 0.8))},
           _change, (0.0, 20.0), lambda c: (("gain", 0.5), ("gain", 1.5)) if c.events else ()),
    Family("delay", "measurement dead time of level samples on every measured value (setpoints on time)",
           {}, _delay, (1.0, 10.0), lambda c: (1.0, 2.0, 3.0)),
    Family("sensor-drift", "output sensors drifting linearly to level·ε at the end (true output scored)",
           {}, _sensor_drift, (-100.0, 100.0), lambda c: (1.0,)),
    Family("actuator-lag", "a first-order actuator with time constant level samples",
           {}, _actuator_lag, (0.1, 100.0), lambda c: (2.0,)),
    Family("rate-limit", "the actuator moves at most level × the input span per sample",
           {}, _rate_limit, (1e-4, 1.0), lambda c: (0.02,)),
)}


#: a level's number as written: digits with an optional sign, point and exponent — no ``_`` digit
#: separators (``float("1_0")`` is 10), no ``inf``/``nan``, no spaces
_NUMBER = re.compile(r"[+-]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?")
#: the characters a scenario name may hold after the case (files and records are named by it)
_TAG = re.compile(r"[a-z][a-z0-9.+-]*")
#: the longest scenario name accepted (a cell id and its files are named by it)
MAX_NAME = 80
#: a nonzero level smaller than this in magnitude is refused (it would print as another number,
#: and no scenario is meant to perturb by 1e-300)
MIN_LEVEL = 1e-6
#: the parameters of the ``change`` family and the range of each (gain: the factor, ≥ 0.05 as for
#: a mismatch — a gain of 0 leaves the plant uncontrollable; pole: a stable discrete pole)
_CHANGE = {"gain": (0.05, 20.0), "pole": (0.0, 0.999)}


def _number_text(value: float) -> str:
    """The canonical spelling of a level: ``:g`` (``1.0`` → ``1``, ``-0.05`` → ``-0.05``) when it
    reads back as the same float, else the shortest exact ``repr``."""
    value = float(value) + 0.0   # -0.0 → 0.0
    text = f"{value:g}"
    return text if float(text) == value else repr(value)


def _level_text(level: object) -> str:
    if isinstance(level, tuple):
        return f"{level[0]}-{_number_text(level[1])}"
    if isinstance(level, float):
        return _number_text(level)
    return str(level)


def scenario_names(case: str | None = None, include_nominal: bool = True) -> list[str]:
    """The documented grid: every family's levels for ``case`` (default: every registered case)."""
    out = []
    for c in ([case] if case else case_names()):
        if include_nominal:
            out.append(f"{c}/nominal")
        for fam in FAMILIES.values():
            out += [f"{c}/{fam.name}-{_level_text(lv)}" for lv in fam.levels_for(c)]
    return out


def parse_scenario(name: str) -> tuple[str, str, object]:
    """``"siso/mismatch-gain-1.3"`` → ``("siso", "mismatch", ("gain", 1.3))``; a bad name or a level
    outside the family's range raises ``ValueError`` with one line.  Levels are plain decimal
    numbers (``1``, ``1.0``, ``01``, ``1e0`` are one level; ``1_0``, ``inf``, ``0x1`` are refused);
    :func:`canonical_scenario` gives the one spelling files and records use."""
    if not isinstance(name, str) or name.count("/") != 1:
        raise ValueError(f"scenario {name!r} must be named <case>/<family>-<level> (see python -m bench scenarios)")
    if len(name) > MAX_NAME:
        raise ValueError(f"scenario {name[:40]!r}… is {len(name)} characters long; at most {MAX_NAME}")
    case, rest = name.split("/")
    if case not in case_names():
        raise ValueError(f"scenario {name!r}: unknown case {case!r}; allowed: {list(case_names())}")
    if rest == "nominal":
        return case, "nominal", None
    if not _TAG.fullmatch(rest):
        raise ValueError(f"scenario {name!r}: a scenario is <family>-<level> in lower-case letters, digits, "
                         "'.', '+' and '-' (see python -m bench scenarios)")
    fam = next((f for f in sorted(FAMILIES.values(), key=lambda f: -len(f.name)) if rest.startswith(f.name + "-")),
               None)
    if fam is None:
        raise ValueError(f"scenario {name!r}: unknown family; allowed: {['nominal'] + list(FAMILIES)}")
    text = rest[len(fam.name) + 1:]
    if fam.valid is None:
        return case, fam.name, text
    keyed = fam.name in ("mismatch", "change")
    head, _, num = text.partition("-") if keyed else ("", "", text)
    if keyed and (not head or not num):
        raise ValueError(f"scenario {name!r}: expected {fam.name}-<parameter>-<value>")
    if not _NUMBER.fullmatch(num):
        raise ValueError(f"scenario {name!r}: level {num!r} is not a decimal number")
    value = float(num) + 0.0
    lo, hi = _CHANGE.get(head, fam.valid) if fam.name == "change" else fam.valid
    if fam.name == "change" and head not in _CHANGE:
        raise ValueError(f"scenario {name!r}: change-{head}: allowed parameters: {sorted(_CHANGE)}")
    if not (math.isfinite(value) and lo <= value <= hi):
        raise ValueError(f"scenario {name!r}: level {num} outside [{lo:g}, {hi:g}]")
    if Decimal(num) != 0 and abs(Decimal(num)) < Decimal(str(MIN_LEVEL)):   # exact: 1e-320 may read as 0.0
        # (a process that flushes subnormals to zero, as some numerical libraries set, reads 1e-320 as 0)
        raise ValueError(f"scenario {name!r}: level {num} is nonzero but below {MIN_LEVEL:g} in magnitude")
    return case, fam.name, ((head, value) if head else value)


def canonical_scenario(name: str) -> str:
    """The one spelling of scenario ``name`` (``siso/noise-1.0`` → ``siso/noise-1``; every name
    ``python -m bench scenarios`` lists is its own canonical form); ``ValueError`` as
    :func:`parse_scenario`."""
    case, family, level = parse_scenario(name)
    if family == "nominal":
        return f"{case}/nominal"
    return f"{case}/{family}-{_level_text(level)}"


def make_world(name: str, seed: int = 0) -> World:
    """The world of scenario ``name`` for ``seed`` (``ValueError`` for a bad name or level); every
    spelling of one scenario gives the same world (its noise is seeded by the canonical name)."""
    name = canonical_scenario(name)
    case_name, family, level = parse_scenario(name)
    case = make_case(case_name, seed=seed)
    if family == "nominal":
        return _world(case, "nominal")
    world = FAMILIES[family].build(case, level)
    tag = name.split("/", 1)[1]
    return dataclasses.replace(world, scenario=tag, noise_seed=(int(seed), zlib.crc32(name.encode())))


def describe_scenario(name: str) -> str:
    """One line: what the scenario changes."""
    case_name, family, level = parse_scenario(name)
    if family == "nominal":
        return make_case(case_name).description
    fam = FAMILIES[family]
    case = make_case(case_name)
    eps = float(np.min(case.eps))
    p = case.plant
    if family == "mismatch":
        param, factor = level  # type: ignore[misc]
        what = f"true plant: {param} × {factor:g} ({', '.join(_mismatch_table(p).get(param, ()))})"
    elif family == "noise":
        what = f"sensor noise std {float(level):g}·ε = {float(level) * eps:g} on outputs and measured states"
    elif family in ("input-step", "input-drift"):
        span = (p.u_max - p.u_min) * float(level)
        what = f"unmeasured input {'drift to' if family == 'input-drift' else 'step of'} {float(level):+g} × span " \
               f"({', '.join(f'{v:+g}' for v in span)} {p.input_units[0]})"
    elif family == "output-step":
        what = f"unmeasured output step of {float(level):+g}·ε = {float(level) * eps:+g} {p.output_units[0]}"
    elif family == "delay":
        what = f"measurements {float(level):g} sample(s) late ({float(level) * case.dt:g} {p.time_unit})"
    elif family == "sensor-drift":
        what = f"output sensors drift to {float(level):+g}·ε = {float(level) * eps:+g} {p.output_units[0]} at the end"
    elif family == "actuator-lag":
        what = f"first-order actuator, time constant {float(level):g} samples ({float(level) * case.dt:g} {p.time_unit})"
    elif family == "rate-limit":
        span = (p.u_max - p.u_min) * float(level)
        what = f"actuator rate ≤ {float(level):g} × span per sample ({', '.join(f'{v:g}' for v in span)} " \
               f"{p.input_units[0]} per {case.dt:g} {p.time_unit})"
    elif family == "setpoints":
        sps, length = _SETPOINTS[case_name][str(level)]
        what = "setpoints " + " → ".join(str(v if len(v) > 1 else v[0]) for v in sps) + f", {length} steps each"
    else:
        param, value = level  # type: ignore[misc]
        what = f"at t = {case.events[0].t} the {'gain is multiplied by' if param == 'gain' else 'pole becomes'} {value:g}"
    return f"{family}: {what}"
