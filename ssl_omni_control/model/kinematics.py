"""
Kinematics of an omnidirectional robot with n wheels (report §3, eqs. 1-7).

Frames follow REP-103: the body twist ``v_r = [v, v_n, omega]`` is forward, left and
counter-clockwise in ``base_link``. Wheel speeds are positive counter-clockwise about the robot
(report Fig. 2).
"""

from typing import Sequence

import numpy as np


def wheel_matrix(angles: Sequence[float], betas: Sequence[float],
                 distances: Sequence[float]) -> np.ndarray:
    """
    Return M, the map from body twist to wheel rim speeds (eqs. 1 and 2).

    Row i is ``[-sin(alpha_i + beta_i), cos(alpha_i + beta_i), l_i cos(beta_i)]``, so that
    ``r * omega_w = M @ v_r``.

    Parameters
    ----------
    angles, betas : sequence of float, shape (n,)
        Wheel position angles alpha_i and axis offsets beta_i [rad].
    distances : sequence of float, shape (n,)
        Distances l_i from the reference point to each wheel [m].

    Returns
    -------
    ndarray, shape (n, 3)
        Rows in [1, 1, m]; ``M @ v_r`` is in m/s.

    """
    alpha = np.asarray(angles, dtype=float)
    beta = np.asarray(betas, dtype=float)
    distance = np.asarray(distances, dtype=float)
    if not alpha.shape == beta.shape == distance.shape or alpha.ndim != 1:
        raise ValueError('angles, betas and distances must be 1-D arrays of one length, got '
                         f'{alpha.shape}, {beta.shape}, {distance.shape}')
    return np.column_stack((-np.sin(alpha + beta), np.cos(alpha + beta),
                            distance * np.cos(beta)))


def wheel_matrix_pinv(matrix: np.ndarray) -> np.ndarray:
    """
    Return M⁺ = (MᵀM)⁻¹Mᵀ, the least-squares inverse of M (eqs. 3-5).

    Requires rank(M) = 3. Shape (3, n); ``v_r = M⁺ @ (r * omega_w)``.
    """
    matrix = np.asarray(matrix, dtype=float)
    gram = matrix.T @ matrix
    if np.linalg.matrix_rank(gram) < 3:
        raise ValueError('M must have rank 3 (a layout that can move in every direction)')
    return np.linalg.solve(gram, matrix.T)


def null_space_projector(matrix: np.ndarray) -> np.ndarray:
    """
    Return P = I - M M⁺, the projector onto wheel speeds the no-slip constraint forbids.

    MODEL_NOTES P2: with n > 3 wheels, wheel-speed vectors in null(Mᵀ) move no body twist; a
    robot whose wheels turn that way has wheels fighting and slipping. ``P @ omega_w`` is the
    part of a wheel-speed vector outside range(M); it is zero for n = 3. Shape (n, n).
    """
    matrix = np.asarray(matrix, dtype=float)
    return np.eye(matrix.shape[0]) - matrix @ wheel_matrix_pinv(matrix)


def wheel_speeds(matrix: np.ndarray, wheel_radius: float, twist: np.ndarray) -> np.ndarray:
    """Return wheel speeds omega_w [rad/s] for a body twist [m/s, m/s, rad/s] (eqs. 2, 6)."""
    return (matrix @ np.asarray(twist, dtype=float)) / wheel_radius


def body_twist(matrix_pinv: np.ndarray, wheel_radius: float,
               speeds: np.ndarray) -> np.ndarray:
    """Return the body twist v_r = r M⁺ omega_w in base_link (eqs. 3, 7, 12)."""
    return wheel_radius * (matrix_pinv @ np.asarray(speeds, dtype=float))
