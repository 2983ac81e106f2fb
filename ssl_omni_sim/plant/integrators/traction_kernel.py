"""
The traction plant's step, compiled: ROS2 on the fused traction law in one numba kernel.

The law is :class:`~ssl_omni_sim.plant.integrators.traction_rates.TractionRates`' (its
constants, packed once into one float64 vector), the integrator is
:class:`~ssl_omni_sim.plant.integrators.rosenbrock.RosenbrockIntegrator`'s ROS2 with the same
adaptive sub-steps, error test, step control and Jacobian reuse; one call of :func:`_step`
integrates a whole plant step and writes what the plant's sample needs (end state, travel,
books, mean currents and voltages, the odometry's twist, the floor at the end, the kinetic
energy) into one output vector. Any wheel count, both drivers, any number of dry friction
effects, roller friction, a CM offset and the lift-off clamp.

Why compiled: a traction step was about 70 numpy calls on vectors of 3 to 8 entries, each
costing as much as tens of float operations (``docs/plant_numerics.md``, "The traction
model's cost"); in compiled loops the whole step costs about as much as five of those calls.

Every array the kernels take is float64, C-contiguous and writable, allocated here once;
the entry points have that one signature, compiled when this module is imported (any other
array is refused, not compiled again). The compiled code is cached next to this module
(``__pycache__``, numba's ``cache=True``; else under numba's user cache folder): the first
import on a machine compiles (about 15 s), later ones load it (0.2 s); where no cache folder
is writable, every process compiles at import. The plant imports this module only for
``traction``. A test pins the step to the batch's independent vectorised implementation
(``test/test_traction_kernel.py``).
"""

import math
from typing import Tuple

import numba
import numpy as np

from ssl_omni_sim.plant.effects.floor_contact import TIPPING_DETERMINANT, tipping_error
from ssl_omni_sim.plant.integrators.rosenbrock import (Evaluation, GAMMA, GROWTH_LIMIT,
                                                       MAX_SUBSTEPS, SAFETY, SHRINK_LIMIT)
from ssl_omni_sim.plant.integrators.traction_rates import (JACOBIAN_AGE, JACOBIAN_DRIFT,
                                                           TractionRates)

#: What a kernel returns: done, a contact that would tip the robot, a singular ``W``.
OK, TIPPING, SINGULAR = 0, 1, 2

# The scalars at the head of the constants.
(_COUNT, _DRY_COUNT, _INVERSE_WHEEL, _DAMPING, _GAIN, _RESISTANCE, _BACK_EMF, _MID_FACTOR,
 _HALF_BAND, _MODAL, _SUPPLY_CURRENT, _EMF_SLOPE, _MASS, _X_CM, _Y_CM, _SLIP_VELOCITY,
 _PERIOD, _MAX_SUBSTEP, _MIN_SUBSTEP, _WHEEL_INERTIA, _SCALARS) = range(21)
# The blocks of the constants: (name, size in n wheels and k dry friction effects).
_CONSTANT_BLOCKS = (
    ('inverse_body', lambda n, k: 9), ('body_inertia', lambda n, k: 9),
    ('slip_map', lambda n, k: 2 * n * (n + 3)), ('accelerations', lambda n, k: (n + 3) * 2 * n),
    ('scaled_accelerations', lambda n, k: (n + 3) * 2 * n),
    ('coefficients', lambda n, k: 2 * n), ('dissipation', lambda n, k: 2 * n),
    ('load_map', lambda n, k: 12 * n), ('first', lambda n, k: 4 * n),
    ('second', lambda n, k: 4 * n), ('static_force_map', lambda n, k: 4 * n),
    ('loads_map', lambda n, k: 6 * n), ('transfer_twice', lambda n, k: 4 * n),
    ('coulomb_torques', lambda n, k: k * n), ('coulomb_speeds', lambda n, k: k),
    ('weights', lambda n, k: n + 3), ('speed_readout', lambda n, k: (n + 3) * n))
# The kernel's persistent state: z, the sub-step proposal, the kept Jacobian and its LU.
_STATE_BLOCKS = (
    ('z', lambda n, k: n + 3), ('scalars', lambda n, k: 10),
    ('jacobian_code', lambda n, k: n), ('jacobian_at', lambda n, k: (2 + k) * n),
    ('jacobian', lambda n, k: (n + 3) ** 2), ('factors', lambda n, k: (n + 3) ** 2),
    ('pivots', lambda n, k: n + 3))
# The state's scalars.
(_SUBSTEP, _HAS_JACOBIAN, _JACOBIAN_AGE, _FACTORED, _FACTORED_AT, _ACCEPTED, _REJECTED,
 _FORCED, _JACOBIANS, _DRIFT) = range(10)
# What a step writes.
_OUT_BLOCKS = (
    ('velocity', lambda n, k: n + 3), ('travel', lambda n, k: n + 3),
    ('means', lambda n, k: n), ('voltages', lambda n, k: n), ('limited', lambda n, k: n),
    ('slip', lambda n, k: n), ('loads', lambda n, k: n), ('commanded', lambda n, k: n),
    ('twist', lambda n, k: 3),
    # integrals (3), odometry travel (3), null speed, kinetic energy, lifted wheels,
    # switches, rejected, forced, the refused determinant.
    ('scalars', lambda n, k: 13))
_BLOCK_NAMES = tuple(f'{group}.{name}' for group, blocks in (
    ('constants', _CONSTANT_BLOCKS), ('state', _STATE_BLOCKS), ('out', _OUT_BLOCKS))
    for name, _ in blocks)
# Each block's (start, stop) in its vector: the header after the scalars.
_OFFSETS = _SCALARS
(_INVERSE_BODY, _BODY_INERTIA, _SLIP_MAP, _ACCELERATIONS, _SCALED_ACCELERATIONS,
 _COEFFICIENTS, _DISSIPATION, _LOAD_MAP, _FIRST, _SECOND, _STATIC_FORCE_MAP, _LOADS_MAP,
 _TRANSFER_TWICE, _COULOMB_TORQUES, _COULOMB_SPEEDS, _WEIGHTS, _SPEED_READOUT,
 _Z, _STATE_SCALARS, _JACOBIAN_CODE, _JACOBIAN_AT, _JACOBIAN, _FACTORS, _PIVOTS,
 _VELOCITY, _TRAVEL, _MEANS, _VOLTAGES, _LIMITED, _SLIP, _LOADS, _COMMANDED, _TWIST,
 _OUT_SCALARS) = range(len(_BLOCK_NAMES))
_TOLERANCE = 1e-9
_FINISHED = 1e-12
#: The one signature of the entry points, compiled (or loaded from the cache) at import:
#: float64 C-contiguous vectors only, so that no other array compiles another version.
_SIGNATURE = 'int64(float64[::1], float64[::1], float64[::1], float64[::1])'


def _compiled(*signature):
    """
    Return numba's ``njit`` with ``cache=True``, or without where no cache folder is writable.

    numba caches next to the module, else under ``~/.cache/numba`` (or ``NUMBA_CACHE_DIR``);
    with neither writable, ``cache=True`` raises at decoration: then each process compiles.
    """
    def decorate(function):
        try:
            return numba.njit(*signature, cache=True)(function)
        except RuntimeError as error:
            if 'no locator available' not in str(error):
                raise
            return numba.njit(*signature)(function)
    return decorate


def _layout(blocks, n: int, k: int, start: int) -> list:
    """Return the (start, stop) of each block, packed from ``start``."""
    spans = []
    for _, size in blocks:
        spans.append((start, start + size(n, k)))
        start += size(n, k)
    return spans


# -- the law -------------------------------------------------------------------------------

@numba.njit(inline='always')
def _part(array, constants, block):
    """Return the view of ``block`` in ``array`` (its span is in the constants' header)."""
    start = int(constants[_OFFSETS + 2 * block])
    return array[start:int(constants[_OFFSETS + 2 * block + 1])]


@_compiled()
def _contact(c, z, scratch):
    """
    Solve the contact at z into ``scratch``; return det(I - P T).

    ``scratch``: ``[s; u] / σ`` (2n), q (2n), the loads twice clamped at zero (2n), lifted
    (2n, 1.0 or 0.0), then ``F_h`` (2) and ``(I - P T)⁻¹`` (4, row-major). At a determinant
    at or below the tipping limit nothing after q is written.
    """
    n = int(c[_COUNT])
    v, m = n + 3, 2 * n
    slip_map, load_map = _part(c, c, _SLIP_MAP), _part(c, c, _LOAD_MAP)
    loads_map = _part(c, c, _LOADS_MAP)
    for i in range(m):
        total = 0.0
        for j in range(v):
            total += slip_map[i * v + j] * z[j]
        scratch[i] = total
        scratch[m + i] = math.tanh(total)
    x00 = x01 = x10 = x11 = b0 = b1 = 0.0
    for i in range(m):
        q = scratch[m + i]
        x00 += load_map[i] * q
        x01 += load_map[m + i] * q
        x10 += load_map[2 * m + i] * q
        x11 += load_map[3 * m + i] * q
        b0 += load_map[4 * m + i] * q
        b1 += load_map[5 * m + i] * q
    a, b, cc, d = 1.0 - x00, -x01, -x10, 1.0 - x11
    determinant = a * d - b * cc
    if not determinant > TIPPING_DETERMINANT:
        return determinant
    i0, i1, i2, i3 = d / determinant, -b / determinant, -cc / determinant, a / determinant
    force_x, force_y = i0 * b0 + i1 * b1, i2 * b0 + i3 * b1
    tail = 4 * m
    scratch[tail], scratch[tail + 1] = force_x, force_y
    scratch[tail + 2], scratch[tail + 3], scratch[tail + 4], scratch[tail + 5] = i0, i1, i2, i3
    for i in range(m):
        load = loads_map[3 * i] + loads_map[3 * i + 1] * force_x + loads_map[3 * i + 2] * force_y
        if load < 0.0:
            scratch[2 * m + i], scratch[3 * m + i] = 0.0, 1.0
        else:
            scratch[2 * m + i], scratch[3 * m + i] = load, 0.0
    return determinant


@_compiled()
def _evaluate(c, z, command, rate, quadrature, code, watched, scratch):
    """
    Write the rates, the quadrature, the driver codes and the watched tanh at z.

    ``rate`` (n + 3), ``quadrature`` ([electrical, copper, friction] [W], the applied
    currents [A]: 3 + n), ``code`` (per wheel -1, 0, 1), ``watched`` (q, then each dry
    friction's tanh: (2 + k) n), the contact in ``scratch`` (:func:`_contact`). Return
    det(I - P T); at or below the tipping limit nothing else is written.
    """
    determinant = _contact(c, z, scratch)
    if not determinant > TIPPING_DETERMINANT:
        return determinant
    n, k = int(c[_COUNT]), int(c[_DRY_COUNT])
    v, m = n + 3, 2 * n
    accelerations = _part(c, c, _SCALED_ACCELERATIONS)
    dissipation = _part(c, c, _DISSIPATION)
    dissipated = 0.0
    for i in range(m):
        scaled, q = scratch[i], scratch[m + i]
        loaded = scratch[2 * m + i] * q
        scratch[4 * m + 6 + i] = loaded
        dissipated += loaded * (dissipation[i] * scaled)
        watched[i] = q
    for row in range(v):
        total = 0.0
        for i in range(m):
            total += accelerations[row * m + i] * scratch[4 * m + 6 + i]
        rate[row] = total
    # The driver: its mode per wheel by the band |omega - mid(u)| <= V_s / (K N).
    inverse_wheel, damping, gain = c[_INVERSE_WHEEL], c[_DAMPING], c[_GAIN]
    modal, band, mid = c[_MODAL] != 0.0, c[_HALF_BAND], c[_MID_FACTOR]
    supply, slope = c[_SUPPLY_CURRENT], c[_EMF_SLOPE]
    squares = cross = viscous = 0.0
    for i in range(n):
        speed = z[i]
        mode = 0
        if modal:
            deviation = speed - command[i] * mid
            mode = 1 if deviation > band else -1 if deviation < -band else 0
        code[i] = mode
        current = command[i] if mode == 0 else mode * supply - slope * speed
        quadrature[3 + i] = current
        rate[i] += (gain * current - damping * speed) * inverse_wheel
        squares += current * current
        cross += current * speed
        viscous += speed * speed
    # -D⁻¹ c(v_r) on the body's rows (MODEL_NOTES E3).
    body = _part(c, c, _INVERSE_BODY)
    mass, x_cm, y_cm = c[_MASS], c[_X_CM], c[_Y_CM]
    forward, left, turn = z[n], z[n + 1], z[n + 2]
    c0 = -mass * turn * (left + turn * x_cm)
    c1 = mass * turn * (forward - turn * y_cm)
    c2 = mass * turn * (x_cm * forward + y_cm * left)
    for row in range(3):
        rate[n + row] -= body[3 * row] * c0 + body[3 * row + 1] * c1 + body[3 * row + 2] * c2
    friction = damping * viscous + dissipated
    torques, speeds = _part(c, c, _COULOMB_TORQUES), _part(c, c, _COULOMB_SPEEDS)
    for effect in range(k):
        for i in range(n):
            dry = math.tanh(z[i] / speeds[effect])
            torque = torques[effect * n + i]
            watched[m + effect * n + i] = dry
            rate[i] -= inverse_wheel * torque * dry
            friction += z[i] * (torque * dry)
    copper = c[_RESISTANCE] * squares
    quadrature[0] = copper + c[_BACK_EMF] * cross
    quadrature[1] = copper
    quadrature[2] = friction
    return determinant


@_compiled()
def _jacobian(c, z, code, watched, scratch, out):
    """
    Write dz'/dz at z (row-major, (n + 3)²) from the contact :func:`_evaluate` left.

    ``d phi / d z = [diag(c N) + diag(c q) S dN/dq] diag(q' / σ) G`` with
    ``dN/dq = T (I - P T)⁻¹ [X_k F_h + P_k N_0]_k`` (zero rows for lifted wheels), the
    driver's and viscous slopes on the wheels, the velocity product's on the body, the dry
    friction's ``T_c (1 - tanh²) / c``.
    """
    n, k = int(c[_COUNT]), int(c[_DRY_COUNT])
    v, m = n + 3, 2 * n
    slip_map, accelerations = _part(c, c, _SLIP_MAP), _part(c, c, _ACCELERATIONS)
    coefficients = _part(c, c, _COEFFICIENTS)
    first, second = _part(c, c, _FIRST), _part(c, c, _SECOND)
    static, transfer = _part(c, c, _STATIC_FORCE_MAP), _part(c, c, _TRANSFER_TWICE)
    tail = 4 * m
    force_x, force_y = scratch[tail], scratch[tail + 1]
    i0, i1, i2, i3 = scratch[tail + 2], scratch[tail + 3], scratch[tail + 4], scratch[tail + 5]
    rates = np.empty((m, v))                          # dq/dz
    for i in range(m):
        q = scratch[m + i]
        for j in range(v):
            rates[i, j] = (1.0 - q * q) * slip_map[i * v + j]
    # (I - P T)⁻¹ times the sensitivity's product with dq/dz: 2 x v.
    sensitivity = np.zeros((2, v))
    for row in range(2):
        for i in range(m):
            weight = first[row * m + i] * force_x + second[row * m + i] * force_y + static[
                row * m + i]
            for j in range(v):
                sensitivity[row, j] += weight * rates[i, j]
    contact = np.empty((m, v))
    for i in range(m):
        lifted = scratch[3 * m + i] != 0.0
        t0, t1 = transfer[2 * i], transfer[2 * i + 1]
        weight, factor = coefficients[i] * scratch[2 * m + i], coefficients[i] * scratch[m + i]
        for j in range(v):
            load_rate = 0.0
            if not lifted:
                load_rate = (t0 * (i0 * sensitivity[0, j] + i1 * sensitivity[1, j])
                             + t1 * (i2 * sensitivity[0, j] + i3 * sensitivity[1, j]))
            contact[i, j] = weight * rates[i, j] + factor * load_rate
    for row in range(v):
        for j in range(v):
            total = 0.0
            for i in range(m):
                total += accelerations[row * m + i] * contact[i, j]
            out[row * v + j] = total
    inverse_wheel = c[_INVERSE_WHEEL]
    for i in range(n):
        slope = c[_EMF_SLOPE] if code[i] != 0 else 0.0
        out[i * v + i] -= (c[_DAMPING] + c[_GAIN] * slope) * inverse_wheel
    body = _part(c, c, _INVERSE_BODY)
    mass, x_cm, y_cm = c[_MASS], c[_X_CM], c[_Y_CM]
    forward, left, turn = z[n], z[n + 1], z[n + 2]
    product = np.array((
        (0.0, -mass * turn, -mass * (left + 2.0 * turn * x_cm)),
        (mass * turn, 0.0, mass * (forward - 2.0 * turn * y_cm)),
        (mass * turn * x_cm, mass * turn * y_cm, mass * (x_cm * forward + y_cm * left))))
    for row in range(3):
        for j in range(3):
            out[(n + row) * v + n + j] -= (body[3 * row] * product[0, j]
                                           + body[3 * row + 1] * product[1, j]
                                           + body[3 * row + 2] * product[2, j])
    torques, speeds = _part(c, c, _COULOMB_TORQUES), _part(c, c, _COULOMB_SPEEDS)
    for effect in range(k):
        for i in range(n):
            dry = watched[m + effect * n + i]
            out[i * v + i] -= (inverse_wheel * torques[effect * n + i] * (1.0 - dry * dry)
                               / speeds[effect])


# -- the integrator ------------------------------------------------------------------------

@_compiled()
def _keep_jacobian(c, state, z, code, watched, scratch):
    """Reuse the kept Jacobian or compute it anew (TractionRates' rule; see the module)."""
    n = int(c[_COUNT])
    scalars = _part(state, c, _STATE_SCALARS)
    kept_code, kept_at = _part(state, c, _JACOBIAN_CODE), _part(state, c, _JACOBIAN_AT)
    scalars[_JACOBIAN_AGE] += 1.0
    reuse = scalars[_HAS_JACOBIAN] != 0.0 and scalars[_JACOBIAN_AGE] <= JACOBIAN_AGE
    if reuse:
        for i in range(n):
            if kept_code[i] != code[i]:
                reuse = False
    if reuse:
        drift = 0.0
        for i in range(kept_at.shape[0]):
            difference = watched[i] - kept_at[i]
            drift += difference * difference
        limit = scalars[_DRIFT]
        reuse = drift < limit * limit
    if reuse:
        return
    _jacobian(c, z, code, watched, scratch, _part(state, c, _JACOBIAN))
    kept_code[:] = code
    kept_at[:] = watched
    scalars[_JACOBIAN_AGE] = 1.0
    scalars[_HAS_JACOBIAN] = 1.0
    scalars[_FACTORED] = 0.0
    scalars[_JACOBIANS] += 1.0


@_compiled()
def _start(c, state, z, command, rate, quadrature, code, watched, scratch, results):
    """Evaluate a sub-step's start at z with its Jacobian (kept or anew); False: tipping."""
    determinant = _evaluate(c, z, command, rate, quadrature, code, watched, scratch)
    if not determinant > TIPPING_DETERMINANT:
        results[12] = determinant
        return False
    _keep_jacobian(c, state, z, code, watched, scratch)
    return True


@_compiled()
def _factor(c, state, h):
    """LU-factor ``W = I - gamma h J`` with partial pivoting unless kept; False if singular."""
    scalars = _part(state, c, _STATE_SCALARS)
    if scalars[_FACTORED] != 0.0 and scalars[_FACTORED_AT] == h:
        return True
    v = int(c[_COUNT]) + 3
    jacobian, lu = _part(state, c, _JACOBIAN), _part(state, c, _FACTORS)
    pivots = _part(state, c, _PIVOTS)
    scale = GAMMA * h
    for i in range(v * v):
        lu[i] = -scale * jacobian[i]
    for i in range(v):
        lu[i * v + i] += 1.0
    for column in range(v):
        pivot, largest = column, abs(lu[column * v + column])
        for row in range(column + 1, v):
            size = abs(lu[row * v + column])
            if size > largest:
                pivot, largest = row, size
        pivots[column] = pivot
        if largest == 0.0:
            return False
        if pivot != column:
            for j in range(v):
                lu[column * v + j], lu[pivot * v + j] = lu[pivot * v + j], lu[column * v + j]
        inverse = 1.0 / lu[column * v + column]
        for row in range(column + 1, v):
            factor = lu[row * v + column] * inverse
            lu[row * v + column] = factor
            if factor != 0.0:
                for j in range(column + 1, v):
                    lu[row * v + j] -= factor * lu[column * v + j]
    scalars[_FACTORED], scalars[_FACTORED_AT] = 1.0, h
    return True


@_compiled()
def _solve(c, state, right, out):
    """Write ``W⁻¹ right`` into ``out`` with the kept LU factors."""
    v = int(c[_COUNT]) + 3
    lu, pivots = _part(state, c, _FACTORS), _part(state, c, _PIVOTS)
    for i in range(v):
        out[i] = right[i]
    for i in range(v):
        pivot = int(pivots[i])
        if pivot != i:
            out[i], out[pivot] = out[pivot], out[i]
    for i in range(v):
        total = out[i]
        for j in range(i):
            total -= lu[i * v + j] * out[j]
        out[i] = total
    for i in range(v - 1, -1, -1):
        total = out[i]
        for j in range(i + 1, v):
            total -= lu[i * v + j] * out[j]
        out[i] = total / lu[i * v + i]


@_compiled()
def _readout(c, z, command, travel, totals, scratch, out, switches, rejected, forced):
    """Write the sample's numbers of a step that ended at z (see :class:`TractionKernel`)."""
    n = int(c[_COUNT])
    period = c[_PERIOD]
    results = _part(out, c, _OUT_SCALARS)
    _part(out, c, _VELOCITY)[:] = z
    _part(out, c, _TRAVEL)[:] = travel
    _part(out, c, _COMMANDED)[:] = command
    means, voltages = _part(out, c, _MEANS), _part(out, c, _VOLTAGES)
    resistance, emf = c[_RESISTANCE], c[_BACK_EMF] / period
    for i in range(3):
        results[i] = totals[i]
    for i in range(n):
        means[i] = totals[3 + i] / period
        voltages[i] = resistance * means[i] + emf * travel[i]
    # [r M⁺; P] omega_w: the odometry's twist and the speeds outside range(M) (P2); r M⁺ Δθ.
    readout, twist = _part(c, c, _SPEED_READOUT), _part(out, c, _TWIST)
    null = 0.0
    for row in range(n + 3):
        total = odometry = 0.0
        for i in range(n):
            total += readout[row * n + i] * z[i]
            odometry += readout[row * n + i] * travel[i]
        if row < 3:
            twist[row] = total
            results[3 + row] = odometry
        else:
            null += total * total
    results[6] = math.sqrt(null)
    # ½ J_eq |omega_w|² + ½ v_rᵀ D v_r.
    inertia = _part(c, c, _BODY_INERTIA)
    wheels = 0.0
    for i in range(n):
        wheels += z[i] * z[i]
    body = 0.0
    for row in range(3):
        body += z[n + row] * (inertia[3 * row] * z[n] + inertia[3 * row + 1] * z[n + 1]
                              + inertia[3 * row + 2] * z[n + 2])
    results[7] = 0.5 * (c[_WHEEL_INERTIA] * wheels + body)
    results[9], results[10], results[11] = switches, rejected, forced
    return _floor(c, z, scratch, out)


@_compiled()
def _floor(c, z, scratch, out):
    """Write the slip, the loads and the lifted wheels at z into ``out``."""
    n = int(c[_COUNT])
    results = _part(out, c, _OUT_SCALARS)
    determinant = _contact(c, z, scratch)
    if not determinant > TIPPING_DETERMINANT:
        results[12] = determinant
        return TIPPING
    slip, loads = _part(out, c, _SLIP), _part(out, c, _LOADS)
    lifted = 0
    for i in range(n):
        slip[i] = scratch[i] * c[_SLIP_VELOCITY]
        loads[i] = scratch[4 * n + i]
        lifted += scratch[6 * n + i] != 0.0
    results[8] = lifted
    return OK


@_compiled(_SIGNATURE)
def _step(c, state, command, out):
    """
    Integrate one plant step from the state's z under ``command``; write ``out``.

    ROS2 with adaptive sub-steps ending on the plant step (RosenbrockIntegrator.step, the
    same decisions); then the sample's readouts. Return :data:`OK`, or :data:`TIPPING`
    (the determinant in ``out``) or :data:`SINGULAR`, z then unchanged.
    """
    n, k = int(c[_COUNT]), int(c[_DRY_COUNT])
    v, m = n + 3, 2 * n
    scalars = _part(state, c, _STATE_SCALARS)
    results = _part(out, c, _OUT_SCALARS)
    period, min_substep = c[_PERIOD], c[_MIN_SUBSTEP]
    shortest = min_substep * (1.0 + _TOLERANCE)
    weights = _part(c, c, _WEIGHTS)
    # A copy: the state's z moves only when the whole step succeeded.
    z = _part(state, c, _Z).copy()
    scratch = np.empty(5 * m + 6)
    vectors = np.zeros((9, v))
    rate, stage_rate, k1, k2, predicted, difference, end, travel, scaled = (
        vectors[0], vectors[1], vectors[2], vectors[3], vectors[4], vectors[5], vectors[6],
        vectors[7], vectors[8])
    quadratures = np.zeros((3, 3 + n))
    start_quadrature, stage_quadrature, totals = quadratures[0], quadratures[1], quadratures[2]
    codes = np.zeros((3, n))
    start_code, stage_code, last_code = codes[0], codes[1], codes[2]
    watched = np.empty((2 + k) * n)
    limited = _part(out, c, _LIMITED)
    limited[:] = 0.0
    elapsed, switches, rejected, forced, pieces = 0.0, 0, 0, 0, 0
    wanted = scalars[_SUBSTEP]
    if not _start(c, state, z, command, rate, start_quadrature, start_code, watched, scratch,
                  results):
        return TIPPING
    while True:
        remaining = period - elapsed
        # End on the plant step, and never leave a sliver for the last sub-step.
        h = (remaining if wanted >= remaining * (1.0 - _TOLERANCE)
             else 0.5 * remaining if 2.0 * wanted > remaining else wanted)
        if pieces > 0:
            for i in range(n):
                if start_code[i] != last_code[i]:
                    switches += 1
                    break
        last_code[:] = start_code
        while True:
            if not _factor(c, state, h):
                return SINGULAR
            _solve(c, state, rate, k1)
            for i in range(v):
                predicted[i] = z[i] + h * k1[i]
            determinant = _evaluate(c, predicted, command, stage_rate, stage_quadrature,
                                    stage_code, watched, scratch)
            if not determinant > TIPPING_DETERMINANT:
                # The prediction left the law's domain: the sub-step's fault, not the state's.
                if h <= shortest:
                    results[12] = determinant
                    return TIPPING
                error, factor = math.inf, SHRINK_LIMIT
            else:
                for i in range(v):
                    stage_rate[i] -= k1[i] + k1[i]
                _solve(c, state, stage_rate, k2)
                for i in range(v):
                    difference[i] = (0.5 * h) * (k1[i] + k2[i])
                    end[i] = predicted[i] + difference[i]
                _solve(c, state, difference, scaled)
                error = 0.0
                for i in range(v):
                    weighted = scaled[i] * weights[i]
                    error += weighted * weighted
                error = math.sqrt(error)
                factor = (GROWTH_LIMIT if error == 0.0 else
                          min(GROWTH_LIMIT, max(SHRINK_LIMIT, SAFETY / math.sqrt(error))))
                if error <= 1.0 or h <= shortest:
                    if error > 1.0:
                        forced += 1
                    break
            rejected += 1
            h = max(min_substep, h * factor)
            # Shorter, and with a Jacobian of this very state.
            scalars[_HAS_JACOBIAN] = 0.0
            if not _start(c, state, z, command, rate, start_quadrature, start_code, watched,
                          scratch, results):
                return TIPPING
        half = 0.5 * h
        for i in range(3 + n):
            totals[i] += half * (start_quadrature[i] + stage_quadrature[i])
        for i in range(n):
            if start_code[i] != 0.0 or stage_code[i] != 0.0:
                limited[i] = 1.0
        for i in range(v):
            travel[i] += half * (z[i] + end[i])
            z[i] = end[i]
        pieces += 1
        elapsed += h
        wanted = min(c[_MAX_SUBSTEP], h * factor)
        if period - elapsed <= _FINISHED * period:
            break
        if not _start(c, state, z, command, rate, start_quadrature, start_code, watched,
                      scratch, results):
            return TIPPING
    scalars[_SUBSTEP] = wanted
    scalars[_ACCEPTED] += pieces
    scalars[_REJECTED] += rejected
    scalars[_FORCED] += forced
    status = _readout(c, z, command, travel, totals, scratch, out, switches, rejected, forced)
    if status == OK:
        _part(state, c, _Z)[:] = z
    return status


@_compiled()
def _evaluation(c, z, command, rate, quadrature, code, watched, jacobian):
    """Evaluate the rates at z and their Jacobian (tests; see TractionKernel.evaluate)."""
    scratch = np.empty(10 * int(c[_COUNT]) + 6)
    determinant = _evaluate(c, z, command, rate, quadrature, code, watched, scratch)
    if not determinant > TIPPING_DETERMINANT:
        return determinant
    _jacobian(c, z, code, watched, scratch, jacobian)
    return determinant


@_compiled(_SIGNATURE)
def _floor_at(c, z, scratch, out):
    """Write the floor at z into ``out`` (the plant's sample after a reset)."""
    return _floor(c, z, scratch, out)


class TractionKernel:
    """
    The traction plant's integrator, compiled (see the module).

    Parameters
    ----------
    rates : TractionRates
        The fused law's constants.
    period : float
        The plant's step [s]; every step ends on it.
    max_substep : float
        Longest sub-step [s].
    tolerance : ndarray, shape (n + 3,)
        Error allowed per sub-step on each velocity state (RosenbrockIntegrator's).
    twist_map, projector : ndarray, shapes (3, n) and (n, n)
        ``r M⁺`` and the null-space projector P of the odometry readouts.

    Raises
    ------
    ValueError
        If a tolerance is not > 0, or there is not one per velocity state.

    """

    name = 'rosenbrock'

    def __init__(self, rates: TractionRates, period: float, max_substep: float,
                 tolerance: np.ndarray, twist_map: np.ndarray, projector: np.ndarray):
        """Pack the constants and allocate the state and the output (see the class)."""
        n, k = rates.count, len(rates._coulomb_torques)
        size = n + 3
        scales = np.array(tolerance, dtype=float)
        if scales.shape != (size,) or not np.all(scales > 0.0):
            raise ValueError(f'tolerance must be {size} numbers > 0 (one per velocity state), '
                             f'got {tolerance!r}')
        self.count = n
        self.size = size
        self.tolerance = scales
        self.max_substep = min(max_substep, period)
        self.min_substep = period / MAX_SUBSTEPS
        self._mu = rates._mu
        spans = (_layout(_CONSTANT_BLOCKS, n, k, _OFFSETS + 2 * len(_BLOCK_NAMES))
                 + _layout(_STATE_BLOCKS, n, k, 0) + _layout(_OUT_BLOCKS, n, k, 0))
        driver = rates._driver
        inertia = rates.system.base.body_inertia
        x_cm, y_cm = rates._com
        header = [n, k, rates._inverse_wheel, rates._damping, rates._gain, rates._resistance,
                  rates._back_emf, driver.mid_factor, driver.half_band, float(driver.modal),
                  driver.supply / driver.resistance, driver.back_emf / driver.resistance,
                  rates._mass, x_cm, y_cm, rates._sigma, period, self.max_substep,
                  self.min_substep, rates.system.base.wheel_inertia]
        blocks = (rates._inverse_body, inertia, rates._scaled_slip_map, rates._accelerations,
                  rates._scaled_accelerations, rates._coefficients,
                  rates._dissipation_weights, rates._load_map, rates._first, rates._second,
                  rates._static_force_map, rates._loads_map, rates._transfer_twice,
                  np.array(rates._coulomb_torques, dtype=float).reshape(-1),
                  np.array(rates._coulomb_speeds, dtype=float),
                  1.0 / (scales * math.sqrt(size)), np.vstack((twist_map, projector)))
        constants = np.concatenate([np.array(header, dtype=float),
                                    np.array(spans, dtype=float).reshape(-1)]
                                   + [np.ascontiguousarray(block, dtype=float).reshape(-1)
                                      for block in blocks])
        for (start, stop), block in zip(spans, blocks):
            if stop - start != np.size(block):
                raise AssertionError(f'constants block of {np.size(block)}, {stop - start} '
                                     'expected')
        self._constants = constants
        self._spans = {name: slice(*span) for name, span in zip(_BLOCK_NAMES, spans)}
        self._state = np.zeros(spans[_PIVOTS][1])
        self._state[self._spans['state.scalars']][_DRIFT] = JACOBIAN_DRIFT
        self._state[self._spans['state.scalars']][_SUBSTEP] = self.max_substep
        self._scalars = self._state[self._spans['state.scalars']]
        self._z = self._state[self._spans['state.z']]
        #: What the last step wrote (views of it: :meth:`outputs`).
        self.out = np.zeros(spans[_OUT_SCALARS][1])
        self._command = np.zeros(n)
        self._input = np.zeros(size)
        self._scratch = np.zeros(10 * n + 6)

    # -- the integrator's state ----------------------------------------------------------

    def set_velocity(self, velocity: np.ndarray) -> None:
        """Take the velocity states z = [omega_w; v_r] the next step starts from."""
        self._z[:] = velocity

    def reset(self) -> None:
        """Forget the proposed sub-step (the state was set anew)."""
        self._scalars[_SUBSTEP] = self.max_substep

    @property
    def substep(self) -> float:
        """Return the sub-step [s] the controller proposes for the next step."""
        return float(self._scalars[_SUBSTEP])

    #: Sub-steps accepted, rejected, and accepted at the shortest length although the error
    #: test failed; Jacobians computed (not reused): all since the integrator was built.
    accepted = property(lambda self: int(self._scalars[_ACCEPTED]))
    rejected = property(lambda self: int(self._scalars[_REJECTED]))
    forced = property(lambda self: int(self._scalars[_FORCED]))
    jacobians = property(lambda self: int(self._scalars[_JACOBIANS]))

    @property
    def jacobian_drift(self) -> float:
        """Return the reuse threshold (:data:`JACOBIAN_DRIFT`; 0 computes every one anew)."""
        return float(self._scalars[_DRIFT])

    @jacobian_drift.setter
    def jacobian_drift(self, value: float) -> None:
        self._scalars[_DRIFT] = value

    def span(self, name: str) -> slice:
        """Return the slice of the output block ``name`` (``'velocity'``, ``'slip'``, ...)."""
        return self._spans['out.' + name]

    # -- stepping --------------------------------------------------------------------------

    def step(self, command) -> np.ndarray:
        """
        Integrate one plant step under ``command`` [A] (n floats); return :attr:`out`.

        Raises
        ------
        ContactError
            If the contact would tip the robot over at a state the step must pass.
        ArithmeticError
            If ``I - gamma h J`` is singular.

        """
        self._command[:] = command
        status = _step(self._constants, self._state, self._command, self.out)
        if status != OK:
            self._raise(status)
        return self.out

    def _raise(self, status: int) -> None:
        if status == TIPPING:
            raise tipping_error(float(self.out[self._spans['out.scalars']][12]), self._mu)
        raise ArithmeticError('ROS2: I - gamma h J is singular')

    def contact(self, z: np.ndarray) -> Tuple[np.ndarray, np.ndarray, int]:
        """Return (slip s [m/s], loads N [N], lifted wheels) at z, arrays read-only (n,)."""
        self._input[:] = z
        out = np.zeros_like(self.out)
        if _floor_at(self._constants, self._input, self._scratch, out) != OK:
            raise tipping_error(float(out[self._spans['out.scalars']][12]), self._mu)
        slip, loads = out[self._spans['out.slip']], out[self._spans['out.loads']]
        slip.setflags(write=False)
        loads.setflags(write=False)
        return slip, loads, int(out[self._spans['out.scalars']][8])

    def evaluate(self, z: np.ndarray, command: np.ndarray) -> Evaluation:
        """Return the rates at z under ``command`` with their Jacobian (no reuse)."""
        n, size = self.count, self.size
        self._input[:] = z
        self._command[:] = command
        rate, quadrature, code = np.zeros(size), np.zeros(3 + n), np.zeros(n)
        watched = np.zeros(self._spans['state.jacobian_at'].stop
                           - self._spans['state.jacobian_at'].start)
        jacobian = np.zeros((size, size))
        determinant = _evaluation(self._constants, self._input, self._command, rate,
                                  quadrature, code, watched, jacobian.reshape(-1))
        if not determinant > TIPPING_DETERMINANT:
            raise tipping_error(determinant, self._mu)
        modal = bool(self._constants[_MODAL])
        mode = (tuple(int(value) for value in code),) if modal else ()
        return Evaluation(rate, quadrature.tolist(), code != 0.0, mode, jacobian)
