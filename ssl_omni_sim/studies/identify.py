"""
The robot's parameters from its own wheel recordings: equation-error least squares.

The model is eq. (21) with the velocity-product term of MODEL_NOTES E3 and dry friction::

    H_j(theta) omega_w' + P^T c(P omega_w) + B_eq omega_w + T_c tanh(omega_w / c_s) = k_j j

with ``P = r M⁺`` (so ``v_r = P omega_w``), ``H_j = P^T D P + J_eq I``. It is linear in
``theta = [m, m x_cm, m y_cm, I_o, J_eq, B_eq, T_c]`` (``I_o = I_cm + m (x_cm² + y_cm²)``,
the inertia about the reference point): ``D = m E_m + m x_cm E_x + m y_cm E_y + I_o E_I``
and ``c = m c_m + m x_cm c_x + m y_cm c_y``. Integrated over each sampling interval, the
equation needs no derivative of the noisy speeds: ``H_j (omega_{k+1} - omega_k)`` plus the
integrals of the friction and velocity-product terms equals ``k_j T j_{k+1}`` (the recorded
current is the mean over the interval). The integrals are trapezoids with the end
correction ``T²/12 (f'_k - f'_{k+1})`` (error O(T⁵)), the rates at the ends from the model
with the previous estimate, so the noise-free equation is exact to the quadrature. Summing
the intervals of a window (:data:`DEFAULT_WINDOW`) is the filter: the speed differences
telescope, so the noise enters only at the window's two ends. The intervals in which a
wheel speed crosses the band ``|omega| < BAND_FACTOR c_s`` of the regularised friction are
left out of that wheel's equations (the tanh is not smooth enough there to integrate from
samples). With ground truth in the recording, the intervals where a wheel slides are left
out (the equation assumes no slip) and ``floor.mu`` is fitted on them
(:mod:`~ssl_omni_sim.studies.identify_floor`). Full derivation, the choice of method and what
is not separable: docs/identification.md.

k_j = N eta K comes from the configuration: currents and speeds alone cannot tell k_j from
the scale of every other parameter (the equation divided by any number holds as well).
"""

from dataclasses import dataclass, field, replace
import math
from typing import Dict, List, Optional, Tuple

import numpy as np
from ssl_omni_control.model.dynamics import coulomb_torque, OmniModel
from ssl_omni_control.model.schema import OmniParams
from ssl_omni_sim.plant.omni_plant import OmniPlant
from ssl_omni_sim.studies.identify_floor import (EXCLUDE_FACTOR, fit_floor, FloorFit,
                                                 slipping_samples)
from ssl_omni_sim.studies.recordings import WheelRecording

#: The equations ``identify`` can fit (``model``): with the velocity product of E3, without
#: it (the report's eq. 21 as the ``seed`` plant has it), or whichever fits better.
MODELS = ('auto', 'e3', 'eq21')
#: The linear parameters theta, in order, with their units.
LINEAR_PARAMETERS: Tuple[Tuple[str, str], ...] = (
    ('m', 'kg'), ('m_x_cm', 'kg*m'), ('m_y_cm', 'kg*m'), ('I_o', 'kg*m^2'),
    ('J_eq', 'kg*m^2'), ('B_eq', 'N*m*s/rad'), ('T_c', 'N*m'))
#: Length of the windows the interval equations are summed over [s] (the filter).
DEFAULT_WINDOW = 0.1
#: Intervals where |omega_i| < BAND_FACTOR * plant.coulomb_speed are left out for wheel i.
BAND_FACTOR = 10.0
#: A parameter is identifiable when its relative standard error is at most this (the 95 %
#: interval within about +-50 % of the estimate).
MAX_RELATIVE_STD_ERROR = 0.25
#: Singular values of the scaled regressor below this fraction of the largest: rank-deficient.
RANK_TOLERANCE = 1e-9
#: Indices of theta that must be > 0 (m, I_o, J_eq).
POSITIVE = (0, 3, 4)
#: The instruments of the instrumental-variable fit: the regressor this many windows back.
INSTRUMENT_LAG = 2
#: Below this Hausman p-value the speeds' noise biases least squares: the
#: instrumental-variable fit is used instead.
HAUSMAN_LEVEL = 0.01
#: Lags of the Newey-West covariance (adjacent windows share an end sample).
COVARIANCE_LAGS = 2
#: Passes of the end correction (each uses the previous estimate's rates).
PASSES = 3
#: Fraction of the recording fitted; the rest validates the model.
FIT_FRACTION = 0.7
Z95 = 1.959963984540054

# D = sum_p theta_p E_p for the first four parameters (m, m x_cm, m y_cm, I_o).
_D_BASIS = np.array([
    [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 0.0]],
    [[0.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]],
    [[0.0, 0.0, -1.0], [0.0, 0.0, 0.0], [-1.0, 0.0, 0.0]],
    [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 1.0]],
])


class IdentificationError(ValueError):
    """The data cannot give an estimate (too few valid equations); one line."""


@dataclass(frozen=True)
class Geometry:
    """What the identification takes from the configuration as known (not estimated)."""

    #: r M⁺, shape (3, n): v_r = P omega_w.
    twist_map: np.ndarray
    #: k_j = N eta K [N*m/A].
    current_gain: float
    #: plant.coulomb_speed [rad/s], the regularisation of the dry friction.
    coulomb_speed: float
    #: Whether the equation has the velocity-product term of MODEL_NOTES E3 (a real robot,
    #: ``rigid_body`` and ``traction``); without it, the report's eq. (21) as it stands
    #: (the ``seed`` plant).
    velocity_product: bool = True

    @classmethod
    def of(cls, params: OmniParams, velocity_product: bool = True) -> 'Geometry':
        """Return the known part of ``params``."""
        model = OmniModel(params)
        return cls(model.wheel_radius * np.array(model.M_pinv), model.k_j,
                   params.plant.coulomb_speed, velocity_product)


def velocity_product_basis(twist: np.ndarray) -> np.ndarray:
    """
    Return ``[c_m, c_x, c_y]`` of ``c(v_r) = m c_m + m x_cm c_x + m y_cm c_y`` (E3).

    ``twist`` (k, 3) of ``[v, v_n, w]``; returns (3, k, 3): ``c_m = [-w v_n, w v, 0]``,
    ``c_x = [-w², 0, w v]``, ``c_y = [0, -w², w v_n]``.
    """
    v, v_n, w = twist[:, 0], twist[:, 1], twist[:, 2]
    zero = np.zeros_like(v)
    return np.array([np.stack([-w * v_n, w * v, zero], axis=1),
                     np.stack([-w * w, zero, w * v], axis=1),
                     np.stack([zero, -w * w, w * v_n], axis=1)])


def velocity_product_rate(twist: np.ndarray, rate: np.ndarray) -> np.ndarray:
    """Return the time derivative of :func:`velocity_product_basis` along ``rate`` (k, 3)."""
    v, v_n, w = twist[:, 0], twist[:, 1], twist[:, 2]
    a, a_n, b = rate[:, 0], rate[:, 1], rate[:, 2]
    zero = np.zeros_like(v)
    return np.array([np.stack([-(b * v_n + w * a_n), b * v + w * a, zero], axis=1),
                     np.stack([-2.0 * w * b, zero, b * v + w * a], axis=1),
                     np.stack([zero, -2.0 * w * b, b * v_n + w * a_n], axis=1)])


def wheel_rates(geometry: Geometry, theta: np.ndarray, speeds: np.ndarray,
                currents: np.ndarray) -> np.ndarray:
    """
    Return omega_w' [rad/s²] of the model ``theta`` at ``speeds`` under ``currents`` (k, n).

    ``H_j omega_w' = k_j j - P^T c(P omega_w) - B_eq omega_w - T_c tanh(omega_w / c_s)``.
    """
    P = geometry.twist_map
    body = np.tensordot(theta[:4], _D_BASIS, axes=1)
    inertia = P.T @ body @ P + theta[4] * np.eye(P.shape[1])
    twist = speeds @ P.T
    product = (np.tensordot(theta[:3], velocity_product_basis(twist), axes=1) @ P
               if geometry.velocity_product else 0.0)
    torque = (geometry.current_gain * currents - product - theta[5] * speeds
              - theta[6] * np.tanh(speeds / geometry.coulomb_speed))
    return np.linalg.solve(inertia, torque.T).T


def interval_equations(geometry: Geometry, speeds: np.ndarray, currents: np.ndarray,
                       period: float, theta: Optional[np.ndarray] = None
                       ) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Return the regressor (K, n, 7), the torque impulses (K, n) and validity (K, n).

    One equation per wheel and interval [t_k, t_{k+1}] of one gap-free segment: the sum over
    the columns of ``regressor * theta`` equals ``k_j T j_{k+1}`` [N*m*s]. With ``theta``
    (a previous estimate) the integrals get the end correction; without it, plain
    trapezoids. ``valid`` is False where wheel i is within the friction band.
    """
    P = geometry.twist_map
    count = speeds.shape[1]
    twist = speeds @ P.T                                    # (K+1, 3)
    friction = np.tanh(speeds / geometry.coulomb_speed)     # (K+1, n)
    product = velocity_product_basis(twist)                 # (3, K+1, 3)
    half = 0.5 * period

    def trapezoid(values):
        return half * (values[:-1] + values[1:])

    product_integral = trapezoid(product.transpose(1, 0, 2))     # (K, 3, 3)
    if not geometry.velocity_product:
        product_integral[:] = 0.0
    speed_integral = trapezoid(speeds)
    friction_integral = trapezoid(friction)
    if theta is not None:
        drive = currents[1:]
        start = wheel_rates(geometry, theta, speeds[:-1], drive)     # rates at t_k+
        end = wheel_rates(geometry, theta, speeds[1:], drive)        # rates at t_{k+1}-
        scale = period * period / 12.0
        if geometry.velocity_product:
            product_integral += scale * (
                velocity_product_rate(twist[:-1], start @ P.T)
                - velocity_product_rate(twist[1:], end @ P.T)).transpose(1, 0, 2)
        speed_integral += scale * (start - end)
        slope = (1.0 - friction * friction) / geometry.coulomb_speed
        friction_integral += scale * (slope[:-1] * start - slope[1:] * end)
    twist_change = np.diff(twist, axis=0)                         # (K, 3)
    body = np.einsum('pab,kb->kpa', _D_BASIS, twist_change)     # (K, 4, 3)
    body[:, :3] += product_integral
    regressor = np.empty((len(twist_change), count, len(LINEAR_PARAMETERS)))
    regressor[:, :, :4] = np.einsum('kpa,ai->kip', body, P)
    regressor[:, :, 4] = np.diff(speeds, axis=0)
    regressor[:, :, 5] = speed_integral
    regressor[:, :, 6] = friction_integral
    impulse = geometry.current_gain * period * currents[1:]
    band = BAND_FACTOR * geometry.coulomb_speed
    valid = ((np.abs(speeds[:-1]) >= band) & (np.abs(speeds[1:]) >= band)
             & (np.sign(speeds[:-1]) == np.sign(speeds[1:])))
    return regressor, impulse, valid


@dataclass(frozen=True)
class WindowEquations:
    """The window equations of a recording: rows (window, wheel) that are valid."""

    regressor: np.ndarray      # (N, 7)
    impulse: np.ndarray        # (N,)
    window: np.ndarray         # (N,) index of the window each row belongs to
    wheel: np.ndarray          # (N,)
    windows: int


def window_equations(geometry: Geometry, recording: WheelRecording, window: float,
                     theta: Optional[np.ndarray] = None,
                     excluded: Optional[np.ndarray] = None) -> WindowEquations:
    """
    Return the valid window equations of every segment of ``recording``.

    ``excluded`` (k,) bool: samples where the wheels slip (ground truth); an interval with
    an excluded end gives no equation for any wheel, so its windows drop out.
    """
    length = max(1, int(round(window / recording.period)))
    rows, impulses, windows, wheels = [], [], [], []
    offset = 0
    for start, stop in recording.segments:
        regressor, impulse, valid = interval_equations(
            geometry, recording.speeds[start:stop], recording.currents[start:stop],
            recording.period, theta)
        if excluded is not None:
            sliding = excluded[start:stop]
            valid = valid & ~(sliding[:-1] | sliding[1:])[:, np.newaxis]
        full = (len(impulse) // length) * length
        if full == 0:
            continue
        count = full // length
        shape = (count, length) + regressor.shape[1:]
        summed = regressor[:full].reshape(shape).sum(axis=1)              # (w, n, 7)
        target = impulse[:full].reshape((count, length, -1)).sum(axis=1)  # (w, n)
        good = valid[:full].reshape((count, length, -1)).all(axis=1)      # (w, n)
        index, wheel = np.nonzero(good)
        rows.append(summed[index, wheel])
        impulses.append(target[index, wheel])
        windows.append(index + offset)
        wheels.append(wheel)
        offset += count
    if not rows:
        raise IdentificationError(f'{recording.name}: no window of {length} samples without '
                                  'a gap')
    return WindowEquations(np.concatenate(rows), np.concatenate(impulses),
                           np.concatenate(windows), np.concatenate(wheels), offset)


def newey_west(scores: np.ndarray, lags: int) -> np.ndarray:
    """Return the Newey-West long-run covariance of the score rows (t, p), Bartlett weights."""
    result = scores.T @ scores
    for lag in range(1, lags + 1):
        weight = 1.0 - lag / (lags + 1.0)
        cross = scores[lag:].T @ scores[:-lag]
        result += weight * (cross + cross.T)
    return result


@dataclass(frozen=True)
class LinearFit:
    """The least-squares solution in theta, its covariance and what the data determine."""

    theta: np.ndarray
    covariance: np.ndarray
    free: np.ndarray                  # bool (7,): estimated (True) or held at the prior
    singular_values: np.ndarray       # of the scaled regressor of the free columns
    residual: np.ndarray
    equations: WindowEquations


def instrument_pairs(equations: WindowEquations, lag: int = INSTRUMENT_LAG
                     ) -> Tuple[np.ndarray, np.ndarray]:
    """
    Return (rows, instruments): each row paired with the same wheel's row ``lag`` windows back.

    The windows share no sample with the one ``lag`` >= 2 back, so the noise in that
    window's regressor is independent of the row's equation error, while the excitation
    (below a few hertz) keeps the two correlated.
    """
    lookup = np.full((equations.windows, int(equations.wheel.max()) + 1), -1)
    lookup[equations.window, equations.wheel] = np.arange(len(equations.window))
    back = equations.window - lag
    candidates = np.where(back >= 0, lookup[np.maximum(back, 0), equations.wheel], -1)
    rows = np.flatnonzero(candidates >= 0)
    return rows, candidates[rows]


def solve(equations: WindowEquations, prior: np.ndarray, scale: np.ndarray,
          free: np.ndarray, *, instrumental: bool = False) -> LinearFit:
    """
    Least squares for the ``free`` parameters with the others held at ``prior``.

    Columns are scaled by ``scale`` (a typical value of each parameter) so that the
    singular values compare torque contributions; the covariance is Newey-West over the
    windows (the rows of one window summed: the wheels' errors are correlated). With
    ``instrumental``, the instrumental-variable estimate ``(Z^T X)^-1 Z^T y`` with the
    regressor two windows back as Z (:func:`instrument_pairs`), which the noise of the
    speeds does not bias; its covariance is the same sandwich with Z.
    """
    regressor, impulse = equations.regressor, equations.impulse
    target = impulse - regressor[:, ~free] @ prior[~free]
    scaled = regressor[:, free] * scale[free]
    singular = np.linalg.svd(scaled, compute_uv=False)
    if instrumental:
        rows, instruments = instrument_pairs(equations)
        explained, instrument = scaled[rows], scaled[instruments]
    else:
        rows = np.arange(len(target))
        explained = instrument = scaled
    normal = instrument.T @ explained
    solution = np.linalg.lstsq(normal, instrument.T @ target[rows], rcond=None)[0]
    theta = prior.copy()
    theta[free] = solution * scale[free]
    residual = target[rows] - explained @ solution
    scores = np.zeros((equations.windows, int(free.sum())))
    np.add.at(scores, equations.window[rows], instrument * residual[:, np.newaxis])
    count, columns = explained.shape
    inverse = np.linalg.pinv(normal)
    long_run = newey_west(scores, COVARIANCE_LAGS) * count / max(count - columns, 1)
    covariance = np.zeros((len(prior), len(prior)))
    inner = inverse @ long_run @ inverse.T
    covariance[np.ix_(free, free)] = inner * np.outer(scale[free], scale[free])
    full_residual = impulse - regressor @ theta
    return LinearFit(theta, covariance, free.copy(), singular, full_residual, equations)


def hausman_test(ordinary: LinearFit, instrumental: LinearFit) -> float:
    """
    Return the p-value of the Hausman test that least squares is unbiased.

    Both fits on the same equations and free set; the statistic is ``d^T V^+ d`` with
    ``d`` the difference of the estimates and ``V`` the difference of their covariances
    (its positive eigenvalues), chi-square with that many degrees of freedom. A small
    p-value means the noise of the speeds biases least squares (errors in variables).
    """
    from scipy.stats import chi2
    free = ordinary.free
    difference = (instrumental.theta - ordinary.theta)[free]
    spread = (instrumental.covariance - ordinary.covariance)[np.ix_(free, free)]
    norm = np.sqrt(np.maximum(np.diag(instrumental.covariance)[free], 1e-300))
    values, vectors = np.linalg.eigh(spread / np.outer(norm, norm))
    keep = values > 1e-9 * max(values.max(), 1e-300)
    if not keep.any():
        return 1.0
    projected = vectors[:, keep].T @ (difference / norm)
    statistic = float(np.sum(projected ** 2 / values[keep]))
    return float(chi2.sf(statistic, int(keep.sum())))


@dataclass(frozen=True)
class Estimate:
    """One parameter as the report and the params file give it."""

    name: str
    unit: str
    estimate: float
    std_error: float
    prior: float
    identifiable: bool
    reason: str = ''

    @property
    def ci95(self) -> Tuple[float, float]:
        """Return the 95 % confidence interval (normal approximation)."""
        return (self.estimate - Z95 * self.std_error, self.estimate + Z95 * self.std_error)

    def relative_std_error(self, reference: float) -> float:
        """Return the standard error over ``reference`` (inf for a zero reference)."""
        return self.std_error / reference if reference > 0.0 else math.inf


@dataclass(frozen=True)
class Identification:
    """Everything ``ssl_omni identify`` reports."""

    recording: str
    parameters: Dict[str, Estimate]          # by params-file name
    derived: Dict[str, Estimate]             # J_eq, B_eq, T_c, the combined quantities
    relative_errors: Dict[str, float]
    theta: np.ndarray
    covariance: np.ndarray
    free: np.ndarray
    condition: float
    fit: Dict[str, object]
    validation: Dict[str, object]
    params: OmniParams                       # the config with the identified values
    simulation_params: OmniParams            # the identified model as a plant
    notes: Tuple[str, ...] = ()
    held_out: Optional[Tuple[np.ndarray, np.ndarray, np.ndarray]] = field(default=None,
                                                                          repr=False)
    #: The fit of floor.mu (:mod:`~ssl_omni_sim.studies.identify_floor`).
    floor: Optional[FloorFit] = None


def _prior(params: OmniParams) -> Tuple[np.ndarray, np.ndarray]:
    """Return theta of the configuration and the typical magnitudes that scale it."""
    model = OmniModel(params)
    robot, motor = params.robot, params.motor
    x_cm, y_cm = robot.com_offset
    m = robot.mass
    distance = float(np.mean(robot.wheel_distances))
    dry = coulomb_torque(params.motor, params.wheel)
    prior = np.array([m, m * x_cm, m * y_cm, robot.inertia + m * (x_cm ** 2 + y_cm ** 2),
                      model.J_eq, model.B_eq, dry])
    scale = np.array([m, 0.1 * m * distance, 0.1 * m * distance, prior[3], model.J_eq,
                      max(model.B_eq, 1e-6), max(dry, 0.01 * model.k_j * motor.max_current)])
    return prior, scale


def fit_linear(geometry: Geometry, recording: WheelRecording, prior: np.ndarray,
               scale: np.ndarray, *, window: float = DEFAULT_WINDOW,
               instrumental: bool = False, excluded: Optional[np.ndarray] = None
               ) -> Tuple[LinearFit, LinearFit]:
    """
    Fit theta, holding at the prior what the data do not determine; see the module.

    ``excluded``: samples left out where the wheels slip (:func:`window_equations`).

    Returns the final fit and the first, with every parameter free (what the data say of
    the held ones).

    A parameter is held when the scaled regressor is rank-deficient in its direction, an
    inertia (:data:`POSITIVE`) comes out <= 0, or its relative standard error (against
    ``scale`` for the CM offset) exceeds :data:`MAX_RELATIVE_STD_ERROR`; the worst one
    first, then fitted again. The others are then estimated with it at the config's value:
    they are right only as far as that value is.
    """
    free = np.ones(len(prior), dtype=bool)
    theta = None
    first = None
    for _ in range(len(prior)):
        fit = None
        for _ in range(PASSES):
            equations = window_equations(geometry, recording, window, theta, excluded)
            if len(equations.impulse) < 4 * int(free.sum()):
                slipping = ('' if excluded is None or not excluded.any() else
                            f', {int(excluded.sum())} samples left out where the wheels slip')
                raise IdentificationError(
                    f'{recording.name}: {len(equations.impulse)} usable window equations '
                    f'(wheel speeds outside +-{BAND_FACTOR * geometry.coulomb_speed:g} rad/s'
                    f'{slipping}); the recording needs more motion')
            fit = solve(equations, prior, scale, free, instrumental=instrumental)
            theta = fit.theta if fit.theta[4] > 0.0 else None
        first = first or fit
        worst = _least_determined(fit, scale)
        if worst is None or free.sum() == 1:
            return fit, first
        free[worst] = False
        theta = None
    return fit, first


def _least_determined(fit: LinearFit, scale: np.ndarray) -> Optional[int]:
    """Return the free parameter the data determine least, if it is not identifiable."""
    indices = np.flatnonzero(fit.free)
    singular = fit.singular_values
    if singular.size and singular[-1] < RANK_TOLERANCE * singular[0]:
        scaled = fit.equations.regressor[:, fit.free] * scale[fit.free]
        _, _, vt = np.linalg.svd(scaled, full_matrices=False)
        return int(indices[int(np.argmax(np.abs(vt[-1])))])
    std = np.sqrt(np.maximum(np.diag(fit.covariance), 0.0))
    reference = np.abs(fit.theta)
    reference[1:3] = scale[1:3] * 10.0              # m x_cm, m y_cm: against m * l
    relative = std / np.maximum(reference, 1e-300)
    relative[~fit.free] = 0.0
    # m, I_o and J_eq are inertias: an estimate <= 0 is noise, whatever its interval.
    impossible = np.zeros(len(relative), dtype=bool)
    impossible[list(POSITIVE)] = fit.theta[list(POSITIVE)] <= 0.0
    if np.any(impossible & fit.free):
        relative[~impossible] = 0.0
        return int(np.argmax(np.where(impossible & fit.free, relative + 1.0, 0.0)))
    worst = int(np.argmax(relative))
    return worst if relative[worst] > MAX_RELATIVE_STD_ERROR else None


def _derived(theta: np.ndarray, covariance: np.ndarray, params: OmniParams):
    """Return the params-file values of theta, their covariance and the motor parts."""
    m, mx, my, inertia_o, j_eq, b_eq, dry = theta
    motor = params.motor
    gear = motor.gear_ratio
    motor_inertia = gear ** 2 * motor.gear_efficiency * motor.rotor_inertia
    motor_damping = gear ** 2 * motor.gear_efficiency * motor.viscous_friction
    motor_dry = gear * motor.gear_efficiency * motor.coulomb_friction
    values = np.array([m, inertia_o - (mx * mx + my * my) / m, mx / m, my / m,
                       j_eq - motor_inertia, b_eq - motor_damping, dry - motor_dry])
    jacobian = np.zeros((7, 7))
    jacobian[0, 0] = 1.0
    jacobian[1, :4] = [(mx * mx + my * my) / m ** 2, -2.0 * mx / m, -2.0 * my / m, 1.0]
    jacobian[2, :2] = [-mx / m ** 2, 1.0 / m]
    jacobian[3, [0, 2]] = [-my / m ** 2, 1.0 / m]
    jacobian[4, 4] = jacobian[5, 5] = jacobian[6, 6] = 1.0
    return values, jacobian @ covariance @ jacobian.T, (motor_inertia, motor_damping, motor_dry)


#: The params-file names of the derived values, their units and which theta they need.
PARAMETER_FILE_NAMES: Tuple[Tuple[str, str, Tuple[int, ...]], ...] = (
    ('robot.mass', 'kg', (0,)),
    ('robot.inertia', 'kg*m^2', (0, 1, 2, 3)),
    ('robot.com_offset[0]', 'm', (0, 1)),
    ('robot.com_offset[1]', 'm', (0, 2)),
    ('wheel.inertia', 'kg*m^2', (4,)),
    ('wheel.viscous_friction', 'N*m*s/rad', (5,)),
    ('wheel.coulomb_friction', 'N*m', (6,)),
)


def _config_values(params: OmniParams) -> np.ndarray:
    robot, wheel = params.robot, params.wheel
    return np.array([robot.mass, robot.inertia, robot.com_offset[0], robot.com_offset[1],
                     wheel.inertia, wheel.viscous_friction, wheel.coulomb_friction])


def identified_params(params: OmniParams, values: np.ndarray, usable: np.ndarray
                      ) -> Tuple[OmniParams, List[str]]:
    """
    Return ``params`` with the usable identified values in place, and notes.

    A wheel value below the motor's part of its equivalent (e.g. J_eq < N² eta J_m) cannot
    be written as a wheel value >= 0: the motor's part is then set to 0 and the wheel value
    holds the whole equivalent, with a note.
    """
    robot, motor, wheel = params.robot, params.motor, params.wheel
    config = _config_values(params)
    chosen = np.where(usable, values, config)
    notes = []
    motor_changes = {}
    wheel_values = list(chosen[4:])
    pairs = (('rotor_inertia', 'inertia', 0, motor.gear_ratio ** 2 * motor.gear_efficiency),
             ('viscous_friction', 'viscous_friction', 1,
              motor.gear_ratio ** 2 * motor.gear_efficiency),
             ('coulomb_friction', 'coulomb_friction', 2,
              motor.gear_ratio * motor.gear_efficiency))
    for motor_name, wheel_name, index, factor in pairs:
        if wheel_values[index] < 0.0:
            total = wheel_values[index] + factor * getattr(motor, motor_name)
            notes.append(f'wheel.{wheel_name} would be {wheel_values[index]:.4g} < 0 (the '
                         f'identified equivalent {total:.4g} is below the motor part of the '
                         f'config): motor.{motor_name} set to 0, wheel.{wheel_name} = '
                         f'{max(total, 0.0):.4g}')
            motor_changes[motor_name] = 0.0
            wheel_values[index] = max(total, 0.0)
    new_robot = replace(robot, mass=float(chosen[0]), inertia=float(chosen[1]),
                        com_offset=(float(chosen[2]), float(chosen[3])))
    new_wheel = replace(wheel, inertia=float(wheel_values[0]),
                        viscous_friction=float(wheel_values[1]),
                        coulomb_friction=float(wheel_values[2]))
    return params.replace(robot=new_robot, motor=replace(motor, **motor_changes),
                          wheel=new_wheel), notes


def simulation_params(params: OmniParams, theta: np.ndarray, period: float,
                      velocity_product: bool = True) -> OmniParams:
    """
    Return a plant configuration of the model ``theta``: rigid_body, ideal current driver.

    ``rigid_body`` has the velocity product (E3); without it (``velocity_product`` False),
    ``seed``, the report's eq. (21).

    The equivalents go whole into the wheel (``J_w = J_eq``, ``J_m = 0``, likewise B and T_c)
    so that any estimate > 0 is a valid plant.
    """
    m, mx, my, inertia_o, j_eq, b_eq, dry = theta
    robot = replace(params.robot, mass=float(m),
                    inertia=float(inertia_o - (mx * mx + my * my) / m),
                    com_offset=(float(mx / m), float(my / m)))
    motor = replace(params.motor, rotor_inertia=0.0, viscous_friction=0.0,
                    coulomb_friction=0.0)
    wheel = replace(params.wheel, inertia=float(j_eq), viscous_friction=float(max(b_eq, 0.0)),
                    coulomb_friction=float(max(dry, 0.0)))
    rate = 1.0 / period
    plant = replace(params.plant, model='rigid_body' if velocity_product else 'seed',
                    driver='ideal_current',
                    encoder_noise_std=0.0, rate_hz=rate,
                    odom_rate_hz=min(params.plant.odom_rate_hz, rate),
                    command_timeout=max(params.plant.command_timeout, 10.0 * period))
    return params.replace(robot=robot, motor=motor, wheel=wheel, plant=plant)


def simulate_speeds(plant_params: OmniParams, recording: WheelRecording) -> np.ndarray:
    """
    Return the wheel speeds the model predicts with the recorded currents, (k, n) [rad/s].

    Each gap-free segment starts from its first measured speeds; then the plant runs open
    loop on the recorded currents (the one of sample k+1 over interval k).
    """
    plant = OmniPlant(plant_params)
    predicted = np.array(recording.speeds, dtype=float)
    for start, stop in recording.segments:
        plant.reset(wheel_speeds=recording.speeds[start])
        for index in range(start + 1, stop):
            plant.command(recording.currents[index])
            predicted[index] = plant.step().wheel_speeds
            if not np.all(np.abs(predicted[index]) < 1e6):
                predicted[index:stop] = np.nan
                break
    return predicted


def _fraction_explained(measured: np.ndarray, error: np.ndarray) -> float:
    spread = float(np.sum((measured - measured.mean(axis=0)) ** 2))
    return 1.0 - float(np.sum(error ** 2)) / spread if spread > 0.0 else math.nan


#: How ``identify`` chooses between least squares and instrumental variables.
ESTIMATORS = ('auto', 'least-squares', 'instrumental')


def identify(params: OmniParams, recording: WheelRecording, *,
             window: float = DEFAULT_WINDOW, fit_fraction: float = FIT_FRACTION,
             validate: bool = True, estimator: str = 'auto',
             model: str = 'auto') -> Identification:
    """
    Identify the robot of ``recording`` starting from the configuration ``params``.

    The first ``fit_fraction`` of the samples are fitted (:func:`fit_linear`), the rest
    simulated with the recorded currents (:func:`simulate_speeds`) and compared.
    ``estimator`` 'auto' fits least squares and switches to instrumental variables when the
    Hausman test finds it biased (p < :data:`HAUSMAN_LEVEL`); 'least-squares' and
    'instrumental' force one (the second is unbiased under speed noise, with wider
    intervals). ``model`` 'e3' fits eq. (21) with the velocity product of MODEL_NOTES E3 (the
    physics of a real robot), 'eq21' the report's eq. (21) without it (the ``seed`` plant);
    'auto' fits both on the same equations and keeps the one with the smaller residual (the
    same parameters either way, so the residuals compare directly).

    Raises
    ------
    IdentificationError
        If the recording does not match the configuration or gives too few equations.

    """
    if recording.wheel_count != params.robot.wheel_count:
        raise IdentificationError(f'{recording.name}: {recording.wheel_count} wheels recorded, '
                                  f'the config has {params.robot.wheel_count}')
    if model not in MODELS:
        raise ValueError(f'model must be one of {", ".join(MODELS)}, got {model!r}')
    prior, scale = _prior(params)
    fitted, held_out = recording.split(fit_fraction) if validate else (recording, None)
    if not fitted.segments:
        raise IdentificationError(f'{recording.name}: no gap-free part to fit')
    # Eq. (21) holds only without slip: where the ground truth shows it, those samples out.
    excluded = slipping_samples(params, fitted)
    candidates = {}
    for name, product in (('e3', True), ('eq21', False)):
        if model in ('auto', name):
            geometry = Geometry.of(params, velocity_product=product)
            fits = fit_linear(geometry, fitted, prior, scale, window=window,
                              excluded=excluded)
            candidates[name] = (geometry, *fits)
    residuals = {name: float(np.sum(fit.residual ** 2))
                 for name, (_, fit, _) in candidates.items()}
    chosen = min(residuals, key=residuals.get)
    geometry, fit, first = candidates[chosen]
    # Does the noise of the speeds bias least squares? Instrumental variables on the same
    # equations tell (Hausman); if it does, the instrumental-variable fit is the estimate.
    final = window_equations(geometry, fitted, window, fit.theta, excluded)
    p_value = hausman_test(solve(final, prior, scale, fit.free),
                           solve(final, prior, scale, fit.free, instrumental=True))
    if estimator not in ESTIMATORS:
        raise ValueError(f'estimator must be one of {", ".join(ESTIMATORS)}, got {estimator!r}')
    instrumental = (estimator == 'instrumental'
                    or (estimator == 'auto' and p_value < HAUSMAN_LEVEL))
    estimator = 'least squares'
    if instrumental:
        fit, first = fit_linear(geometry, fitted, prior, scale, window=window,
                                instrumental=True, excluded=excluded)
        estimator = 'instrumental variables'
    theta, covariance = fit.theta, fit.covariance
    values, value_covariance, _ = _derived(theta, covariance, params)
    std = np.sqrt(np.maximum(np.diag(value_covariance), 0.0))
    # A held value is reported as the data give it with every parameter free.
    free_values, free_covariance, _ = _derived(first.theta, first.covariance, params)
    free_std = np.sqrt(np.maximum(np.diag(free_covariance), 0.0))
    distance = float(np.mean(params.robot.wheel_distances))
    config = _config_values(params)
    parameters, relative = {}, {}
    usable = np.zeros(len(values), dtype=bool)
    for index, (name, unit, needs) in enumerate(PARAMETER_FILE_NAMES):
        free = bool(fit.free[list(needs)].all())
        if not free:
            values[index], std[index] = free_values[index], free_std[index]
        reference = distance if name.startswith('robot.com_offset') else abs(values[index])
        rse = std[index] / reference if reference > 0.0 else math.inf
        identifiable = bool(free and rse <= MAX_RELATIVE_STD_ERROR)
        reason = ''
        if not free:
            held = [LINEAR_PARAMETERS[i][0] for i in needs if not fit.free[i]]
            reason = (f'not determined by the data ({", ".join(held)} held at the config: '
                      'rank deficiency, interval too wide or not > 0); the config value is '
                      'kept, and the other estimates assume it')
        elif not identifiable:
            reason = (f'relative standard error {rse:.3g} > {MAX_RELATIVE_STD_ERROR:g}; the '
                      'config value is kept')
        usable[index] = identifiable and free
        parameters[name] = Estimate(name, unit, float(values[index]), float(std[index]),
                                    float(config[index]), identifiable, reason)
        relative[name] = float(rse)
    derived = {}
    theta_std = np.sqrt(np.maximum(np.diag(covariance), 0.0))
    first_std = np.sqrt(np.maximum(np.diag(first.covariance), 0.0))
    for index, label in ((4, 'J_eq'), (5, 'B_eq'), (6, 'T_c')):
        unit = LINEAR_PARAMETERS[index][1]
        held = not fit.free[index]
        derived[label] = Estimate(
            label, unit, float((first.theta if held else theta)[index]),
            float((first_std if held else theta_std)[index]), float(prior[index]),
            not held, 'held at the config (see the wheel value)' if held else '')
    new_params, notes = identified_params(params, values, usable)
    # floor.mu on the whole recording (sliding is rare), with the wheel equivalents above.
    floor = fit_floor(new_params, theta, covariance, recording, window=window,
                      current_gain=geometry.current_gain,
                      coulomb_speed=geometry.coulomb_speed)
    parameters['floor.mu'] = Estimate('floor.mu', '1', floor.estimate, floor.std_error,
                                      float(params.floor.mu), floor.identifiable,
                                      floor.reason)
    relative['floor.mu'] = floor.relative_std_error
    if floor.identifiable:
        new_params = new_params.replace(floor=replace(new_params.floor, mu=floor.estimate))
    fit_report = _fit_report(fit, geometry, fitted, window)
    fit_report.update(estimator=estimator, hausman_p_value=p_value, model=chosen,
                      model_residuals=residuals,
                      ground_truth=recording.true_twist is not None,
                      slip_excluded_samples=0 if excluded is None else int(excluded.sum()),
                      slip_exclusion_m_s=EXCLUDE_FACTOR * params.floor.slip_velocity)
    plant_params = simulation_params(params, theta, recording.period,
                                     geometry.velocity_product)
    validation, predicted = {}, None
    if validate and held_out is not None and held_out.segments:
        predicted = simulate_speeds(plant_params, held_out)
        error = predicted - held_out.speeds
        good = np.all(np.isfinite(error), axis=1)
        rms = np.sqrt(np.mean(error[good] ** 2, axis=0))
        validation = {
            'samples': int(len(held_out.time)),
            'start_s': float(held_out.time[0]), 'end_s': float(held_out.time[-1]),
            'rms_error_rad_s': rms.tolist(),
            'rms_speed_rad_s': np.sqrt(np.mean(held_out.speeds ** 2, axis=0)).tolist(),
            'fraction_explained': _fraction_explained(held_out.speeds[good], error[good]),
            'diverged': bool(not good.all()),
        }
    return Identification(
        recording=recording.name, parameters=parameters, derived=derived,
        relative_errors=relative, theta=theta, covariance=covariance, free=fit.free,
        condition=fit_report['condition_number'],
        fit=fit_report, validation=validation, params=new_params,
        simulation_params=plant_params, notes=tuple(notes),
        held_out=None if predicted is None else (held_out.time, held_out.speeds, predicted),
        floor=floor)


def _fit_report(fit: LinearFit, geometry: Geometry, recording: WheelRecording,
                window: float) -> dict:
    """Return the residual RMS per wheel (as an equivalent current) and the R² of the fit."""
    equations = fit.equations
    length = max(1, int(round(window / recording.period)))
    to_current = 1.0 / (geometry.current_gain * recording.period * length)
    count = recording.wheel_count
    rms = []
    for wheel in range(count):
        rows = equations.wheel == wheel
        rms.append(float(np.sqrt(np.mean(fit.residual[rows] ** 2)) * to_current)
                   if rows.any() else math.nan)
    impulse = equations.impulse
    spread = float(np.sum((impulse - impulse.mean()) ** 2))
    return {
        'samples': int(len(recording.time)), 'duplicates': int(recording.duplicates),
        'gaps': int(recording.gaps), 'window_s': length * recording.period,
        'equations': int(len(impulse)), 'windows': int(equations.windows),
        'residual_rms_current_A': rms,
        'fraction_explained': 1.0 - float(np.sum(fit.residual ** 2)) / spread
        if spread > 0.0 else math.nan,
        'condition_number': float(fit.singular_values[0] / fit.singular_values[-1])
        if fit.singular_values.size else math.inf,
    }
