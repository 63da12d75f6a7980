"""Order independence: a cell's numbers do not depend on what the same controller object ran
before.  The bench prepares a controller once per (case, controller, seed) and runs the case's
cells on it one after another, ``reset()`` between them (``bench.experiment._worker``), so every
registered controller must give, after ``reset()``, exactly what it gives on its first run after
``prepare()``: the same inputs bit for bit and the same metrics (timings aside) — for the learners
too, from the same seed.

Each controller: prepare, run cell X, run another cell Y, run X again; X's two runs must be equal.
On ``siso``: X the nominal case, Y ``siso/setpoints-high`` (other setpoints leave other solver
state; before the fix lmpc's second X differed by 2.7e−5 in u).  Controllers that may learn
online also run on a shortened ``plant_change`` (400 steps, a gain change; the 6000-step cell
with online updates costs minutes), Y another shortened change.  Learners train on tiny budgets
(seconds): what is checked is the reset, not the learning."""
from __future__ import annotations

import dataclasses
import fnmatch
import math

import numpy as np
import pytest

import plants
from bench.check import UNCHECKED
from bench.experiment import Cell, _world
from bench.metrics import compute_metrics
from bench.runner import run_closed_loop
from controllers import make_controller
from controllers.registry import BUILTIN, REGISTRY

#: tiny budgets, applied to the fields a controller's configuration has (learners only)
TINY = dict(profile="quick", train_steps=150, warmup_steps=100, online_warmup_steps=50)


def _short_plant_change(gain: float, setpoint: float, change: int, n: int = 400) -> plants.Case:
    case = plants.make_case("plant_change", seed=0)
    return dataclasses.replace(case, segments=plants.cases.segments_from([[setpoint]], n), d=np.zeros((n + 1, 0)),
                               events=(plants.PlantChange(t=change, gain_factor=gain),))


def _cells(name: str) -> list[tuple[str, object, object, object]]:
    """(label, case the controller is built for, X, Y) of the entry."""
    e = REGISTRY[name]
    out = []
    if e.applies_to(plants.make_case("siso")):
        out.append(("siso", plants.make_case("siso", seed=0), _world(Cell("siso", name, 0)),
                    _world(Cell("siso", name, 0, "setpoints-high"))))
    if e.learns_online or e.needs_pretrain_case:   # td3_online learns online only by its options
        x = _short_plant_change(2.0, 2.0, 200)
        if e.applies_to(x):
            out.append(("short plant change", x, x, _short_plant_change(0.5, 3.0, 120)))
    return out


def _checked(metrics: dict[str, float]) -> dict[str, float]:
    return {k: v for k, v in metrics.items() if not any(fnmatch.fnmatch(k, p) for p in UNCHECKED)}


def _same(a: float, b: float) -> bool:
    return a == b or (math.isnan(a) and math.isnan(b))


@pytest.mark.parametrize("name", sorted(BUILTIN, key=list(REGISTRY).index))
def test_a_cell_gives_the_same_numbers_after_another_cell(name: str) -> None:
    cells = _cells(name)
    assert cells, f"{name}: no cell to check"
    fields = REGISTRY[name].config_fields()
    for label, case, x, y in cells:
        ctrl = make_controller(name, case, **{k: v for k, v in TINY.items() if k in fields})
        ctrl.prepare()
        first = run_closed_loop(x, ctrl, seed=0, name=name)
        run_closed_loop(y, ctrl, seed=0, name=name)
        again = run_closed_loop(x, ctrl, seed=0, name=name)
        assert np.array_equal(first.u_raw, again.u_raw), (
            f"{name} on {label}: inputs differ after another run (max |Δu| "
            f"{np.max(np.abs(first.u_raw - again.u_raw)):.3g}, first at step "
            f"{int(np.argmax(np.any(first.u_raw != again.u_raw, axis=1)))})")
        m1, m2 = _checked(compute_metrics(first)), _checked(compute_metrics(again))
        assert m1.keys() == m2.keys()
        diff = {k: (m1[k], m2[k]) for k in m1 if not _same(m1[k], m2[k])}
        assert not diff, f"{name} on {label}: metrics differ after another run: {diff}"
