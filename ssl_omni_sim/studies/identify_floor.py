"""
``floor.mu`` from a recording with ground truth: the wheels' contact force where they slide.

With the body's true twist ``v_r`` (``ground_truth``) each wheel's slip is
``s_i = r omega_i - (M v_r)_i`` (the residual of eq. 2), and the traction plant's wheel
(issue 10, docs/model.md "The floor") is ::

    J_eq omega_i' = k_j j_i - B_eq omega_i - T_c tanh(omega_i / c_s) - r F_i,
    F_i = mu N_i tanh(s_i / floor.slip_velocity).

With ``J_eq``, ``B_eq``, ``T_c`` known (the eq. 21 fit's estimates, or the config's where it
holds them), ``r F_i`` is measured; integrated over a sampling interval as
:mod:`~ssl_omni_sim.studies.identify` integrates eq. (21), it needs no derivative of the
speeds: ``r ∫F_i = k_j T j_{k+1} - J_eq Δomega_i - B_eq ∫omega_i - T_c ∫tanh``. The loads
are :class:`~ssl_omni_control.model.floor.FloorModel`'s ``N = N_0 + T_N m a_cm`` with the
CM acceleration from the ground truth: its integral over the interval is
``Δv_cm + ∫ omega × v_cm`` (centripetal part included; again no derivative), with
``v_cm = [v - omega y_cm, v_n + omega x_cm]``. So
``r ∫F_i = mu r ∫ N_i tanh(s_i / v_s)`` is linear in ``mu``: least squares on the intervals
where the wheel slides, ``|s_i| > SLIDING_FACTOR v_s`` at both ends, summed per window
(:data:`~ssl_omni_sim.studies.identify.DEFAULT_WINDOW`, the same filter as eq. 21), with a
Newey-West covariance over the windows plus what the uncertainty of ``m``, ``J_eq``,
``B_eq`` and ``T_c`` adds.

``floor.slip_velocity`` comes from the config: on sliding intervals ``tanh(s / v_s)`` is
within ``1 - tanh(5) = 1e-4`` of ±1, so the data cannot tell it (only the stiff, nearly
sticking contact shows it, through ``mu / v_s``), and an error in it changes ``mu`` by at
most that much. Where no wheel ever slides that far, the floor never limited the force and
``mu`` is not identifiable.
"""

from dataclasses import dataclass
import math
from typing import Optional

import numpy as np
from ssl_omni_control.model.dynamics import OmniModel
from ssl_omni_control.model.floor import FloorModel
from ssl_omni_control.model.schema import OmniParams
from ssl_omni_sim.studies.recordings import WheelRecording
# A wheel slides (the floor limits its force) where |s| > SLIDING_FACTOR * slip_velocity:
# the run report's criterion, the force within 1e-4 of mu N.
from ssl_omni_sim.studies.report import SLIDING_FACTOR
#: Eq. (21) assumes no slip: an interval where any wheel's |s| exceeds this many
#: slip_velocity at either end is left out of its fit (the contact force is then 96 % of
#: mu N or more, and the body no longer follows the wheels).
EXCLUDE_FACTOR = 5.0


def slip_speeds(params: OmniParams, recording: WheelRecording) -> Optional[np.ndarray]:
    """Return ``s = r omega - M v_r`` (k, n) [m/s] (NaN rows without truth), or None."""
    if recording.true_twist is None:
        return None
    model = OmniModel(params)
    return model.wheel_radius * recording.speeds - recording.true_twist @ np.array(model.M).T


def slipping_samples(params: OmniParams, recording: WheelRecording,
                     factor: Optional[float] = None) -> Optional[np.ndarray]:
    """
    Return whether any wheel's |s| > ``factor`` slip_velocity at each sample, or None.

    ``factor`` defaults to :data:`EXCLUDE_FACTOR`; None without ground truth.
    """
    slip = slip_speeds(params, recording)
    if slip is None:
        return None
    factor = EXCLUDE_FACTOR if factor is None else factor
    with np.errstate(invalid='ignore'):
        return np.any(np.abs(slip) > factor * params.floor.slip_velocity, axis=1)


@dataclass(frozen=True)
class FloorFit:
    """The estimate of ``floor.mu`` and what it rests on (NaN when there are no data)."""

    estimate: float
    std_error: float
    relative_std_error: float
    identifiable: bool
    reason: str
    #: Intervals (wheel, interval) in the fit and the windows they were summed in.
    sliding_intervals: int
    equations: int
    #: Largest |s| with ground truth [m/s] (NaN without), and the thresholds used [m/s].
    max_slip: float
    sliding_threshold: float
    slip_velocity: float
    #: RMS of the window residuals, as a force [N] (NaN without equations).
    residual_rms_force: float

    def as_dict(self) -> dict:
        """Return the fit's figures for the report (floats, NaN as None)."""
        def number(value):
            return float(value) if math.isfinite(value) else None
        return {'sliding_intervals': self.sliding_intervals, 'equations': self.equations,
                'max_slip_m_s': number(self.max_slip),
                'sliding_threshold_m_s': self.sliding_threshold,
                'slip_velocity_m_s': self.slip_velocity,
                'residual_rms_force_N': number(self.residual_rms_force)}


def _no_estimate(reason: str, *, max_slip: float, threshold: float, slip_velocity: float,
                 intervals: int = 0, equations: int = 0) -> FloorFit:
    return FloorFit(math.nan, math.nan, math.inf, False, reason, intervals, equations,
                    max_slip, threshold, slip_velocity, math.nan)


def fit_floor(params: OmniParams, theta: np.ndarray, covariance: np.ndarray,
              recording: WheelRecording, *, window: float, current_gain: float,
              coulomb_speed: float) -> FloorFit:
    """
    Return the least-squares ``floor.mu`` of ``recording`` (see the module).

    ``params`` gives the layout, ``floor.slip_velocity``, ``floor.cm_height`` and gravity;
    ``theta`` (:data:`~ssl_omni_sim.studies.identify.LINEAR_PARAMETERS`) the mass, CM offset
    and wheel equivalents the loads and the wheel equation use, ``covariance`` theirs. The
    friction band, the covariance's lags and the identifiability threshold are eq. (21)'s.
    """
    # identify imports this module: its constants are taken when the function runs.
    from ssl_omni_sim.studies.identify import (BAND_FACTOR, COVARIANCE_LAGS,
                                               MAX_RELATIVE_STD_ERROR, newey_west)
    floor = params.floor
    slip_velocity = floor.slip_velocity
    threshold = SLIDING_FACTOR * slip_velocity
    if recording.true_twist is None:
        return _no_estimate('no ground truth in the recording (--ground-truth-topic): the '
                            'slip is not known; the config value is kept', max_slip=math.nan,
                            threshold=threshold, slip_velocity=slip_velocity)
    mass, m_x, m_y, _, j_eq, b_eq, dry = (float(value) for value in theta)
    x_cm, y_cm = m_x / mass, m_y / mass
    model = OmniModel(params)
    loads = FloorModel(model)
    radius, rolling = model.wheel_radius, np.array(model.M)
    static = loads.static_loads / params.robot.mass * mass        # the identified mass
    transfer = loads.transfer
    period = recording.period
    length = max(1, int(round(window / period)))
    band = BAND_FACTOR * coulomb_speed
    half = 0.5 * period
    targets, regressors, columns, windows = [], [], [], []
    max_slip, intervals, offset = 0.0, 0, 0
    for start, stop in recording.segments:
        speeds = recording.speeds[start:stop]
        currents = recording.currents[start:stop]
        twist = recording.true_twist[start:stop]
        slip = radius * speeds - twist @ rolling.T
        known = np.all(np.isfinite(twist), axis=1)
        if known.any():
            max_slip = max(max_slip, float(np.max(np.abs(slip[known]))))
        # r ∫F over each interval, from the wheel equation with the identified equivalents.
        friction = np.tanh(speeds / coulomb_speed)
        wheel_terms = np.stack((np.diff(speeds, axis=0), half * (speeds[:-1] + speeds[1:]),
                                half * (friction[:-1] + friction[1:])), axis=2)   # (K, n, 3)
        target = current_gain * period * currents[1:] - wheel_terms @ np.array([j_eq, b_eq,
                                                                                dry])
        # ∫ a_cm dt = Δv_cm + ∫ omega × v_cm dt, and the loads' integral N_0 T + T_N m ∫a.
        v, v_n, w = twist[:, 0], twist[:, 1], twist[:, 2]
        v_cm = np.column_stack((v - w * y_cm, v_n + w * x_cm))
        turn = np.column_stack((-w * v_cm[:, 1], w * v_cm[:, 0]))
        impulse = np.diff(v_cm, axis=0) + half * (turn[:-1] + turn[1:])           # (K, 2)
        load_integral = static * period + mass * impulse @ transfer.T           # (K, n)
        with np.errstate(invalid='ignore'):
            contact = np.tanh(slip / slip_velocity)
            regressor = radius * 0.5 * (contact[:-1] + contact[1:]) * load_integral
            sliding = ((np.abs(slip[:-1]) > threshold) & (np.abs(slip[1:]) > threshold)
                       & (np.sign(slip[:-1]) == np.sign(slip[1:]))
                       & (np.abs(speeds[:-1]) >= band) & (np.abs(speeds[1:]) >= band)
                       & (np.sign(speeds[:-1]) == np.sign(speeds[1:]))
                       & (load_integral > 0.0))
        sliding &= (known[:-1] & known[1:])[:, np.newaxis]
        count = -(-len(target) // length)
        index = np.arange(len(target)) // length
        rows, wheels = np.nonzero(sliding)
        intervals += len(rows)
        if len(rows):
            key = (index[rows] + offset) * recording.wheel_count + wheels
            unique, inverse = np.unique(key, return_inverse=True)
            sums = np.zeros((len(unique), 5))
            np.add.at(sums[:, 0], inverse, target[rows, wheels])
            np.add.at(sums[:, 1], inverse, regressor[rows, wheels])
            np.add.at(sums[:, 2:], inverse, wheel_terms[rows, wheels])
            targets.append(sums[:, 0])
            regressors.append(sums[:, 1])
            columns.append(sums[:, 2:])
            windows.append(unique // recording.wheel_count)
        offset += count
    if not intervals:
        return _no_estimate(f'no sample with |s| > {SLIDING_FACTOR:g} floor.slip_velocity '
                            f'({threshold:g} m/s) at two successive samples (largest |s| '
                            f'{max_slip:.3g} m/s): the floor never limited the wheels; the '
                            'config value is kept', max_slip=max_slip, threshold=threshold,
                            slip_velocity=slip_velocity)
    target, regressor = np.concatenate(targets), np.concatenate(regressors)
    terms, window_index = np.concatenate(columns), np.concatenate(windows)
    norm = float(regressor @ regressor)
    mu = float(regressor @ target) / norm
    residual = target - mu * regressor
    # Scores per window (the wheels of one window summed: their errors are correlated).
    present, position = np.unique(window_index, return_inverse=True)
    scores = np.zeros(len(present))
    np.add.at(scores, position, regressor * residual)
    equations = len(target)
    long_run = float(newey_west(scores[:, np.newaxis], COVARIANCE_LAGS)[0, 0])
    variance = long_run * equations / max(equations - 1, 1) / norm ** 2
    # What the uncertainty of m (the loads scale with it), J_eq, B_eq and T_c adds.
    gradient = np.zeros(len(theta))
    gradient[0] = -mu / mass
    gradient[4:7] = -(regressor @ terms) / norm
    variance += float(gradient @ covariance @ gradient)
    std = math.sqrt(max(variance, 0.0))
    relative = std / abs(mu) if mu else math.inf
    to_force = 1.0 / (radius * period * length)
    rms = float(np.sqrt(np.mean(residual ** 2))) * to_force
    reason = ''
    if mu <= 0.0:
        reason = f'estimate {mu:.3g} <= 0; the config value is kept'
    elif equations < 2:
        reason = 'a single sliding window; the config value is kept'
    elif relative > MAX_RELATIVE_STD_ERROR:
        reason = (f'relative standard error {relative:.3g} > {MAX_RELATIVE_STD_ERROR:g}; the '
                  'config value is kept')
    return FloorFit(mu, std, relative, not reason, reason, intervals, equations, max_slip,
                    threshold, slip_velocity, rms)
