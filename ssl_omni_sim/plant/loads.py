"""
Normal loads of the no-slip plant models (``seed``, ``rigid_body``): what their own motion asks.

These models have no floor: their wheels never slip, so the slip is zero. The loads they
report are :class:`~ssl_omni_control.model.floor.FloorModel`'s least-norm loads
``N = N_0 + T F_h`` of the horizontal force their own equations give the body,
``F_h = (D v_r' + c(v_r))_{x, y}`` with ``v_r = r M⁺ omega_w`` and ``v_r' = r M⁺ omega_w'``
(c, the velocity product of MODEL_NOTES E3, for ``rigid_body`` only: ``seed`` leaves it out
of its dynamics, eq. 25). A negative load is clamped at zero and counted, as in ``traction``.
"""

from typing import Tuple

import numpy as np

from ssl_omni_control.model.dynamics import OmniModel
from ssl_omni_control.model.floor import FloorModel


class RigidBodyLoads:
    """
    The loads of a no-slip model from its wheel speeds and accelerations (see the module).

    Parameters
    ----------
    model : OmniModel
        The plant's matrices and ``params.floor``.
    velocity_product : bool
        Include c(v_r) in the body's force (``rigid_body``).

    """

    def __init__(self, model: OmniModel, velocity_product: bool):
        """Build the load map of the wheel accelerations (see the class)."""
        floor = FloorModel(model)
        robot = model.params.robot
        self.static_loads = np.array(floor.static_loads)
        self.transfer = np.array(floor.transfer)
        self._twist_map = model.wheel_radius * np.array(model.M_pinv)        # (3, n)
        force_rows = np.array(model.D)[:2] @ self._twist_map               # F_h = this @ w'
        #: dN / d omega_w' [N*s²/rad], shape (n, n).
        self.acceleration_map = self.transfer @ force_rows
        self._velocity_product = velocity_product
        self._mass, self._com = robot.mass, tuple(robot.com_offset)
        self._zeros = np.zeros(model.wheel_count)

    def loads(self, speeds: np.ndarray, rates: np.ndarray) -> Tuple[np.ndarray, int]:
        """Return (loads N [N] clamped at zero, the number clamped) of omega_w and omega_w'."""
        loads = self.static_loads + self.acceleration_map.dot(rates)
        if self._velocity_product:
            v, v_n, w = self._twist_map.dot(speeds).tolist()
            x_cm, y_cm = self._com
            m = self._mass
            loads += self.transfer.dot((-m * w * (v_n + w * x_cm), m * w * (v - w * y_cm)))
        if min(loads.tolist()) < 0.0:
            return clamp_loads(loads)
        loads.setflags(write=False)
        return loads, 0


def clamp_loads(loads: np.ndarray) -> Tuple[np.ndarray, int]:
    """Return (``loads`` with the negative ones set to zero, how many were), read-only."""
    lifted = int(np.count_nonzero(loads < 0.0))
    if lifted:
        loads = np.maximum(loads, 0.0)
    loads.setflags(write=False)
    return loads, lifted
