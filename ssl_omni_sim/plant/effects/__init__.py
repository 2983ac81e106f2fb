"""
The effects a plant is the sum of, one module each (see ``docs/plant_numerics.md``).

=============================== ======================================= ===============
effect                          term                                    linear per mode
=============================== ======================================= ===============
:class:`WheelDynamics`          eq. (21): ``H_j``, ``C_j``, ``theta' = w`` yes (the base)
:class:`TractionDynamics`       wheels ``J_eq``, body ``D``, ``B_eq``    no (the base of
                                                                        ``traction``)
:class:`MotorDriver`            ``k_j j``, current and voltage limits   yes
:class:`VelocityProduct`        MODEL_NOTES E3 (``rigid_body``)         no
:class:`BodyVelocityProduct`    ``-c(v_r)`` on the body (``traction``)  no
:class:`FloorContact`           slip, contact forces, normal loads      no
:class:`DryFriction`            ``-T_c tanh(w / coulomb_speed)``        no
=============================== ======================================= ===============

:func:`plant_effects` gives the effects of a configuration; a plant with more is
``OmniPlant(params, effects=[DryFriction(0.01, 0.1)])``.
"""

from typing import Tuple

from ssl_omni_control.model.dynamics import OmniModel
from ssl_omni_sim.plant.effects.base import AffineGuards, Effect, LinearPart, Mode
from ssl_omni_sim.plant.effects.driver import DriverMode, MotorDriver
from ssl_omni_sim.plant.effects.dry_friction import DryFriction
from ssl_omni_sim.plant.effects.floor_contact import ContactError, ContactState, FloorContact
from ssl_omni_sim.plant.effects.traction_dynamics import TractionDynamics
from ssl_omni_sim.plant.effects.velocity_product import BodyVelocityProduct, VelocityProduct
from ssl_omni_sim.plant.effects.wheel_dynamics import WheelDynamics

__all__ = ['AffineGuards', 'BodyVelocityProduct', 'ContactError', 'ContactState',
           'coulomb_torque', 'DriverMode', 'DryFriction', 'Effect', 'FloorContact',
           'LinearPart', 'Mode', 'MotorDriver', 'plant_effects', 'TractionDynamics',
           'VelocityProduct', 'WheelDynamics']


def coulomb_torque(model: OmniModel) -> float:
    """Return ``T_c = N eta motor.coulomb_friction + wheel.coulomb_friction`` [N*m]."""
    motor, wheel = model.params.motor, model.params.wheel
    return (motor.gear_ratio * motor.gear_efficiency * motor.coulomb_friction
            + wheel.coulomb_friction)


def plant_effects(model: OmniModel) -> Tuple[Effect, MotorDriver, Tuple[Effect, ...]]:
    """
    Return (base dynamics, driver, further effects) of ``model.params.plant``.

    ``plant.driver`` selects the driver's voltage limit. ``plant.model``: ``seed`` is eq.
    (21) with the driver; ``rigid_body`` adds the :class:`VelocityProduct`; ``traction`` has
    the body twist as its own states (:class:`TractionDynamics`), the
    :class:`BodyVelocityProduct` and the :class:`FloorContact`. Every model takes the
    :class:`DryFriction` of :func:`coulomb_torque` and ``plant.coulomb_speed`` when
    ``T_c > 0`` (with ``T_c = 0`` it is left out: ``seed`` keeps the exact integrator).
    """
    params = model.params
    driver = MotorDriver(params.motor, model.k_j, model.wheel_count,
                         voltage_limited=params.plant.driver == 'voltage_limited')
    further: Tuple[Effect, ...] = ()
    if params.plant.model == 'traction':
        base: Effect = TractionDynamics(model)
        further = (BodyVelocityProduct(model), FloorContact(model))
    else:
        base = WheelDynamics(model)
        if params.plant.model == 'rigid_body':
            further = (VelocityProduct(model),)
    torque = coulomb_torque(model)
    if torque > 0.0:
        further += (DryFriction(torque, params.plant.coulomb_speed),)
    return base, driver, further
