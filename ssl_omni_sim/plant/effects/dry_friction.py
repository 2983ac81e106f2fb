"""Coulomb (dry) friction in each wheel, regularised by tanh (issue 10; report §7)."""

import math
from typing import Sequence, Union

import numpy as np

from ssl_omni_sim.plant.effects.base import Effect, Mode


class DryFriction(Effect):
    """
    The torque ``-T_c tanh(omega_i / coulomb_speed)`` [N*m] on each wheel.

    ``T_c`` is the dry friction of the motor and the wheel at the wheel's axle (e.g.
    ``N eta T_motor + T_wheel``); ``coulomb_speed`` [rad/s] the width of the regularisation:
    above a few times it the torque is ``-T_c sign(omega_i)``, below it the wheel sticks
    softly. The power ``Σ T_c omega_i tanh(omega_i / coulomb_speed)`` >= 0 [W] goes to the
    ``friction_loss`` book. It is not linear in any mode; its stiffness, ``T_c /
    coulomb_speed``, bounds the general integrator's sub-step (``docs/plant_numerics.md``).

    Parameters
    ----------
    torque : float or sequence of float, shape (n,)
        T_c [N*m] >= 0, one for every wheel or one per wheel.
    coulomb_speed : float
        Regularisation speed [rad/s] > 0.

    Raises
    ------
    ValueError
        If a torque is negative or not finite, or ``coulomb_speed`` is not a finite number > 0.

    """

    name = 'dry friction'

    def __init__(self, torque: Union[float, Sequence[float]], coulomb_speed: float):
        """Check and keep T_c and the regularisation speed (see the class)."""
        super().__init__()
        torques = np.array(torque, dtype=float)
        if torques.ndim > 1 or not np.all(np.isfinite(torques)) or np.any(torques < 0.0):
            raise ValueError(f'dry friction torque must be finite numbers >= 0 N*m (one, or '
                             f'one per wheel), got {torque!r}')
        if not (isinstance(coulomb_speed, (int, float)) and math.isfinite(coulomb_speed)
                and coulomb_speed > 0.0):
            raise ValueError(f'coulomb_speed must be a finite number > 0 rad/s, got '
                             f'{coulomb_speed!r}')
        self.torque = torques
        self.coulomb_speed = float(coulomb_speed)
        self.stiffness = float(np.max(torques)) / self.coulomb_speed if torques.size else 0.0

    def bind(self, layout) -> None:
        """Keep the slices of the wheel speeds and the friction book; check T_c's length."""
        super().bind(layout)
        self._speeds = layout['wheel_speeds']
        self._rows = np.arange(self._speeds.start, self._speeds.stop)
        self._friction = layout['friction_loss'].start
        count = self._speeds.stop - self._speeds.start
        if self.torque.ndim == 1 and self.torque.shape != (count,):
            raise ValueError(f'dry friction torque must have one value per wheel ({count}), '
                             f'got {self.torque.size}')
        self._torque = (self.torque if self.torque.ndim == 0
                        else self.torque.reshape(count, 1))

    def _torques(self, speeds: np.ndarray) -> np.ndarray:
        torque = self._torque if speeds.ndim == 2 else self.torque
        return torque * np.tanh(speeds / self.coulomb_speed)

    def add_force(self, state: np.ndarray, command: np.ndarray, mode: Mode,
                  out: np.ndarray) -> None:
        """Add ``-T_c tanh(omega_i / coulomb_speed)`` [N*m] to the wheel speeds' rows."""
        out[self._speeds] -= self._torques(state[self._speeds])

    def add_jacobian(self, state: np.ndarray, command: np.ndarray, mode: Mode,
                     out: np.ndarray) -> None:
        """Add ``-T_c (1 - tanh²(omega_i / c)) / c`` [N*m*s/rad] on the speeds' diagonal."""
        rows = self._rows
        slope = np.tanh(state[self._speeds] / self.coulomb_speed)
        out[rows, rows] -= self.torque * (1.0 - slope * slope) / self.coulomb_speed

    def add_integrands(self, state: np.ndarray, command: np.ndarray, mode: Mode,
                       out: np.ndarray) -> None:
        """Add the dissipated power ``Σ T_c omega_i tanh(omega_i / c)`` [W] to the book."""
        speeds = state[self._speeds]
        out[self._friction] += (speeds * self._torques(speeds)).sum(axis=0)
