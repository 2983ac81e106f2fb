"""
The effects a plant is the sum of, one module each (see ``docs/plant_numerics.md``).

=========================== ========================================= ===============
effect                      term                                      linear per mode
=========================== ========================================= ===============
:class:`WheelDynamics`      eq. (21): ``H_j``, ``C_j``, ``theta' = w`` yes (the base)
:class:`MotorDriver`        ``k_j j``, current and voltage limits     yes
:class:`VelocityProduct`    MODEL_NOTES E3 (``rigid_body``)           no
:class:`DryFriction`        ``-T_c tanh(w / coulomb_speed)``          no
=========================== ========================================= ===============

:func:`plant_effects` gives the effects of a configuration; a plant with more is
``OmniPlant(params, effects=[DryFriction(0.01, 0.1)])``.
"""

from typing import Tuple

from ssl_omni_control.model.dynamics import OmniModel
from ssl_omni_sim.plant.effects.base import AffineGuards, Effect, LinearPart, Mode
from ssl_omni_sim.plant.effects.driver import DriverMode, MotorDriver
from ssl_omni_sim.plant.effects.dry_friction import DryFriction
from ssl_omni_sim.plant.effects.velocity_product import VelocityProduct
from ssl_omni_sim.plant.effects.wheel_dynamics import WheelDynamics

__all__ = ['AffineGuards', 'DriverMode', 'DryFriction', 'Effect', 'LinearPart', 'Mode',
           'MotorDriver', 'plant_effects', 'VelocityProduct', 'WheelDynamics']


def plant_effects(model: OmniModel) -> Tuple[WheelDynamics, MotorDriver, Tuple[Effect, ...]]:
    """
    Return (base dynamics, driver, further effects) of ``model.params.plant``.

    ``plant.driver`` selects the driver's voltage limit; ``plant.model: rigid_body`` adds the
    :class:`VelocityProduct`.
    """
    params = model.params
    base = WheelDynamics(model)
    driver = MotorDriver(params.motor, model.k_j, model.wheel_count,
                         voltage_limited=params.plant.driver == 'voltage_limited')
    further = (VelocityProduct(model),) if params.plant.model == 'rigid_body' else ()
    return base, driver, further
