"""The velocity-product term of a body that rotates while it translates (MODEL_NOTES E3)."""

import numpy as np

from ssl_omni_control.model.dynamics import OmniModel
from ssl_omni_sim.plant.effects.base import Effect, Mode


class VelocityProduct(Effect):
    """
    The torque ``-r (M⁺)ᵀ c(r M⁺ omega_w)`` [N*m] on the wheels (``plant.model: rigid_body``).

    ``c(v_r) = [-m w (v_n + w x_cm), m w (v - w y_cm), m w (x_cm v + y_cm v_n)]`` [N, N, N*m]
    (:func:`~ssl_omni_control.model.dynamics.velocity_product_body`) is what the wheel-space
    Lagrangian of eq. (21) leaves out (MODEL_NOTES E3); with it the plant's motion on
    range(M) is the body-space Newton-Euler model. It does no work (``v_rᵀ c = 0``), so it
    adds to no energy book; it is quadratic in omega_w, so it has no linear part.

    Since ``c = m w S v_r`` with ``S = [[0, -1, -x_cm], [1, 0, -y_cm], [x_cm, y_cm, 0]]``, the
    torque is ``w (K omega_w)`` with ``w = (r M⁺)_3 omega_w`` (the spin) and
    ``K = -m (r M⁺)ᵀ S (r M⁺)`` [N*m*s²/rad²], shape (n, n).

    Parameters
    ----------
    model : OmniModel
        The plant's matrices (``M⁺``, r) and its ``robot.mass`` and ``robot.com_offset``.

    """

    name = 'velocity product'

    def __init__(self, model: OmniModel):
        """Build ``K`` and the spin row from ``model`` (see the class)."""
        super().__init__()
        twist_map = model.wheel_radius * np.array(model.M_pinv)            # r M⁺, (3, n)
        robot = model.params.robot
        x_cm, y_cm = robot.com_offset
        skew = np.array([[0.0, -1.0, -x_cm], [1.0, 0.0, -y_cm], [x_cm, y_cm, 0.0]])
        self._spin = twist_map[2].copy()
        self._product = -robot.mass * twist_map.T @ skew @ twist_map

    def bind(self, layout) -> None:
        """Keep the slice of the wheel speeds."""
        super().bind(layout)
        self._speeds = layout['wheel_speeds']

    def add_force(self, state: np.ndarray, command: np.ndarray, mode: Mode,
                  out: np.ndarray) -> None:
        """Add ``-r (M⁺)ᵀ c(r M⁺ omega_w)`` [N*m] to the wheel speeds' rows."""
        speeds = state[self._speeds]
        # ndarray.dot, not @: the same BLAS products without the operator's dispatch (a
        # sub-step of the general integrator calls this four or five times).
        out[self._speeds] += self._spin.dot(speeds) * self._product.dot(speeds)

    def add_jacobian(self, state: np.ndarray, command: np.ndarray, mode: Mode,
                     out: np.ndarray) -> None:
        """Add ``d/d omega_w [w (K omega_w)] = (K omega_w) spinᵀ + w K`` [N*m*s/rad]."""
        speeds = state[self._speeds]
        rows = self._speeds
        out[rows, rows] += (np.outer(self._product @ speeds, self._spin)
                            + (self._spin @ speeds) * self._product)


class BodyVelocityProduct(Effect):
    """
    The force ``-c(v_r)`` [N, N, N*m] on the body twist's rows (``plant.model: traction``).

    ``c(v_r) = [-m w (v_n + w x_cm), m w (v - w y_cm), m w (x_cm v + y_cm v_n)]`` of
    MODEL_NOTES E3 (:func:`~ssl_omni_control.model.dynamics.velocity_product_body`), with the
    body twist as its own state: Newton-Euler in base_link, ``D v_r' + c(v_r) = F_r``. It does
    no work (``v_rᵀ c = 0``) and adds to no book.

    Parameters
    ----------
    model : OmniModel
        ``robot.mass`` and ``robot.com_offset``.

    """

    name = 'body velocity product'

    def __init__(self, model: OmniModel):
        """Keep m and the CM offset (see the class)."""
        super().__init__()
        robot = model.params.robot
        self.mass = robot.mass
        self.com_offset = tuple(robot.com_offset)

    def bind(self, layout) -> None:
        """Keep the slice of the body twist."""
        super().bind(layout)
        self._twist = layout['body_twist']
        self._rows = np.arange(self._twist.start, self._twist.stop)

    def add_force(self, state: np.ndarray, command: np.ndarray, mode: Mode,
                  out: np.ndarray) -> None:
        """Add ``-c(v_r)`` to the body twist's rows."""
        v, v_n, w = state[self._twist].tolist()
        x_cm, y_cm = self.com_offset
        m = self.mass
        out[self._twist] -= (-m * w * (v_n + w * x_cm), m * w * (v - w * y_cm),
                             m * w * (x_cm * v + y_cm * v_n))

    def add_jacobian(self, state: np.ndarray, command: np.ndarray, mode: Mode,
                     out: np.ndarray) -> None:
        """Add ``-dc/dv_r`` (3 x 3) to the body twist's block."""
        v, v_n, w = state[self._twist].tolist()
        x_cm, y_cm = self.com_offset
        m = self.mass
        rows = self._rows
        out[rows[:, np.newaxis], rows] -= np.array([
            [0.0, -m * w, -m * (v_n + 2.0 * w * x_cm)],
            [m * w, 0.0, m * (v - 2.0 * w * y_cm)],
            [m * w * x_cm, m * w * y_cm, m * (x_cm * v + y_cm * v_n)]])
