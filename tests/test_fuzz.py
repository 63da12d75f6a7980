"""Property-based fuzzing of the public inputs (hypothesis): whatever a user passes, the answer is a
result or a ``ValueError`` with a message — never another exception type, never a NaN action."""
from __future__ import annotations

import math

import gymnasium
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import controllers
import plants
from controllers.base import Measurement

FUZZ = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])

#: floats without subnormals: the DDPG tests set torch's flush-denormal mode for the process
FLOATS = st.floats(allow_nan=True, allow_infinity=True, allow_subnormal=False)
#: anything a user might pass where a number is expected
ANY_VALUE = st.one_of(
    FLOATS, st.integers(-10**400, 10**400), st.booleans(), st.none(),
    st.text(max_size=5), st.complex_numbers(allow_subnormal=False), st.lists(FLOATS, max_size=3),
    st.sampled_from([float("nan"), float("inf"), -1e308, 1e307, -1.0, 0.0, 1e-300]))


def _only_value_error(fn, *args, **kwargs):
    """Call ``fn``; a ValueError with a message is an accepted answer, anything else fails."""
    try:
        return fn(*args, **kwargs)
    except ValueError as exc:
        assert str(exc).strip(), f"ValueError without a message from {fn.__name__}"
        return None


@FUZZ
@given(data=st.data(), name=st.sampled_from(sorted(plants.PLANTS) + ["nope", ""]), value=ANY_VALUE)
def test_make_plant_options(data, name, value):
    known = sorted(plants.PLANTS[name].default_params) if name in plants.PLANTS else []
    key = data.draw(st.one_of(st.sampled_from(known), st.text(max_size=6)) if known else st.text(max_size=6))
    p = _only_value_error(plants.make_plant, name, **{key: value})
    if p is not None:
        assert all(math.isfinite(v) for v in p.params.values())


@FUZZ
@given(name=st.sampled_from(list(plants.case_names()) + ["nope"]), seed=ANY_VALUE)
def test_make_case_seed(name, seed):
    _only_value_error(plants.make_case, name, seed=seed)


@FUZZ
@given(name=st.sampled_from(sorted(plants.PLANTS)), u=st.one_of(ANY_VALUE, st.lists(ANY_VALUE, max_size=3)))
def test_check_action(name, u):
    plant = plants.make_plant(name)
    out = _only_value_error(plant.check_action, u)
    if out is not None:
        raw, applied, _ = out
        assert raw.shape == applied.shape == (plant.nu,)
        assert np.all(np.isfinite(applied)) and np.all(applied >= plant.u_min) and np.all(applied <= plant.u_max)


@FUZZ
@given(env_id=st.sampled_from(sorted(plants.ENV_IDS.values())), seed=st.integers(0, 2**31),
       actions=st.lists(st.one_of(ANY_VALUE, st.lists(ANY_VALUE, min_size=1, max_size=3)), min_size=1, max_size=4),
       mode=st.sampled_from(["train", "eval"]))
def test_env_step_and_reset(env_id, seed, actions, mode):
    env = gymnasium.make(env_id, mode=mode, max_steps=3).unwrapped
    obs, _ = env.reset(seed=seed)
    assert np.all(np.isfinite(obs))
    for a in actions * 2:
        res = _only_value_error(env.step, a)
        if res is not None:
            obs, r, term, trunc, _ = res
            assert np.all(np.isfinite(obs)) and math.isfinite(r)


# --- controllers -----------------------------------------------------------------------------------

CONTROLLER_CASES = [("pid", "siso"), ("pid", "hvac"), ("lmpc", "mimo"), ("lmpc", "hvac"), ("nmpc", "hvac"),
                    ("ddpg", "siso")]
QUICK = {"ddpg": dict(profile="quick", warmup_steps=50, train_steps=100)}


@pytest.fixture(scope="module")
def prepared():
    out = {}
    for name, case in CONTROLLER_CASES:
        c = controllers.make_controller(name, plants.make_case(case), **QUICK.get(name, {}))
        c.prepare()
        c.reset()
        out[(name, case)] = c
    return out


def _array(draw, n: int):
    """A measurement array: usually the right length of plausible or hostile numbers, sometimes not."""
    length = draw(st.sampled_from([n, n, n, n + 1, max(0, n - 1)]))
    values = st.one_of(st.floats(-50, 120, allow_subnormal=False), FLOATS, st.sampled_from([1e9, -1e9, 1e12]))
    return np.array(draw(st.lists(values, min_size=length, max_size=length)), dtype=float)


@FUZZ
@given(data=st.data(), which=st.sampled_from(CONTROLLER_CASES))
def test_act_on_hostile_measurements(prepared, data, which):
    ctrl = prepared[which]
    p = ctrl.plant
    for t in range(3):
        m = Measurement(t, _array(data.draw, p.ny), _array(data.draw, p.ny), _array(data.draw, p.nd),
                        _array(data.draw, p.nx))
        u = _only_value_error(ctrl.act, m)
        if u is not None:
            u = np.asarray(u, dtype=float)
            assert u.shape == (p.nu,) and np.all(np.isfinite(u)), (which, m, u)


@FUZZ
@given(name=st.sampled_from(["pid", "lmpc", "nmpc", "ddpg"]), data=st.data(), value=ANY_VALUE)
def test_make_controller_options(name, data, value):
    import dataclasses
    fields = [f.name for f in dataclasses.fields(controllers.controller_class(name).config_class)]
    key = data.draw(st.one_of(st.sampled_from(fields), st.text(max_size=6)))
    _only_value_error(controllers.make_controller, name, "siso", **{key: value})
