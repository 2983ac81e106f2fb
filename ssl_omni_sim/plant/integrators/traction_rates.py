"""
The traction model's law fused: the constants of the sum of its effects in few arrays.

The same law as :class:`~ssl_omni_sim.plant.integrators.rosenbrock.EffectRates` over the
effects :class:`~ssl_omni_sim.plant.effects.TractionDynamics`,
:class:`~ssl_omni_sim.plant.effects.MotorDriver`,
:class:`~ssl_omni_sim.plant.effects.BodyVelocityProduct`,
:class:`~ssl_omni_sim.plant.effects.FloorContact` and optionally
:class:`~ssl_omni_sim.plant.effects.DryFriction`, built from their constants: on the velocity
states ``z = [omega_w; v_r]``, ``z' = L_p z + b_p(u) + Q phi(z) - D⁻¹ c(v_r) - d(omega_w)``
with ``L_p``, ``b_p`` the linear effects of driver mode p, ``phi = [F; Fr]`` the contact
forces mapped by ``Q = M⁻¹ [[-r I, 0], [Mᵀ, Aᵀ]]``, c the velocity product and d the dry
friction. :class:`TractionRates` takes those constants from the effects once; two
implementations evaluate the law on them: the single plant's compiled step
(:mod:`ssl_omni_sim.plant.integrators.traction_kernel`) and the batch's vectorised one
(:mod:`ssl_omni_sim.batch.traction`). Tests prove the first equal to the effect-by-effect sum
and to the second (``test/test_traction.py``, ``test/test_traction_kernel.py``).

The Jacobian is kept and used again while it is still a good linearization: the contact's
``q = tanh(slip / slip_velocity)`` and the dry friction's ``tanh`` have moved by at most
:data:`JACOBIAN_DRIFT` since it was computed, the driver mode is the same, it is at most
:data:`JACOBIAN_AGE` evaluations old and no sub-step was rejected since. ROS2 is a W-method,
second order with any matrix, so this costs no order; the error test guards the rest.
"""

import numpy as np

from ssl_omni_sim.plant.effects.driver import MotorDriver
from ssl_omni_sim.plant.effects.dry_friction import DryFriction
from ssl_omni_sim.plant.effects.floor_contact import FloorContact
from ssl_omni_sim.plant.effects.traction_dynamics import TractionDynamics
from ssl_omni_sim.plant.effects.velocity_product import BodyVelocityProduct
from ssl_omni_sim.plant.system import EffectSum

#: Largest change (2-norm) of q = tanh(slip / slip_velocity), with the dry friction's tanh,
#: over which a Jacobian is reused: its contact slopes 1 - q² are then within 2 * this of
#: the state's.
JACOBIAN_DRIFT = 0.2
#: A Jacobian is recomputed after at most this many evaluations asking for one (the
#: velocity product's part, not stiff, is not watched otherwise).
JACOBIAN_AGE = 20


def fusable(system: EffectSum) -> bool:
    """Return whether ``system`` is the traction model's sum that :class:`TractionRates` knows."""
    kinds = [type(effect) for effect in system.effects]
    expected = [TractionDynamics, MotorDriver, BodyVelocityProduct, FloorContact]
    if kinds[:4] != expected or any(kind is not DryFriction for kind in kinds[4:]):
        return False
    layout = system.layout
    n = system.count
    return (layout['wheel_speeds'], layout['body_twist']) == (slice(0, n), slice(n, n + 3))


class TractionRates:
    """
    The constants of the traction sum's law on ``z = [omega_w; v_r]`` (see the module).

    Parameters
    ----------
    system : EffectSum
        A sum for which :func:`fusable` holds.

    Raises
    ------
    ValueError
        If the sum is not the traction model's.

    """

    def __init__(self, system: EffectSum):
        """Take every constant from the effects (see the class)."""
        if not fusable(system):
            raise ValueError('TractionRates needs the traction sum (traction dynamics, motor '
                             'driver, body velocity product, floor contact, dry friction)')
        self.system = system
        base, driver = system.base, system.driver
        product, contact = system.effects[2], system.effects[3]
        dry = system.effects[4:]
        self.count = n = system.count
        size = n + 3
        inverse = base.inverse_inertia
        self._inverse_wheel = 1.0 / base.wheel_inertia
        self._inverse_body = inverse[n:, n:].copy()
        self._damping = base.damping
        self._driver = driver
        self._gain = driver.gain
        self._resistance = driver.resistance
        self._back_emf = driver.back_emf
        self._mass, self._com = product.mass, product.com_offset
        # The contact: G scaled by 1/σ, so q = tanh(G' z); the wrench map with M⁻¹.
        sigma = contact.slip_velocity
        self._sigma = sigma
        self._scaled_slip_map = contact._slip_map / sigma
        self._accelerations = inverse.dot(contact._wrench_map)
        self._coefficients = contact._coefficients
        # phi = c ∘ N ∘ q: the coefficients c = [mu; -mu_r] folded into the maps of N ∘ q.
        self._scaled_accelerations = self._accelerations * contact._coefficients
        self._dissipation_weights = contact._coefficients * contact._signs * sigma
        self._load_map = contact._load_map
        self._mu = contact.mu
        self._first, self._second = contact._cross_by_force
        self._static_force_map = contact._static_force_map
        twice = contact._twice
        self._loads_map = np.column_stack((contact.static_loads, contact.transfer))[twice]
        self._transfer_twice = contact.transfer[twice]
        # Dry friction, per effect that gives it.
        self._coulomb_torques = [np.broadcast_to(effect.torque, (n,)).astype(float)
                                 for effect in dry]
        self._coulomb_speeds = [effect.coulomb_speed for effect in dry]
        #: The number of velocity states.
        self.size = size
