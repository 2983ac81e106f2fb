"""The base dynamics of every plant model: the inertia and viscous friction of eq. (21)."""

from typing import Sequence

import numpy as np

from ssl_omni_control.model.dynamics import OmniModel
from ssl_omni_sim.plant.effects.base import Effect, LinearPart, Mode
from ssl_omni_sim.plant.layout import StateBlock, StateKind


class ViscousWheels(Effect):
    """
    What every base dynamics does with the wheels: ``-B_eq omega_w``, ``theta' = omega_w``.

    The viscous friction of motors and wheels (eqs. 17-20) on the ``wheel_speeds`` rows, the
    angles' rates, and the friction power ``B_eq |omega_w|²`` [W] on the ``friction_loss``
    book; a subclass sets ``count`` and ``damping`` (B_eq) and declares those blocks.
    """

    def bind(self, layout) -> None:
        """Keep the slices of the wheel speeds, angles and the friction book."""
        super().bind(layout)
        self._speeds, self._angles = layout['wheel_speeds'], layout['wheel_angles']
        self._friction = layout['friction_loss'].start
        rows = np.arange(self.count)
        self._speed_rows = rows + self._speeds.start
        self._angle_rows = rows + self._angles.start

    def add_force(self, state: np.ndarray, command: np.ndarray, mode: Mode,
                  out: np.ndarray) -> None:
        """Add ``-B_eq omega_w`` [N*m] to the speeds' rows and ``omega_w`` to the angles'."""
        speeds = state[self._speeds]
        out[self._speeds] -= self.damping * speeds
        out[self._angles] += speeds

    def add_jacobian(self, state: np.ndarray, command: np.ndarray, mode: Mode,
                     out: np.ndarray) -> None:
        """Add ``-B_eq`` on the speeds' diagonal and ``d theta' / d omega = I``."""
        out[self._speed_rows, self._speed_rows] -= self.damping
        out[self._angle_rows, self._speed_rows] += 1.0

    def add_integrands(self, state: np.ndarray, command: np.ndarray, mode: Mode,
                       out: np.ndarray) -> None:
        """Add the viscous friction power ``B_eq |omega_w|²`` [W] to ``friction_loss``."""
        speeds = state[self._speeds]
        out[self._friction] += self.damping * (speeds * speeds).sum(axis=0)


class WheelDynamics(ViscousWheels):
    """
    ``H_j omega_w' = -C_j omega_w + sum of torques``, ``theta' = omega_w`` (eq. 21).

    ``H_j = H_r + J_eq I`` (eqs. 12, 20) is the inertia the wheels see, the robot's body
    included; ``C_j = B_eq I`` the viscous friction of motors and wheels (eqs. 17-20). The
    effect owns the states ``wheel_speeds`` omega_w [rad/s], ``wheel_angles`` theta [rad] and
    the book ``friction_loss`` [J] (``B_eq |omega_w|²`` [W]); its torque is linear, the same
    in every mode. The plant maps every effect's torque through :attr:`inverse_inertia`.

    Parameters
    ----------
    model : OmniModel
        The matrices of the plant's configuration (``H_j``, ``B_eq``).

    """

    name = 'wheel dynamics'

    def __init__(self, model: OmniModel):
        """Take ``H_j`` and ``B_eq`` from ``model`` (see the class)."""
        super().__init__()
        self.count = n = model.wheel_count
        self.inertia = np.array(model.H_j)
        self.inverse_inertia = np.linalg.inv(self.inertia)
        self.damping = model.B_eq
        friction = np.zeros((2 * n, 2 * n))
        friction[:n, :n] = self.damping * np.eye(n)
        self._linear = LinearPart(damping=np.full(n, self.damping), gain=0.0,
                                  scale=np.zeros(n), offset=np.zeros(n),
                                  powers=(('friction_loss', friction),))

    def state_blocks(self) -> Sequence[StateBlock]:
        """Return ``wheel_speeds``, ``wheel_angles`` (n each) and ``friction_loss``."""
        n = self.count
        return (StateBlock('wheel_speeds', n, StateKind.VELOCITY, 'rad/s'),
                StateBlock('wheel_angles', n, StateKind.COORDINATE, 'rad'),
                StateBlock('friction_loss', 1, StateKind.INTEGRAL, 'J'))

    def linear_part(self, mode: Mode) -> LinearPart:
        """Return ``damping = B_eq`` per wheel, no input, the friction power's form."""
        return self._linear

    def kinetic_energy(self, speeds: np.ndarray) -> float:
        """Return ``½ omega_wᵀ H_j omega_w`` = ``½ v_rᵀ D v_r + ½ J_eq |omega_w|²`` [J]."""
        return 0.5 * float(speeds @ self.inertia @ speeds)
