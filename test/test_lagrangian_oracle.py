"""
Independent symbolic oracles (sympy) for the robot's inertia and velocity-product terms.

H_r (report eqs. 10-16) is derived here from the report's own recipe: the kinetic energy (10)
with the centre-of-mass velocity (11) and the body twist v_r = r M⁺ omega_w (12), then the
Hessian d²T/d(omega_w)². M is built from symbolic alpha_i, beta_i, l_i and M⁺ = (MᵀM)⁻¹Mᵀ is
formed by sympy (adjugate over determinant), so nothing of ``ssl_omni_control`` enters the
oracle. The report leaves the case with a CM offset to a MATLAB script it does not include;
this is that script.

The velocity-product term c(v_r) of MODEL_NOTES E3 is derived from Lagrange's equations of the
free planar rigid body in world coordinates (X, Y, psi), which are holonomic, then expressed in
the body frame: no rotating-frame formula is assumed.
"""

import functools
import math

from conftest import layout_flat
import numpy as np
import pytest
from ssl_omni_control.model.dynamics import body_inertia_matrix, OmniModel, velocity_product_body
from ssl_omni_sim.studies.config import params_from_flat
import sympy as sp

RTOL = 1e-9
OFFSETS = [(0.0, 0.0), (0.012, -0.007), (-0.02, 0.015), (0.0, 0.025)]
LAYOUT_NAMES = ['report', 'asymmetric', 'three_wheel', 'skewed']

m_s, inertia_s, x_s, y_s, r_s = sp.symbols('m I_cm x_cm y_cm r', positive=True)


@functools.lru_cache(maxsize=None)
def symbolic_pinv(count):
    """Return M⁺(alpha, beta, l) of eqs. (2), (5) for ``count`` wheels, lambdified."""
    alpha = sp.symbols(f'alpha1:{count + 1}')
    beta = sp.symbols(f'beta1:{count + 1}')
    dist = sp.symbols(f'l1:{count + 1}', positive=True)
    matrix = sp.Matrix([[-sp.sin(alpha[i] + beta[i]), sp.cos(alpha[i] + beta[i]),
                         dist[i] * sp.cos(beta[i])] for i in range(count)])
    gram = matrix.T * matrix
    pinv = gram.adjugate() * matrix.T / gram.det()
    return sp.lambdify([alpha, beta, dist], pinv, 'numpy', cse=True)


def kinetic_energy(pinv, speeds):
    """Return T of eqs. (10)-(12): v_r = r M⁺ omega_w, v_cm = [v - w y_cm, v_n + w x_cm]."""
    v, v_n, omega = r_s * pinv * speeds
    v_cm = sp.Matrix([v - omega * y_s, v_n + omega * x_s])
    return sp.Rational(1, 2) * m_s * v_cm.dot(v_cm) + sp.Rational(1, 2) * inertia_s * omega**2


@functools.lru_cache(maxsize=None)
def lagrangian_hessian(count):
    """
    Return d²T/d(omega_w)² as a function of (M⁺ entries, m, I_cm, x_cm, y_cm, r).

    M⁺ enters as a 3 x n matrix of free symbols, substituted numerically late.
    """
    pinv = sp.Matrix(3, count, lambda i, j: sp.Symbol(f'p_{i}{j}'))
    speeds = sp.Matrix(sp.symbols(f'omega1:{count + 1}'))
    hessian = sp.hessian(kinetic_energy(pinv, speeds), list(speeds))
    return sp.lambdify([list(pinv), m_s, inertia_s, x_s, y_s, r_s], hessian, 'numpy')


def oracle_h_r(flat):
    """Return the symbolic Lagrangian's H_r for a flat configuration (angles in degrees)."""
    count = len(flat['robot.wheel_angles_deg'])
    alpha = [math.radians(a) for a in flat['robot.wheel_angles_deg']]
    beta = [math.radians(b) for b in flat.get('robot.wheel_betas_deg') or [0.0] * count]
    dist = flat.get('robot.wheel_distances') or [flat['robot.wheel_distance']] * count
    pinv = np.asarray(symbolic_pinv(count)(alpha, beta, dist), dtype=float)
    x_cm, y_cm = flat['robot.com_offset']
    return np.asarray(lagrangian_hessian(count)(
        pinv.ravel(), flat['robot.mass'], flat['robot.inertia'], x_cm, y_cm,
        flat['robot.wheel_radius']), dtype=float)


@functools.lru_cache(maxsize=None)
def exact_report_pinv():
    """Return M⁺ of the report's layout (Table 1, E1) exactly, with a symbolic l."""
    dist = sp.Symbol('l', positive=True)
    matrix = sp.Matrix([[-sp.sin(a), sp.cos(a), dist]
                        for a in (sp.pi / 4, 3 * sp.pi / 4, 5 * sp.pi / 4, 7 * sp.pi / 4)])
    return sp.simplify((matrix.T * matrix).inv() * matrix.T), dist


def test_exact_pinv_is_eq_7():
    """Sympy's exact M⁺ of the report's layout is the printed matrix of eq. (7)."""
    pinv, dist = exact_report_pinv()
    q = sp.sqrt(2) / 4
    printed = sp.Matrix([[-q, -q, q, q], [q, -q, -q, q], [1 / (4 * dist)] * 4])
    assert sp.simplify(pinv - printed) == sp.zeros(3, 4)


def test_exact_hessian_is_eqs_13_to_16():
    """With x_cm = y_cm = 0 the symbolic Hessian is (13) with I_d, I_wc, I_sc of (14)-(16)."""
    pinv, dist = exact_report_pinv()
    speeds = sp.Matrix(sp.symbols('omega1:5'))
    hessian = sp.hessian(kinetic_energy(pinv, speeds).subs({x_s: 0, y_s: 0}), list(speeds))
    i_wc = inertia_s * r_s**2 / (16 * dist**2)
    i_d = m_s * r_s**2 / 4 + i_wc
    i_sc = i_wc - m_s * r_s**2 / 4
    printed = sp.Matrix([[i_d, i_wc, i_sc, i_wc], [i_wc, i_d, i_wc, i_sc],
                         [i_sc, i_wc, i_d, i_wc], [i_wc, i_sc, i_wc, i_d]])
    assert sp.simplify(hessian - printed) == sp.zeros(4, 4)


@pytest.mark.parametrize('offset', OFFSETS)
def test_h_r_matches_exact_report_hessian_with_offset(offset):
    """H_r equals the exact symbolic Hessian of the report's layout for a CM offset."""
    pinv, dist = exact_report_pinv()
    speeds = sp.Matrix(sp.symbols('omega1:5'))
    hessian = sp.hessian(kinetic_energy(pinv, speeds), list(speeds))
    flat = layout_flat('report', **{'robot.com_offset': list(offset)})
    values = {m_s: flat['robot.mass'], inertia_s: flat['robot.inertia'], x_s: offset[0],
              y_s: offset[1], r_s: flat['robot.wheel_radius'], dist: flat['robot.wheel_distance']}
    expected = np.array(hessian.subs(values).evalf(30), dtype=float)
    model = OmniModel(params_from_flat(flat))
    np.testing.assert_allclose(model.H_r, expected, rtol=RTOL, atol=1e-15)


@pytest.mark.parametrize('offset', OFFSETS)
@pytest.mark.parametrize('layout', LAYOUT_NAMES)
def test_h_r_matches_symbolic_lagrangian(layout, offset):
    """OmniModel.H_r is d²T/d(omega_w)² of eqs. (10)-(12) for general layouts and offsets."""
    flat = layout_flat(layout, **{'robot.com_offset': list(offset)})
    model = OmniModel(params_from_flat(flat))
    np.testing.assert_allclose(model.H_r, oracle_h_r(flat), rtol=RTOL, atol=1e-15)


@pytest.mark.parametrize('offset', OFFSETS)
@pytest.mark.parametrize('layout', LAYOUT_NAMES)
def test_h_r_symmetric_psd_rank_3(layout, offset):
    """H_r is symmetric, positive semi-definite, and of rank 3 for any n (MODEL_NOTES P1)."""
    flat = layout_flat(layout, **{'robot.com_offset': list(offset)})
    h_r = OmniModel(params_from_flat(flat)).H_r
    np.testing.assert_allclose(h_r, h_r.T, rtol=0.0, atol=1e-18)
    eigenvalues = np.linalg.eigvalsh(h_r)
    scale = np.max(eigenvalues)
    assert np.all(eigenvalues >= -1e-12 * scale)
    assert np.sum(eigenvalues > 1e-9 * scale) == 3
    assert np.linalg.matrix_rank(h_r, tol=1e-9 * scale) == 3


def world_frame_body_dynamics():
    """
    Return (D, c) of D v_r' + c(v_r) = F_r from Lagrange's equations in the world frame.

    Generalized coordinates (X, Y, psi) of the reference point and heading; the CM is at
    [X, Y] + R(psi) [x_cm, y_cm]. A net force F (world) at the reference point and a moment
    tau_O about it do the virtual work F . d[X, Y] + tau_O d psi, so the generalized forces are
    (F_X, F_Y, tau_O); F_r = [R(psi)ᵀ F, tau_O]. The body twist enters through
    [X', Y'] = R(psi) [v, v_n] and psi' = omega.
    """
    t = sp.Symbol('t')
    pos_x, pos_y, psi = (sp.Function(name)(t) for name in ('X', 'Y', 'psi'))
    v, v_n, omega = (sp.Function(name)(t) for name in ('v', 'v_n', 'omega'))
    cos, sin = sp.cos(psi), sp.sin(psi)
    cm = sp.Matrix([pos_x + cos * x_s - sin * y_s, pos_y + sin * x_s + cos * y_s])
    cm_rate = cm.diff(t)
    energy = (sp.Rational(1, 2) * m_s * cm_rate.dot(cm_rate)
              + sp.Rational(1, 2) * inertia_s * psi.diff(t)**2)
    forces = [sp.diff(energy, q.diff(t)).diff(t) - sp.diff(energy, q)
              for q in (pos_x, pos_y, psi)]
    rate_x = cos * v - sin * v_n
    rate_y = sin * v + cos * v_n
    second = {pos_x.diff(t, 2): rate_x.diff(t).subs(psi.diff(t), omega),
              pos_y.diff(t, 2): rate_y.diff(t).subs(psi.diff(t), omega),
              psi.diff(t, 2): omega.diff(t)}
    first = {pos_x.diff(t): rate_x, pos_y.diff(t): rate_y, psi.diff(t): omega}
    forces = [f.subs(second).subs(first) for f in forces]
    body = [cos * forces[0] + sin * forces[1], -sin * forces[0] + cos * forces[1], forces[2]]
    accel = sp.symbols('a_v a_vn a_omega')
    twist = sp.symbols('v v_n omega')
    plain = {v.diff(t): accel[0], v_n.diff(t): accel[1], omega.diff(t): accel[2]}
    plain_twist = {v: twist[0], v_n: twist[1], omega: twist[2]}
    body = sp.Matrix([sp.simplify(sp.expand(f.subs(plain).subs(plain_twist))) for f in body])
    inertia = body.jacobian(accel)
    velocity_product = sp.simplify(body.subs({a: 0 for a in accel}))
    assert sp.simplify(body - inertia * sp.Matrix(accel) - velocity_product) == sp.zeros(3, 1)
    return inertia, velocity_product, twist


@pytest.fixture(scope='module')
def world_dynamics():
    """Return the world-frame Lagrange derivation (D, c, twist symbols), derived once."""
    return world_frame_body_dynamics()


def test_world_frame_lagrange_is_heading_free(world_dynamics):
    """The body-frame equations of the derivation no longer depend on the heading psi."""
    inertia, velocity_product, _ = world_dynamics
    names = {s.name for s in inertia.free_symbols | velocity_product.free_symbols}
    assert 'psi' not in names and 't' not in names


def test_world_frame_lagrange_gives_closed_form_c(world_dynamics):
    """The derivation gives, symbolically, c(v_r) and D as MODEL_NOTES E3 writes them."""
    inertia, velocity_product, (v, v_n, omega) = world_dynamics
    m, x, y = m_s, x_s, y_s
    notes_c = sp.Matrix([-m * omega * (v_n + omega * x), m * omega * (v - omega * y),
                         m * omega * (x * v + y * v_n)])
    notes_d = sp.Matrix([[m, 0, -m * y], [0, m, m * x],
                         [-m * y, m * x, inertia_s + m * (x**2 + y**2)]])
    assert sp.simplify(velocity_product - notes_c) == sp.zeros(3, 1)
    assert sp.simplify(inertia - notes_d) == sp.zeros(3, 3)
    # c does no work: v_r . c = 0 identically.
    assert sp.simplify(sp.Matrix([v, v_n, omega]).dot(velocity_product)) == 0


@pytest.mark.parametrize('offset', OFFSETS)
def test_velocity_product_body_matches_world_frame_lagrange(world_dynamics, offset):
    """velocity_product_body and body_inertia_matrix equal the world-frame derivation."""
    inertia, velocity_product, twist = world_dynamics
    mass, moment = 2.5, 0.008
    c_fun = sp.lambdify([twist, m_s, x_s, y_s], velocity_product, 'numpy')
    d_fun = sp.lambdify([m_s, inertia_s, x_s, y_s], inertia, 'numpy')
    rng = np.random.default_rng(7)
    for sample in rng.normal(scale=[2.0, 2.0, 15.0], size=(20, 3)):
        expected = np.asarray(c_fun(sample, mass, *offset), dtype=float).ravel()
        actual = velocity_product_body(sample, mass, offset)
        np.testing.assert_allclose(actual, expected, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(body_inertia_matrix(mass, moment, offset),
                               np.asarray(d_fun(mass, moment, *offset), dtype=float),
                               rtol=1e-14, atol=1e-16)
