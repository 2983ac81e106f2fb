"""
The base dynamics of ``plant.model: traction``: wheels and body, each with its own inertia.

The wheels and the body are coupled only through the floor's contact forces
(:class:`~ssl_omni_sim.plant.effects.floor_contact.FloorContact`); this effect holds their
inertias and the wheels' viscous friction, the latter as every base dynamics has it
(:class:`~ssl_omni_sim.plant.effects.wheel_dynamics.ViscousWheels`; issue 10,
docs/plant_numerics.md).
"""

from typing import Sequence

import numpy as np

from ssl_omni_control.model.dynamics import OmniModel
from ssl_omni_sim.plant.effects.wheel_dynamics import ViscousWheels
from ssl_omni_sim.plant.layout import StateBlock, StateKind


class TractionDynamics(ViscousWheels):
    """
    ``J_eq omega_i' = -B_eq omega_i + Σ tau``, ``D v_r' = Σ F_r``, ``theta' = omega_w``.

    ============== ========= ============================================== =========
    block          kind      what it is                                     unit
    ============== ========= ============================================== =========
    wheel_speeds   VELOCITY  omega_w, each wheel's spin                     rad/s
    body_twist     VELOCITY  v_r = [v, v_n, omega] of base_link, in         m/s, m/s,
                             base_link (its own states: not r M⁺ omega_w)   rad/s
    wheel_angles   COORDINATE theta                                         rad
    friction_loss  INTEGRAL  ``∫ B_eq |omega_w|² dt``                       J
    ============== ========= ============================================== =========

    The inertia is block diagonal: ``J_eq I`` for the wheels (motor and wheel spin, eq. 20)
    and ``D`` for the body (eqs. 10-11, the CM offset included; the wheels' mass is part of
    the body's m). With no slip, ``½ J_eq |omega_w|² + ½ v_rᵀ D v_r`` is the kinetic energy
    ``½ omega_wᵀ H_j omega_w`` of eq. (21). Generalized forces: torques [N*m] on the wheel
    rows, ``[F_x, F_y, tau]`` [N, N, N*m] at the reference point, in base_link, on the body
    rows. Not linear per mode in the sense of :class:`~ssl_omni_sim.plant.effects.base.
    LinearPart` (which acts on the wheels alone): the plant integrates it with the
    Rosenbrock integrator.

    Parameters
    ----------
    model : OmniModel
        ``J_eq``, ``B_eq`` (eqs. 17-20) and ``D`` of the plant's configuration.

    """

    name = 'traction dynamics'

    def __init__(self, model: OmniModel):
        """Take ``J_eq``, ``B_eq`` and ``D`` from ``model`` (see the class)."""
        super().__init__()
        self.count = n = model.wheel_count
        self.wheel_inertia = model.J_eq
        self.body_inertia = np.array(model.D)
        self.damping = model.B_eq
        self.inertia = np.zeros((n + 3, n + 3))
        self.inertia[:n, :n] = self.wheel_inertia * np.eye(n)
        self.inertia[n:, n:] = self.body_inertia
        self.inverse_inertia = np.zeros((n + 3, n + 3))
        self.inverse_inertia[:n, :n] = np.eye(n) / self.wheel_inertia
        self.inverse_inertia[n:, n:] = np.linalg.inv(self.body_inertia)

    def state_blocks(self) -> Sequence[StateBlock]:
        """Return ``wheel_speeds`` (n), ``body_twist`` (3), ``wheel_angles`` (n), the book."""
        n = self.count
        return (StateBlock('wheel_speeds', n, StateKind.VELOCITY, 'rad/s'),
                StateBlock('body_twist', 3, StateKind.VELOCITY, 'm/s, m/s, rad/s'),
                StateBlock('wheel_angles', n, StateKind.COORDINATE, 'rad'),
                StateBlock('friction_loss', 1, StateKind.INTEGRAL, 'J'))

    def kinetic_energy(self, speeds: np.ndarray, twist: np.ndarray) -> float:
        """Return ``½ J_eq |omega_w|² + ½ v_rᵀ D v_r`` [J]."""
        speeds, twist = np.asarray(speeds, dtype=float), np.asarray(twist, dtype=float)
        return 0.5 * float(self.wheel_inertia * speeds.dot(speeds)
                           + twist.dot(self.body_inertia.dot(twist)))
