"""
What the floor can carry: normal loads with load transfer, wheel forces, the traction limit.

The wheels push on the robot along their rolling directions (the rows of M, eq. 2): wheel
forces f [N] (force on the robot along wheel i's rolling direction, at its contact point) give
the generalized force ``Mᵀ f`` at the reference point ``[F_x, F_y, τ]`` [N, N, N*m]. Newton-Euler
in ``base_link`` (MODEL_NOTES E3) asks for ``W = D v_r' + c(v_r)`` (eqs. 10-11 and the
velocity-product term); eq. (21) gives it with the least-norm forces ``f = (M⁺)ᵀ W`` (its
feedforward does exactly this), and with n > 3 wheels any force in null(Mᵀ) can be added
without changing W ("torque vectoring").

Normal loads N [N] at the contact points ``(x_i, y_i) = l_i (cos α_i, sin α_i)``: the
least-norm solution of ``Σ N_i = m g``, ``Σ N_i (x_i - x_cm) = -h F_x``,
``Σ N_i (y_i - y_cm) = -h F_y`` (h the CM height: a rigid chassis on equal springs, so N is
affine in the contact position), with ``[F_x, F_y] = m a_cm`` the horizontal force the floor
gives the body. A wheel keeps traction while ``|f_i| <= mu N_i``.

:meth:`FloorModel.traction_scale` finds the largest fraction of a wanted acceleration the floor
carries in that direction, load transfer included: constraints linear in the fraction, so an
exact closed form for the plain allocation and a small linear program with torque vectoring.
"""

import math
from typing import Optional, Tuple

import numpy as np
from scipy.linalg import null_space
from scipy.optimize import linprog
from ssl_omni_control.model.dynamics import OmniModel

#: Constraints within this (relative) are taken as met: the scale is exact to round-off.
_FEASIBILITY_TOLERANCE = 1e-12

#: The traction limit a lifted wheel (N_i <= 0) is given in free_shift, per m g [1].
_LIFTED_LIMIT = 1e-9


class FloorModel:
    """
    Loads, wheel forces and the traction limit of one robot on one floor.

    Built from an :class:`~ssl_omni_control.model.dynamics.OmniModel` whose parameters have a
    ``floor`` section (``mu``, ``cm_height``, ``gravity``); ``mu`` replaces ``floor.mu`` (a
    controller's limit with a margin). Arrays: n wheels.
    """

    def __init__(self, model: OmniModel, *, mu: Optional[float] = None):
        params = model.params
        robot, floor = params.robot, params.floor
        self.mu = floor.mu if mu is None else float(mu)
        self.gravity = floor.gravity
        self.cm_height = floor.cm_height
        self.mass = robot.mass
        angles = np.asarray(robot.wheel_angles)
        distances = np.asarray(robot.wheel_distances)
        #: Contact points in base_link [m], shape (n, 2).
        self.contacts = np.column_stack((distances * np.cos(angles),
                                         distances * np.sin(angles)))
        x_cm, y_cm = robot.com_offset
        equations = np.vstack((np.ones(len(angles)), self.contacts[:, 0] - x_cm,
                               self.contacts[:, 1] - y_cm))
        solve = np.linalg.pinv(equations)
        #: Loads at rest [N], shape (n,): they sum to m g.
        self.static_loads = solve[:, 0] * robot.mass * floor.gravity
        #: dN / d[F_x, F_y] [1], shape (n, 2): load transfer of a horizontal force.
        self.transfer = -floor.cm_height * solve[:, 1:]
        #: f = allocation @ W, the least-norm forces of eq. (21), shape (n, 3).
        self.allocation = model.M_pinv.T.copy()
        #: An orthonormal basis of null(Mᵀ) [1], shape (n, n - 3): forces that move nothing.
        self.free_forces = null_space(model.M.T)
        #: D of eqs. (10-11): the wrench of a body acceleration, W = D v_r'.
        self.inertia = model.D.copy()
        # The same maps as plain floats, for carries(): a control step's check.
        self._rows = tuple((tuple(map(float, forces)), float(rest), tuple(map(float, moved)))
                           for forces, rest, moved in zip(self.allocation, self.static_loads,
                                                          self.transfer))

    def _plain_scale(self, per_unit, fixed) -> float:
        """
        Return max s in [0, 1] with every wheel within traction for W = s W_1 + W_0; 0 if none.

        The forces of eq. (21): each wheel's ``±(f1 s + f0) <= mu (n1 s + n0)`` is an interval
        of s; in floats, as a control step can afford it.
        """
        mu = self.mu
        low, high = 0.0, 1.0
        for (gx, gy, gt), rest, (tx, ty) in self._rows:
            f1 = gx * per_unit[0] + gy * per_unit[1] + gt * per_unit[2]
            f0 = gx * fixed[0] + gy * fixed[1] + gt * fixed[2]
            c1 = mu * (tx * per_unit[0] + ty * per_unit[1])
            c0 = mu * (rest + tx * fixed[0] + ty * fixed[1])
            slack = _FEASIBILITY_TOLERANCE * (abs(c0) + abs(f0) + 1.0)
            for a, b in ((f1 - c1, c0 - f0 + slack), (-f1 - c1, c0 + f0 + slack)):
                if a > 0.0:
                    high = min(high, b / a)
                elif a < 0.0:
                    low = max(low, b / a)
                elif b < 0.0:
                    return 0.0
        return max(high, 0.0) if low <= high else 0.0

    def plain_traction_scale(self, per_unit, fixed) -> float:
        """
        Return :meth:`traction_scale` without vectoring, for wrenches given as float lists.

        ``per_unit`` W_1 and ``fixed`` W_0 as three floats each (a control step's path): 1 if
        the floor carries ``W_1 + W_0`` whole, else the plain forces' largest share.
        """
        if self.carries([a + b for a, b in zip(per_unit, fixed)]):
            return 1.0
        return self._plain_scale(per_unit, fixed)

    def carries(self, wrench) -> bool:
        """Return whether every wheel keeps traction, |f_i| <= mu N_i, for ``wrench`` (floats)."""
        fx, fy, torque = wrench
        mu = self.mu
        for (gx, gy, gt), rest, (tx, ty) in self._rows:
            force = gx * fx + gy * fy + gt * torque
            if abs(force) > mu * (rest + tx * fx + ty * fy):
                return False
        return True

    def loads(self, force: np.ndarray) -> np.ndarray:
        """Return the normal loads N [N], shape (n,), for the horizontal force [F_x, F_y] [N]."""
        return self.static_loads + self.transfer @ np.asarray(force, dtype=float)[:2]

    def wheel_forces(self, wrench: np.ndarray) -> np.ndarray:
        """Return the least-norm wheel forces f [N] with Mᵀ f = ``wrench`` (eq. 21's split)."""
        return self.allocation @ np.asarray(wrench, dtype=float)

    def free_shift(self, wrench) -> np.ndarray:
        """
        Return the forces in null(Mᵀ) [N], shape (n,), that balance the wheels' traction.

        Added to the least-norm forces of eq. (21) for ``wrench`` [F_x, F_y, τ] they give the
        split that minimises the largest utilisation max_i |f_i| / (mu N_i), with the loads
        ``N`` of that wrench (load transfer included): the force moves toward the loaded wheels
        and the robot's motion is the same ("torque vectoring"). Zero with three wheels. One
        free direction (four wheels) has a closed form (:func:`_balance_one`); more, the
        linear program of :func:`best_free_forces`. A wheel lifting off (N_i <= 0) is given
        a tiny limit, so the split moves its force to the others as far as it can.
        """
        free = self.free_forces
        if free.shape[1] == 0:
            return np.zeros(free.shape[0])
        wrench = np.asarray(wrench, dtype=float)
        forces = self.allocation @ wrench
        floor = _LIFTED_LIMIT * self.mass * self.gravity
        limits = np.maximum(self.mu * self.loads(wrench), floor * max(self.mu, 1.0))
        if free.shape[1] == 1:
            return free[:, 0] * _balance_one(forces, free[:, 0], limits)
        return best_free_forces(forces, limits, free)[0] - forces

    def translation_limit(self, direction, ceiling: float, *, vectoring: bool = False) -> float:
        """
        Return min(``ceiling``, the floor's limit) [m/s²] of a translation from rest.

        ``direction`` [x, y] in base_link (any length > 0): the largest acceleration along it
        that keeps every wheel within traction, load transfer included, found as the traction
        scale of ``ceiling`` in that direction (so it is ``ceiling`` when the floor carries
        that much).
        """
        x, y = float(direction[0]), float(direction[1])
        length = math.hypot(x, y)
        wanted = self.inertia @ np.array([ceiling * x / length, ceiling * y / length, 0.0])
        return ceiling * self.traction_scale(wanted, np.zeros(3), vectoring=vectoring)

    def traction_scale(self, wrench_per_unit: np.ndarray, wrench_fixed: np.ndarray, *,
                       vectoring: bool = False) -> float:
        """
        Return the largest s in [0, 1] with every wheel within traction for W = s W_1 + W_0.

        ``wrench_per_unit`` W_1 is the part that scales (the wanted acceleration),
        ``wrench_fixed`` W_0 the part that does not (the velocity products). Plain: the
        forces of eq. (21), ``|f_i(s)| <= mu N_i(s)`` for every wheel, solved exactly (each
        constraint is linear in s). ``vectoring``: the best forces ``f(s) + Z t`` (Z a basis of
        null(Mᵀ)), a linear program in (s, t). Returns 0 when no s in [0, 1] keeps every
        wheel within traction.
        """
        w1 = np.asarray(wrench_per_unit, dtype=float)
        w0 = np.asarray(wrench_fixed, dtype=float)
        plain = self.plain_traction_scale(w1.tolist(), w0.tolist())
        if not vectoring or self.free_forces.shape[1] == 0 or plain >= 1.0:
            return plain
        f1, f0 = self.allocation @ w1, self.allocation @ w0
        n1 = self.transfer @ w1[:2]
        n0 = self.static_loads + self.transfer @ w0[:2]
        return _vectoring_scale(f1, f0, self.mu * n1, self.mu * n0, self.free_forces, plain)


def _vectoring_scale(f1: np.ndarray, f0: np.ndarray, c1: np.ndarray, c0: np.ndarray,
                     free: np.ndarray, plain: float) -> float:
    """Return max s in [0, 1] over t with ``|f1 s + f0 + Z t| <= c1 s + c0`` (else ``plain``)."""
    dimension = free.shape[1]
    # Variables x = [s, t]; rows ±(f1 s + f0 + Z t) - c1 s <= c0.
    rows = np.vstack((np.column_stack((f1 - c1, free)), np.column_stack((-f1 - c1, -free))))
    bounds = np.concatenate((c0 - f0, c0 + f0))
    if dimension == 1:
        best = _plane_program(rows, bounds)
    else:
        result = linprog(c=np.concatenate(([-1.0], np.zeros(dimension))), A_ub=rows,
                         b_ub=bounds, bounds=[(0.0, 1.0)] + [(None, None)] * dimension,
                         method='highs')
        best = result.x[0] if result.status == 0 else None
    if best is None:
        return plain
    return float(max(plain, min(best, 1.0)))


def _plane_program(rows: np.ndarray, bounds: np.ndarray) -> Optional[float]:
    """
    Return max s over (s, t) with ``rows @ [s, t] <= bounds`` and 0 <= s <= 1; None if none.

    The linear program in two variables of a four-wheel robot, solved exactly by its
    vertices: the optimum of a bounded feasible LP lies where two constraints meet, so every
    crossing of two constraint lines is tried and the feasible one with the largest s kept
    (n = 4: 45 crossings, microseconds where a general solver takes milliseconds).
    """
    rows = np.vstack((rows, [[1.0, 0.0], [-1.0, 0.0]]))
    bounds = np.concatenate((bounds, [1.0, 0.0]))
    first, second = np.triu_indices(rows.shape[0], 1)
    a, b = rows[first], rows[second]
    determinant = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    regular = np.abs(determinant) > 1e-12 * (np.abs(a).max(axis=1) * np.abs(b).max(axis=1))
    a, b, determinant = a[regular], b[regular], determinant[regular]
    u, w = bounds[first[regular]], bounds[second[regular]]
    s = (u * b[:, 1] - w * a[:, 1]) / determinant
    t = (a[:, 0] * w - b[:, 0] * u) / determinant
    slack = rows @ np.vstack((s, t)) - bounds[:, None]
    scale = _FEASIBILITY_TOLERANCE * 1e3 * (np.abs(bounds).max() + 1.0)
    feasible = np.all(slack <= scale, axis=0)
    if not np.any(feasible):
        return None
    return float(np.max(s[feasible]))


def _balance_one(forces: np.ndarray, direction: np.ndarray, limits: np.ndarray) -> float:
    """
    Return t minimising max_i |f_i + z_i t| / c_i, exactly (one free direction).

    The utilisations are the 2n lines ±(a_i + b_i t), a = f / c, b = z / c; the minimum of
    their maximum is, by LP duality, the largest value at which a falling line meets a rising
    one: with alpha_i = sign(b_i) a_i and beta_i = |b_i|, the rising lines are
    alpha_j + beta_j t, the falling ones -alpha_i - beta_i t, and they meet at
    t = -(alpha_i + alpha_j) / (beta_i + beta_j) with the value
    (alpha_j beta_i - alpha_i beta_j) / (beta_i + beta_j). The pair with the largest value
    gives t. Wheels outside the free direction (z_i = 0) cannot change it.
    """
    a, b = forces / limits, direction / limits
    moving = np.abs(b) > 1e-12 * np.max(np.abs(b))
    if not np.any(moving):
        return 0.0
    alpha, beta = (a * np.sign(b))[moving], np.abs(b)[moving]
    total = beta[:, None] + beta[None, :]
    value = (alpha[None, :] * beta[:, None] - alpha[:, None] * beta[None, :]) / total
    falling, rising = np.unravel_index(np.argmax(value), value.shape)
    return float(-(alpha[falling] + alpha[rising]) / total[falling, rising])


def best_free_forces(forces: np.ndarray, limits: np.ndarray,
                     free: np.ndarray) -> Tuple[np.ndarray, float]:
    """
    Return the forces ``f + Z t`` that minimise max_i |f_i + (Z t)_i| / limit_i, and that max.

    ``limits`` [N] (mu N_i) must be > 0. A linear program in (t, u): minimise u with
    ``±(f + Z t) <= u limits``. With no free direction, ``f`` itself.
    """
    forces = np.asarray(forces, dtype=float)
    limits = np.asarray(limits, dtype=float)
    if free.shape[1] == 0:
        return forces.copy(), float(np.max(np.abs(forces) / limits))
    dimension = free.shape[1]
    rows = np.vstack((np.column_stack((free, -limits)), np.column_stack((-free, -limits))))
    bounds = np.concatenate((-forces, forces))
    result = linprog(c=np.concatenate((np.zeros(dimension), [1.0])), A_ub=rows, b_ub=bounds,
                     bounds=[(None, None)] * (dimension + 1), method='highs')
    if result.status != 0:
        return forces.copy(), float(np.max(np.abs(forces) / limits))
    best = forces + free @ result.x[:dimension]
    return best, float(np.max(np.abs(best) / limits))
