"""The floor's loads, wheel forces and traction limit against closed forms and a second LP."""

import math

from conftest import make_model
import numpy as np
from numpy.testing import assert_allclose
import pytest
from scipy.optimize import linprog
from ssl_omni_control.model.floor import best_free_forces, FloorModel

G = 9.81
MASS = 2.5
#: The report's square layout: contact points (±s, ±s) with s = l / sqrt(2).
HALF_SIDE = 0.080 / math.sqrt(2.0)


def floor_of(**overrides) -> FloorModel:
    """Return the FloorModel of the MODEL_NOTES robot with ``overrides``."""
    return FloorModel(make_model(**{'floor.gravity': G, **overrides}))


def test_static_loads_with_the_cm_forward():
    """N_i = m g / 4 (1 + x_cm x_i / s²): the least-norm solution, worked by hand."""
    x_cm = 0.01
    floor = floor_of(**{'robot.com_offset': [x_cm, 0.0]})
    x = floor.contacts[:, 0]
    assert_allclose(floor.static_loads, MASS * G / 4 * (1 + x_cm * x / HALF_SIDE ** 2),
                    rtol=1e-12)
    assert_allclose(floor.static_loads.sum(), MASS * G, rtol=1e-14)
    moments = floor.static_loads @ (floor.contacts - [x_cm, 0.0])
    assert_allclose(moments, [0.0, 0.0], atol=1e-12)


def test_load_transfer_under_a_forward_acceleration():
    """Braking the front: each front wheel loses m a h / (4 s), each rear one gains it."""
    floor = floor_of(**{'floor.cm_height': 0.05})
    acceleration = 3.0
    loads = floor.loads([MASS * acceleration, 0.0])
    change = MASS * acceleration * 0.05 / (4 * HALF_SIDE)
    front = floor.contacts[:, 0] > 0
    assert_allclose(loads[front], MASS * G / 4 - change, rtol=1e-12)
    assert_allclose(loads[~front], MASS * G / 4 + change, rtol=1e-12)


def test_least_norm_forces_give_the_wrench():
    """Mᵀ f = W for the forces of eq. (21), any layout."""
    for overrides in ({}, {'robot.wheel_angles_deg': [60.0, 135.0, 225.0, 300.0]},
                      {'robot.wheel_angles_deg': [0.0, 120.0, 240.0],
                       'robot.wheel_betas_deg': [0.0, 0.0, 0.0]}):
        model = make_model(**overrides)
        floor = FloorModel(model)
        wrench = np.array([3.0, -2.0, 0.4])
        assert_allclose(model.M.T @ floor.wheel_forces(wrench), wrench, atol=1e-12)
        assert floor.free_forces.shape == (model.wheel_count, model.wheel_count - 3)


def _lp_scale(floor, w1, w0, vectoring):
    """Return the same limit from an LP over (s, t) by scipy, written independently."""
    f1, f0 = floor.allocation @ w1, floor.allocation @ w0
    loads1 = floor.mu * (floor.transfer @ w1[:2])
    loads0 = floor.mu * (floor.static_loads + floor.transfer @ w0[:2])
    free = floor.free_forces if vectoring else np.zeros((len(f1), 0))
    k = free.shape[1]
    a_ub, b_ub = [], []
    for i in range(len(f1)):
        for sign in (1.0, -1.0):
            a_ub.append([sign * f1[i] - loads1[i], *(sign * free[i])])
            b_ub.append(loads0[i] - sign * f0[i])
    result = linprog([-1.0] + [0.0] * k, A_ub=a_ub, b_ub=b_ub,
                     bounds=[(0, 1)] + [(None, None)] * k, method='highs-ds')
    return result.x[0] if result.status == 0 else 0.0


@pytest.mark.parametrize('layout', [{}, {'robot.wheel_angles_deg': [60.0, 135.0, 225.0, 300.0],
                                         'robot.com_offset': [0.005, -0.01]}])
def test_traction_scale_equals_an_independent_lp(layout):
    """200 random wanted wrenches, plain and vectored: the scale equals scipy's LP."""
    floor = floor_of(**{'floor.mu': 0.5, **layout})
    rng = np.random.default_rng(7)
    gaps = []
    binding = 0
    for _ in range(200):
        w1 = rng.normal(size=3) * [MASS * 8, MASS * 8, 0.3]
        w0 = rng.normal(size=3) * [MASS, MASS, 0.02]
        for vectoring in (False, True):
            ours = floor.traction_scale(w1, w0, vectoring=vectoring)
            gaps.append(abs(ours - _lp_scale(floor, w1, w0, vectoring)))
            binding += 0.0 < ours < 1.0
        assert floor.traction_scale(w1, w0, vectoring=True) >= floor.traction_scale(
            w1, w0) - 1e-12
    assert max(gaps) < 1e-9
    assert binding > 100, 'the cases must exercise the limit'


def test_vectoring_moves_force_to_the_loaded_wheels():
    """Forward braking: the rear wheels carry more; the best split uses that, W unchanged."""
    model = make_model(**{'floor.cm_height': 0.08})
    floor = FloorModel(model)
    wrench = np.array([MASS * 5.0, 0.0, 0.0])
    loads = floor.loads(wrench[:2])
    plain = floor.wheel_forces(wrench)
    best, ratio = best_free_forces(plain, floor.mu * loads, floor.free_forces)
    assert_allclose(model.M.T @ best, wrench, atol=1e-10)
    plain_ratio = float(np.max(np.abs(plain) / (floor.mu * loads)))
    assert ratio < plain_ratio
    # Brute force over the one free direction: nothing better than the LP's split.
    steps = np.linspace(-10, 10, 200001)
    shifted = plain[None, :] + steps[:, None] * floor.free_forces[:, 0][None, :]
    brute = np.min(np.max(np.abs(shifted) / (floor.mu * loads), axis=1))
    assert ratio <= brute + 1e-9
    assert ratio == pytest.approx(brute, abs=1e-4)


@pytest.mark.parametrize('layout', [{}, {'robot.wheel_angles_deg': [60.0, 135.0, 225.0, 300.0],
                                         'robot.com_offset': [0.005, -0.01],
                                         'floor.cm_height': 0.08}])
def test_free_shift_is_the_best_split_of_an_lp_and_moves_nothing(layout):
    """The closed-form shift: the LP's least utilisation, in null(Mᵀ), every wrench."""
    model = make_model(**{'floor.gravity': G, **layout})
    floor = FloorModel(model)
    rng = np.random.default_rng(11)
    gaps, moved = [], []
    for _ in range(300):
        wrench = rng.normal(size=3) * [MASS * 3, MASS * 3, 0.1]
        limits = floor.mu * floor.loads(wrench[:2])
        if np.any(limits <= 0.0):
            continue
        forces = floor.wheel_forces(wrench)
        shifted = forces + floor.free_shift(wrench)
        _, best = best_free_forces(forces, limits, floor.free_forces)
        gaps.append(abs(np.max(np.abs(shifted) / limits) - best))
        moved.append(np.max(np.abs(model.M.T @ shifted - wrench)))
    assert len(gaps) > 200
    assert max(gaps) < 1e-12
    assert max(moved) < 1e-12


def test_free_shift_is_zero_with_three_wheels():
    """No free direction with three wheels: eq. (21)'s split is the only one."""
    floor = floor_of(**{'robot.wheel_angles_deg': [0.0, 120.0, 240.0],
                        'robot.wheel_betas_deg': [0.0, 0.0, 0.0]})
    assert_allclose(floor.free_shift([5.0, -3.0, 0.1]), np.zeros(3), atol=0.0)
