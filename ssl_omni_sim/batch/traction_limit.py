"""
What the floor carries for N robots at once: the floor model of a robot, over a batch.

Robot ``i`` of a :class:`BatchFloor` is the
:class:`~ssl_omni_control.model.floor.FloorModel` it was built from: the same loads
with load transfer, the same least-norm forces of eq. (21) and the same traction limit
|f_i| <= mu N_i, evaluated as array operations over the robots (each robot's own layout, CM
offset, CM height and mu). The float formulas of ``FloorModel.carries`` and its plain scale
are written out term by term in the single's order, so they give its numbers to the last
bit; the rest differs from the single by round-off in matrix products (relative 1e-15).

===================== =========================================================================
FloorModel            here, over the robots ``rows`` (an index array, all robots if None)
===================== =========================================================================
``carries``           :meth:`BatchFloor.carries`, (k, 3) wrenches to (k,) flags
``traction_scale``    :meth:`BatchFloor.traction_scale`: the plain split's exact interval of s;
                      with torque vectoring and four wheels the two-variable linear program
                      with t eliminated (:func:`_plane_programs`), every robot at once
``translation_limit`` :meth:`BatchFloor.translation_limit`
``free_shift``        :meth:`BatchFloor.free_shift`: four wheels, the closed form of
                      ``_balance_one`` for every robot at once
===================== =========================================================================

With five or more wheels (two or more free directions) torque vectoring is a linear program
whose optimal split need not be unique: only the single's solver gives the single's split,
so those robots call their ``FloorModel`` one at a time, at the single's cost (measured on
five wheels: about 10 ms per robot-step, two HiGHS solves, while the floor limits it; the
shift's solve every step). The plain split of any wheel count stays vectorised.
"""

from typing import Sequence

import numpy as np

# The single's tolerances, not copies: constraints within the first (relative) are met; the
# second is the traction limit of a lifted wheel in free_shift, per m g.
from ssl_omni_control.model.floor import (_FEASIBILITY_TOLERANCE as FEASIBILITY_TOLERANCE,
                                          _LIFTED_LIMIT as LIFTED_LIMIT, FloorModel)


class BatchFloor:
    """
    The traction limits of N robots (see the module); arrays are (N, n) unless told.

    Parameters
    ----------
    floors : sequence of FloorModel, length N
        Each robot's floor (one wheel count; equal entries may be the same object).

    """

    def __init__(self, floors: Sequence[FloorModel]):
        """Stack each robot's loads, force maps and free directions (see the class)."""
        self._floors = list(floors)
        self.count = len(self._floors)
        self.wheel_count = self._floors[0].allocation.shape[0]
        #: mu of each robot's limit [1], shape (N,).
        self.mu = np.array([f.mu for f in self._floors])
        allocation = np.stack([f.allocation for f in self._floors])       # (N, n, 3)
        transfer = np.stack([f.transfer for f in self._floors])           # (N, n, 2)
        self._gx, self._gy, self._gt = (np.ascontiguousarray(allocation[:, :, k])
                                        for k in range(3))
        self._tx, self._ty = (np.ascontiguousarray(transfer[:, :, k]) for k in range(2))
        self._rest = np.stack([f.static_loads for f in self._floors])
        #: D of eqs. (10-11) per robot, shape (N, 3, 3).
        self.inertia = np.stack([f.inertia for f in self._floors])
        self.free_dimension = self._floors[0].free_forces.shape[1]
        #: The free direction of null(Mᵀ) with four wheels (None otherwise), (N, n).
        self._free = (np.stack([f.free_forces[:, 0] for f in self._floors])
                      if self.free_dimension == 1 else None)
        self._lifted = np.array([LIFTED_LIMIT * f.mass * f.gravity * max(f.mu, 1.0)
                                 for f in self._floors])

    # -- what every method shares -----------------------------------------------------------

    def _force(self, wrench: np.ndarray, rows) -> np.ndarray:
        """Return the least-norm wheel forces (k, n) of eq. (21) for ``wrench`` (k, 3)."""
        fx, fy, torque = wrench[:, 0:1], wrench[:, 1:2], wrench[:, 2:3]
        return (_take(self._gx, rows) * fx + _take(self._gy, rows) * fy
                + _take(self._gt, rows) * torque)

    def _load(self, wrench: np.ndarray, rows) -> np.ndarray:
        """Return the normal loads N [N] (k, n) for ``wrench``'s horizontal force."""
        fx, fy = wrench[:, 0:1], wrench[:, 1:2]
        return _take(self._rest, rows) + _take(self._tx, rows) * fx + _take(self._ty, rows) * fy

    def carries(self, wrench: np.ndarray, rows=None) -> np.ndarray:
        """Return whether every wheel keeps traction, |f_i| <= mu N_i, per wrench (k, 3)."""
        mu = _take(self.mu, rows)[:, None]
        return ~np.any(np.abs(self._force(wrench, rows)) > mu * self._load(wrench, rows),
                       axis=1)

    def plain_scale(self, per_unit: np.ndarray, fixed: np.ndarray, rows=None) -> np.ndarray:
        """
        Return max s in [0, 1] per robot with every wheel within traction, 0 if none.

        W = s W_1 + W_0 (``per_unit`` W_1, ``fixed`` W_0, (k, 3) each) with the forces of
        eq. (21): each wheel's ``±(f1 s + f0) <= mu (n1 s + n0)`` bounds s from one side.
        """
        return self._plain(per_unit, fixed, rows)[0]

    def _plain(self, per_unit, fixed, rows):
        """Return the plain scale (k,) and the affine maps (f1, f0, c1, c0) it used."""
        mu = _take(self.mu, rows)[:, None]
        f1, f0 = self._force(per_unit, rows), self._force(fixed, rows)
        c1 = mu * (_take(self._tx, rows) * per_unit[:, 0:1]
                   + _take(self._ty, rows) * per_unit[:, 1:2])
        c0 = mu * self._load(fixed, rows)
        slack = FEASIBILITY_TOLERANCE * (np.abs(c0) + np.abs(f0) + 1.0)
        slope = np.concatenate((f1 - c1, -f1 - c1), axis=1)
        room = np.concatenate((c0 - f0 + slack, c0 + f0 + slack), axis=1)
        with np.errstate(divide='ignore', invalid='ignore'):
            ratio = room / slope
        high = np.minimum(np.min(np.where(slope > 0.0, ratio, np.inf), axis=1), 1.0)
        low = np.maximum(np.max(np.where(slope < 0.0, ratio, -np.inf), axis=1), 0.0)
        blocked = np.any((slope == 0.0) & (room < 0.0), axis=1) | (low > high)
        return np.where(blocked, 0.0, np.maximum(high, 0.0)), (f1, f0, c1, c0)

    def traction_scale(self, per_unit: np.ndarray, fixed: np.ndarray, vectoring: np.ndarray,
                       rows=None) -> np.ndarray:
        """
        Return the largest s in [0, 1] per robot with every wheel within traction.

        ``FloorModel.traction_scale`` for W = s W_1 + W_0 (``per_unit``, ``fixed``: (k, 3)),
        with the best split over null(Mᵀ) for the robots whose ``vectoring`` (k,) is set.
        """
        scale = np.ones(per_unit.shape[0])
        rest = np.flatnonzero(~self.carries(per_unit + fixed, rows))
        if rest.size == 0:
            return scale
        if rest.size == scale.size:
            # Every robot asked: no copies of the parameters.
            chosen, rest = rows, slice(None)
            plain, (f1, f0, c1, c0) = self._plain(per_unit, fixed, rows)
        else:
            chosen = _subset(rows, rest)
            plain, (f1, f0, c1, c0) = self._plain(per_unit[rest], fixed[rest], chosen)
        scale[rest] = plain
        better = np.asarray(vectoring, bool)[rest] & (plain < 1.0)
        if self.free_dimension == 0 or not better.any():
            return scale
        which = np.flatnonzero(better)
        if self._free is None:
            # Two or more free directions: the single's linear program, robot by robot.
            positions = np.arange(scale.size)[rest]
            for index in which:
                floor = self._floors[int(_subset(chosen, [index])[0])]
                robot = positions[index]
                scale[robot] = floor.traction_scale(per_unit[robot], fixed[robot],
                                                    vectoring=True)
            return scale
        best = _plane_programs(f1[which], f0[which], c1[which], c0[which],
                               _take(self._free, _subset(chosen, which)))
        found = ~np.isnan(best)
        scale[np.arange(scale.size)[rest][which]] = np.where(
            found, np.maximum(plain[which], np.minimum(best, 1.0)), plain[which])
        return scale

    def translation_limit(self, direction: np.ndarray, ceiling: np.ndarray,
                          vectoring: np.ndarray, rows=None) -> np.ndarray:
        """
        Return min(``ceiling``, the floor's limit) [m/s²] of a translation from rest.

        ``direction`` (k, 2) in base_link (any length > 0), ``ceiling`` (k,) [m/s²]: the
        traction scale of ``ceiling`` along ``direction`` (``FloorModel.translation_limit``).
        """
        x, y = direction[:, 0], direction[:, 1]
        length = np.hypot(x, y)
        acceleration = np.column_stack((ceiling * x / length, ceiling * y / length,
                                        np.zeros_like(x)))
        wanted = products(_take(self.inertia, rows), acceleration)
        return ceiling * self.traction_scale(wanted, np.zeros_like(wanted), vectoring, rows)

    def free_shift(self, wrench: np.ndarray, rows=None) -> np.ndarray:
        """
        Return the forces in null(Mᵀ) [N], (k, n), that balance the wheels' traction.

        ``FloorModel.free_shift`` of each ``wrench`` (k, 3): the split of the least-norm
        forces of eq. (21) that minimises max_i |f_i| / (mu N_i) with the loads of that
        wrench. Four wheels: the closed form (the crossing of a falling and a rising
        utilisation line with the largest value, by LP duality) for all robots at once.
        """
        count = wrench.shape[0]
        if self.free_dimension == 0:
            return np.zeros((count, self.wheel_count))
        if self._free is None:
            chosen = _subset(rows, np.arange(count))
            return np.stack([self._floors[int(i)].free_shift(w)
                             for i, w in zip(chosen, wrench)])
        forces = self._force(wrench, rows)
        mu = _take(self.mu, rows)[:, None]
        limits = np.maximum(mu * self._load(wrench, rows), _take(self._lifted, rows)[:, None])
        free = _take(self._free, rows)
        return free * _balance(forces, free, limits)[:, None]


def _take(array: np.ndarray, rows) -> np.ndarray:
    return array if rows is None else array[rows]


def _subset(rows, index) -> np.ndarray:
    """Return the robots of ``index`` (positions within ``rows``) as robot numbers."""
    index = np.asarray(index, dtype=int)
    return index if rows is None else np.asarray(rows)[index]


def _plane_programs(f1, f0, c1, c0, free) -> np.ndarray:
    """
    Return max s over (s, t) with ``|f1 s + f0 + z t| <= c1 s + c0``, 0 <= s <= 1, per robot.

    The two-variable linear program of ``FloorModel``'s ``_plane_program`` (four wheels: one
    free direction z, arrays (k, n)), solved for k robots at once by eliminating t
    (Fourier-Motzkin): wheel i bounds t between L_i(s) = (-q_i - sigma_i p_i) / |z_i| and
    U_i(s) = (q_i - sigma_i p_i) / |z_i| (p = f1 s + f0, q = c1 s + c0, sigma = sign z),
    affine in s, so a t exists exactly when L_i(s) <= U_j(s) for every pair (i, j): n² bounds
    on s, whose interval is found as the plain split's. The optimum is the single's vertex
    (where a lower and an upper bound of t meet), found from n² affine bounds rather than
    from all 45 crossings of its 10 constraint lines, each checked against the 10. A wheel
    with z_i = 0 keeps its own |p_i| <= q_i. NaN where a robot's program has no feasible
    point.
    """
    sign = np.sign(free)
    size = np.abs(free)
    moving = size > 1e-12 * np.max(size, axis=1, keepdims=True)
    with np.errstate(divide='ignore', invalid='ignore'):
        lower = ((-c1 - sign * f1) / size, (-c0 - sign * f0) / size)
        upper = ((c1 - sign * f1) / size, (c0 - sign * f0) / size)
    # L_i(s) <= U_j(s): (l1_i - u1_j) s <= u0_j - l0_i, for the moving pairs.
    first, second = _pair_columns(f1.shape[1])
    slope = lower[0][:, first] - upper[0][:, second]
    room = upper[1][:, second] - lower[1][:, first]
    if not moving.all():
        pair = moving[:, first] & moving[:, second]
        slope, room = np.where(pair, slope, 0.0), np.where(pair, room, 0.0)
        # A wheel the free direction does not move: its own two constraints.
        still = ~moving
        slope = np.concatenate((slope, np.where(still, f1 - c1, 0.0),
                                np.where(still, -f1 - c1, 0.0)), axis=1)
        room = np.concatenate((room, np.where(still, c0 - f0, 0.0),
                               np.where(still, c0 + f0, 0.0)), axis=1)
    with np.errstate(divide='ignore', invalid='ignore'):
        ratio = room / slope
    high = np.minimum(np.min(np.where(slope > 0.0, ratio, np.inf), axis=1), 1.0)
    low = np.maximum(np.max(np.where(slope < 0.0, ratio, -np.inf), axis=1), 0.0)
    blocked = np.any((slope == 0.0) & (room < 0.0), axis=1) | (low > high)
    return np.where(blocked, np.nan, high)


def _balance(forces: np.ndarray, direction: np.ndarray, limits: np.ndarray) -> np.ndarray:
    """
    Return t minimising max_i |f_i + z_i t| / c_i per robot, arrays (k, n) (``_balance_one``).

    With a = f / c, b = z / c, alpha = sign(b) a, beta = |b|: the largest
    (alpha_j beta_i - alpha_i beta_j) / (beta_i + beta_j) over the pairs of moving wheels
    (the first in the single's order where several tie) gives
    t = -(alpha_i + alpha_j) / (beta_i + beta_j); 0 for a robot with no moving wheel.
    """
    a, b = forces / limits, direction / limits
    moving = np.abs(b) > 1e-12 * np.max(np.abs(b), axis=1, keepdims=True)
    alpha, beta = a * np.sign(b), np.abs(b)
    falling, rising = _pair_columns(a.shape[1])
    alpha_falling, alpha_rising = alpha[:, falling], alpha[:, rising]
    beta_falling = beta[:, falling]
    beta_rising = beta[:, rising]
    total = beta_falling + beta_rising
    with np.errstate(divide='ignore', invalid='ignore'):
        value = (alpha_rising * beta_falling - alpha_falling * beta_rising) / total
    value = np.where(moving[:, falling] & moving[:, rising], value, -np.inf)
    best = np.argmax(value, axis=1)[:, None]
    t = -(np.take_along_axis(alpha_falling, best, 1) + np.take_along_axis(alpha_rising, best, 1)) \
        / np.take_along_axis(total, best, 1)
    return np.where(moving.any(axis=1), t[:, 0], 0.0)


def _pair_columns(count: int):
    """Return the columns (i, j) of every ordered pair of ``count`` wheels, row-major."""
    return np.divmod(np.arange(count * count), count)


def products(matrices: np.ndarray, vectors: np.ndarray) -> np.ndarray:
    """
    Return each robot's matrix times its vector, (k, m, 3) by (k, 3) to (k, m).

    Written out over the three columns: for these small products it is several times
    faster than ``einsum`` or a stacked ``matmul`` at N = 10 000.
    """
    return (matrices[:, :, 0] * vectors[:, 0:1] + matrices[:, :, 1] * vectors[:, 1:2]
            + matrices[:, :, 2] * vectors[:, 2:3])


def velocity_products(twist: np.ndarray, mass: np.ndarray, com_offset: np.ndarray) -> np.ndarray:
    """
    Return c(v_r) of MODEL_NOTES E3 [N, N, N*m] per robot, (k, 3).

    ``twist`` (k, 3) [v, v_n, omega], ``mass`` (k,) [kg], ``com_offset`` (k, 2) [x_cm, y_cm]
    [m]: ``[-m omega (v_n + omega x_cm), m omega (v - omega y_cm), m omega (x_cm v +
    y_cm v_n)]``, in the single shaper's float order (``ReferenceShaper.velocity_product``).
    """
    v, v_n, omega = twist[:, 0], twist[:, 1], twist[:, 2]
    x_cm, y_cm = com_offset[:, 0], com_offset[:, 1]
    return np.column_stack((-mass * omega * (v_n + omega * x_cm),
                            mass * omega * (v - omega * y_cm),
                            mass * omega * (x_cm * v + y_cm * v_n)))


def wrenches(twist: np.ndarray, rate: np.ndarray, inertia: np.ndarray, mass: np.ndarray,
             com_offset: np.ndarray) -> np.ndarray:
    """
    Return W = D v_r' + c(v_r) [N, N, N*m] per robot, (k, 3): what the floor must give.

    Newton-Euler in base_link (eqs. 10-11 with the velocity product of MODEL_NOTES E3) for
    ``twist`` and ``rate`` (k, 3), D = ``inertia`` (k, 3, 3), in the single shaper's float
    order (``ReferenceShaper.wrench``).
    """
    product = velocity_products(twist, mass, com_offset)
    return np.column_stack([inertia[:, i, 0] * rate[:, 0] + inertia[:, i, 1] * rate[:, 1]
                            + inertia[:, i, 2] * rate[:, 2] + product[:, i] for i in range(3)])


__all__ = ['BatchFloor', 'products', 'velocity_products', 'wrenches']
