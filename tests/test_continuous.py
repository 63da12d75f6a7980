"""Continuous-time plants (plants.base.rk4, exp/log/sqrt, Plant.steady_states): one discretised
model on numpy and CasADi, RK4's order, and every steady state of a plant with several."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import casadi as ca
import numpy as np
import pytest

from plants.base import Plant, as_array, exp, rk4, vec


@dataclass(frozen=True, repr=False)
class Bistable(Plant):
    """dx/dt = x − x³ + u: steady states −1, 0 and 1 at u = 0."""
    name: ClassVar[str] = "bistable_test"
    dt: ClassVar[float] = 0.1
    state_names: ClassVar[tuple[str, ...]] = ("x",)
    state_units: ClassVar[tuple[str, ...]] = ("-",)
    input_names: ClassVar[tuple[str, ...]] = ("u",)
    input_units: ClassVar[tuple[str, ...]] = ("-",)
    output_names: ClassVar[tuple[str, ...]] = ("x",)
    output_units: ClassVar[tuple[str, ...]] = ("-",)
    default_params: ClassVar[dict[str, float]] = {"k": 1.0}
    u_min: ClassVar[np.ndarray] = as_array([-1.0])
    u_max: ClassVar[np.ndarray] = as_array([1.0])
    y_min: ClassVar[np.ndarray] = as_array([-2.0])
    y_max: ClassVar[np.ndarray] = as_array([2.0])
    x0: ClassVar[np.ndarray] = as_array([0.8])
    d_nominal: ClassVar[np.ndarray] = as_array([])

    def fc(self, x: Any, u: Any, d: Any = None) -> Any:
        return vec(self.params["k"] * (x[0] - x[0] ** 3) + u[0])

    def f(self, x: Any, u: Any, d: Any = None, d_next: Any = None) -> Any:
        return rk4(self.fc, x, u, d, self.dt, substeps=2)

    def h(self, x: Any) -> Any:
        return vec(x[0])


def test_rk4_is_fourth_order_and_the_same_on_casadi():
    decay = lambda x, u, d: -x                       # dx/dt = −x: x(t) = e^{−t}
    errs = [abs(float(rk4(decay, np.array([1.0]), None, None, 1.0, n)[0]) - np.exp(-1.0)) for n in (4, 8)]
    assert 14.0 < errs[0] / errs[1] < 18.0          # halving h divides the error by ≈ 2⁴
    p = Bistable()
    x = ca.SX.sym("x", 1)
    F = ca.Function("F", [x], [p.f(x, ca.DM([0.3]))])
    assert float(F(0.7)) == pytest.approx(float(p.f(np.array([0.7]), np.array([0.3]))[0]), abs=1e-14)
    assert float(exp(ca.DM(1.0))) == pytest.approx(np.e)


def test_every_steady_state_is_reported():
    found = sorted(float(x[0]) for x in Bistable().steady_states(np.array([0.0])))
    assert found == pytest.approx([-1.0, 0.0, 1.0], abs=1e-8)
    assert float(Bistable().steady_state(np.array([0.0]))[0]) == pytest.approx(1.0)   # the one from x0
    assert len(Bistable().steady_states(np.array([0.9]))) == 1                          # one root beyond u ≈ 0.385


@dataclass(frozen=True, repr=False)
class Cubic(Bistable):
    """dx/dt = −x − 0.1·x³ + u, u ∈ [0, 2]: stable; from x0 = 5 no input in the bounds holds the start."""
    name: ClassVar[str] = "cubic_test"
    u_min: ClassVar[np.ndarray] = as_array([0.0])
    u_max: ClassVar[np.ndarray] = as_array([2.0])
    y_max: ClassVar[np.ndarray] = as_array([6.0])
    x0: ClassVar[np.ndarray] = as_array([5.0])

    def fc(self, x: Any, u: Any, d: Any = None) -> Any:
        return vec(-x[0] - 0.1 * x[0] ** 3 + u[0])


def _case(**kw):
    from plants.cases import Case, segments_from
    kw.setdefault("segments", segments_from([[1.0], [0.5]], 80))
    return Case(name="cubic_case", plant=Cubic(), eps=np.array([0.02]), x0=np.array([5.0]), d=np.zeros((161, 0)),
                seed=0, _sample_setpoint=lambda rng: np.array([rng.uniform(0.2, 1.5)]),
                _sample_x0=lambda rng, sp: np.array([rng.uniform(0.0, 5.0)]), **kw)


@pytest.mark.parametrize("name", ["lmpc", "nmpc"])
def test_mpcs_design_without_a_steady_start(name):
    """x0 = 5 holds only with u = 17.5 (outside [0, 2]): the MPCs design at the first setpoint's
    steady state, or where the case says."""
    from bench.metrics import compute_metrics
    from bench.runner import run_closed_loop
    from controllers import make_controller
    from plants.cases import segments_from
    case = _case()
    ctl = make_controller(name, case)
    m = compute_metrics(run_closed_loop(case, ctl, seed=0))
    assert m["offset_over_eps"] <= 1.0
    declared = _case(controller_options={name: {"op_setpoint": (0.8,)}})
    ctl = make_controller(name, declared)
    assert ctl.config.op_setpoint == (0.8,)
    bad = _case(segments=segments_from([[4.0]], 80))
    with pytest.raises(ValueError, match="no steady state of cubic_test inside the input bounds"):
        make_controller(name, bad).prepare()
