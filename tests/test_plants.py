"""Plants against references no one here wrote (python-control, finite differences, physics)."""
from __future__ import annotations

import casadi as ca
import control
import numpy as np
import pytest

import plants
from plants import make_plant

PLANT_NAMES = ["paper_machine", "distillation", "heating_coil"]


def random_point(plant, rng):
    x = rng.uniform(0.0, 60.0, plant.nx)
    u = rng.uniform(plant.u_min, plant.u_max)
    d = rng.uniform(plant.d_min, plant.d_max) if plant.nd else np.zeros(0)
    return x, u, d


def test_distillation_step_response_matches_python_control_c2d():
    plant = make_plant("distillation")
    K = plant.K
    n = 300
    for j in range(2):  # unit step on each input
        u = np.zeros(2)
        u[j] = 1.0
        x = np.zeros(2)
        ours = []
        for _ in range(n):
            x = plant.step(x, u)
            ours.append(x.copy())
        ours = np.array(ours)
        for i in range(2):
            G = control.tf([K[i, j]], [75.0, 1.0])
            Gd = control.c2d(G, 1.0, method="zoh")
            t = np.arange(n + 1) * 1.0
            _, yref = control.step_response(Gd, T=t)
            # our x[t+1] after t+1 steps of u corresponds to y[t+1] of the discrete TF
            np.testing.assert_allclose(ours[:, i], np.squeeze(yref)[1:], atol=1e-9, rtol=0)


def test_paper_machine_dc_gain_and_one_step_equation():
    plant = make_plant("paper_machine")
    assert plant.dc_gain == pytest.approx(0.125, abs=1e-15)
    Gd = control.tf([0.05], [1.0, -0.6], dt=1.0)  # 0.05 z^-1 / (1 - 0.6 z^-1)
    assert control.dcgain(Gd) == pytest.approx(0.125, rel=1e-12)
    assert plant.step(np.array([3.0]), np.array([40.0]))[0] == pytest.approx(0.6 * 3.0 + 0.05 * 40.0, abs=1e-14)
    assert plant.steady_state(np.array([16.0]))[0] == pytest.approx(2.0, abs=1e-9)
    changed = plant.scaled_gain(2.0)
    assert changed.params["gain"] == pytest.approx(0.10) and plant.params["gain"] == 0.05
    assert changed.dc_gain == pytest.approx(0.25)


@pytest.mark.parametrize("name", PLANT_NAMES)
def test_casadi_f_equals_numpy_f_at_random_points(name):
    plant = make_plant(name)
    F = plant.casadi_function()
    rng = np.random.default_rng(7)
    for _ in range(200):
        x, u, d = random_point(plant, rng)
        np.testing.assert_allclose(np.array(F(x, u, d)).ravel(), plant.step(x, u, d), rtol=1e-13, atol=1e-12)
    # symbolic h agrees too
    xs = ca.SX.sym("x", plant.nx)
    H = ca.Function("h", [xs], [plant.h(xs)])
    np.testing.assert_allclose(np.array(H(x)).ravel(), plant.output(x))


@pytest.mark.parametrize("name", PLANT_NAMES)
def test_linearisation_matches_finite_differences(name):
    plant = make_plant(name)
    rng = np.random.default_rng(3)
    for _ in range(5):
        x, u, d = random_point(plant, rng)
        if name == "heating_coil":
            u = rng.uniform(250.0, 800.0, 1)  # away from the max(0, ·) kink near u = 150
        lin = plant.linearize(x, u, d)
        h = 1e-6
        for M, arg, n in ((lin.A, 0, plant.nx), (lin.B, 1, plant.nu), (lin.Bd, 2, plant.nd)):
            for k in range(n):
                args_p = [x.copy(), u.copy(), d.copy()]
                args_m = [x.copy(), u.copy(), d.copy()]
                args_p[arg][k] += h
                args_m[arg][k] -= h
                fd = (plant.step(*args_p) - plant.step(*args_m)) / (2 * h)
                np.testing.assert_allclose(M[:, k], fd, rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(lin.x_op + lin.f_op, plant.step(x, u, d), atol=1e-12)
        assert lin.C.shape == (plant.ny, plant.nx)


def test_heating_coil_physically_sane_over_input_and_disturbance_range():
    plant = make_plant("heating_coil")
    lo, hi = plant.d_min, plant.d_max
    corners = [np.array([a, b, c]) for a in (lo[0], hi[0]) for b in (lo[1], hi[1]) for c in (lo[2], hi[2])]
    corners.append(plant.d_nominal)
    for u in np.linspace(150.0, 800.0, 27):
        fw = plant.water_flow(u)
        assert 0.0 <= fw <= 0.35
        for d in corners:
            x = plant.steady_state(np.array([u]), d)
            T_wo, T_ao = x
            assert T_ao < d[1], (u, d, x)            # outlet air below supply water
            assert T_ao >= d[2] - 1e-9, (u, d, x)     # and not below inlet air
    # the journal's operating range T_ao in [30, 35] is reachable for every disturbance corner
    for d in corners:
        t_max = max(plant.steady_state(np.array([u]), d)[1] for u in np.linspace(150, 800, 66))
        t_min = plant.steady_state(np.array([150.0]), d)[1]
        assert t_min < 30.0 and t_max > 35.0


def test_heating_coil_seed_coefficient_is_a_named_option_and_unphysical():
    seed = make_plant("heating_coil", quadratic="seed")
    assert seed.params["c2"] == pytest.approx(-0.3681e-4)
    x = seed.steady_state(np.array([800.0]), seed.d_nominal)
    assert x[1] > 100.0  # ≈ 140 °C: far above the 77 °C supply water (SPEC §1.3)
    assert make_plant("heating_coil").params["c2"] == pytest.approx(-3.2681e-4)


def test_distillation_conditioning_and_feasible_set():
    plant = make_plant("distillation")
    K = plant.K
    assert np.linalg.cond(K) == pytest.approx(141.7, abs=0.5)
    rga = K * np.linalg.inv(K).T
    assert rga[0, 0] == pytest.approx(35.1, abs=0.1)
    for sp, u in (([1, 1], [8.5, 7.5]), ([3, 2.5], [41.2, 38.4]), ([2, 2], [17.0, 14.9])):
        np.testing.assert_allclose(plant.steady_input(sp), u, atol=0.06)
        assert plant.is_feasible(np.array(sp, dtype=float))
    assert not plant.is_feasible(np.array([4.0, 1.0]))
    assert plant.input_names == ("L", "V")


def test_changed_plants_leave_the_original_untouched():
    for name in PLANT_NAMES:
        p = make_plant(name)
        q = p.scaled_gain(2.0)
        for k in p.gain_params:
            assert q.params[k] == pytest.approx(2 * p.params[k])
        assert p.params == make_plant(name).params
    with pytest.raises(ValueError, match="gain factor"):
        make_plant("paper_machine").scaled_gain(float("nan"))


def test_unknown_plant_and_bad_options_raise_clear_errors():
    with pytest.raises(ValueError, match=r"unknown plant 'boiler'.*allowed.*distillation"):
        make_plant("boiler")
    with pytest.raises(ValueError, match=r"unknown option.*'gian'.*allowed.*gain"):
        make_plant("paper_machine", gian=0.1)
    with pytest.raises(ValueError, match=r"quadratic='typo'.*allowed"):
        make_plant("heating_coil", quadratic="typo")
    with pytest.raises(ValueError, match="finite number"):
        make_plant("paper_machine", gain=float("nan"))
    with pytest.raises(ValueError, match="pole"):
        make_plant("paper_machine", pole=1.5)


def test_actions_are_validated_and_clipped_not_silently():
    p = make_plant("distillation")
    with pytest.raises(ValueError, match=r"shape \(2,\)"):
        p.check_action([1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="finite"):
        p.check_action([np.nan, 1.0])
    with pytest.raises(ValueError, match="finite"):
        p.check_action([np.inf, 1.0])
    raw, applied, clipped = p.check_action([60.0, -1.0])
    assert clipped and applied.tolist() == [50.0, 0.0] and raw.tolist() == [60.0, -1.0]
    raw, applied, clipped = p.check_action([10.0, 20.0])
    assert not clipped


def test_disturbance_walk_is_seeded_bounded_and_starts_nominal():
    a = plants.make_case("hvac", seed=3)
    b = plants.make_case("hvac", seed=3)
    c = plants.make_case("hvac", seed=4)
    np.testing.assert_array_equal(a.d, b.d)
    assert not np.array_equal(a.d, c.d)
    np.testing.assert_array_equal(a.d[0], a.plant.d_nominal)
    assert np.all(a.d >= a.plant.d_min) and np.all(a.d <= a.plant.d_max)
    steps = np.diff(a.d, axis=0).std(axis=0)
    np.testing.assert_allclose(steps, a.plant.d_step_std, rtol=0.2)
    # reflection keeps a long walk inside the bounds
    from plants.disturbances import reflected_random_walk
    w = reflected_random_walk(np.array([0.5]), np.array([0.0]), np.array([1.0]), np.array([0.5]), 2000,
                              np.random.default_rng(0))
    assert w.min() >= 0.0 and w.max() <= 1.0
