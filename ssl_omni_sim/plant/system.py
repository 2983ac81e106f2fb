"""
The plant's right-hand side as a sum of effects on one state layout (no ROS; numpy).

``x' = f(x, u)`` with ``f = M⁻¹ Σ_e F_e(x, u)`` on the VELOCITY rows (M the base dynamics'
inertia, ``F_e`` the effects' torques) and ``Σ_e F_e`` on the others. The mode of the sum is
the tuple of its modal effects' modes. See ``docs/plant_numerics.md``.
"""

from typing import Dict, Hashable, Sequence, Tuple

import numpy as np

from ssl_omni_sim.plant.effects.base import Effect
from ssl_omni_sim.plant.effects.driver import MotorDriver
from ssl_omni_sim.plant.effects.wheel_dynamics import WheelDynamics
from ssl_omni_sim.plant.layout import StateBlock, StateKind, StateLayout
from ssl_omni_sim.plant.linear import LinearMode

#: The energy books of every plant, in the order of :class:`PlantSample`'s fields.
BOOKS = ('electrical_energy', 'copper_loss', 'friction_loss')


class EffectSum:
    """
    The sum of a plant's effects: layout, right-hand side, modes and guards.

    Parameters
    ----------
    base : WheelDynamics or TractionDynamics
        The base dynamics: the wheel states (and for ``traction`` the body twist) and the
        inertia every generalized force acts through.
    driver : MotorDriver
        The motor driver, the plant's input.
    effects : sequence of Effect
        Every further effect (the velocity product of ``rigid_body``, dry friction, ...).

    Raises
    ------
    ValueError
        If the effects' state blocks conflict, an effect adds a VELOCITY block the base
        dynamics has no inertia for, or an effect is not an :class:`Effect`.

    """

    def __init__(self, base: WheelDynamics, driver: MotorDriver,
                 effects: Sequence[Effect] = ()):
        """Lay out the states of every effect and bind them (see the class)."""
        for effect in effects:
            if not isinstance(effect, Effect):
                raise ValueError(f'effects must be Effect instances, got {effect!r}')
        self.base, self.driver = base, driver
        self.effects: Tuple[Effect, ...] = (base, driver, *effects)
        books = [StateBlock(name, 1, StateKind.INTEGRAL, 'J') for name in BOOKS]
        self.layout = StateLayout(books + [block for effect in self.effects
                                           for block in effect.state_blocks()])
        velocity = self.layout.velocity
        if velocity.stop - velocity.start != base.inverse_inertia.shape[0]:
            raise ValueError(f'the VELOCITY blocks ({velocity.stop - velocity.start} states) '
                             f'must be those the base dynamics has an inertia for '
                             f'({base.inverse_inertia.shape[0]}): a new velocity state needs '
                             'a base dynamics with its inertia')
        for effect in self.effects:
            effect.bind(self.layout)
        self.count = base.count
        self.modal_effects = tuple(effect for effect in self.effects if effect.modal)
        self._mode_slots = {id(effect): (self.modal_effects.index(effect) if effect.modal
                                         else None) for effect in self.effects}
        initial = self.initial_mode()
        self.linear_effects = tuple(effect for effect in self.effects
                                    if effect.linear_part(self.effect_mode(effect, initial))
                                    is not None)
        self.nonlinear_effects = tuple(effect for effect in self.effects
                                       if effect not in self.linear_effects)
        #: Every effect is linear per mode: the exact integrator applies.
        self.linear = not self.nonlinear_effects
        self.stiffness = float(sum(effect.stiffness for effect in self.nonlinear_effects))
        self.integral_names = tuple(block.name for block in self.layout.blocks
                                    if block.kind == StateKind.INTEGRAL)
        tolerances = [np.full(effect.guards(self.layout.zeros(), np.zeros(self.count),
                                            effect.initial_mode()).shape,
                              effect.guard_tolerance()) for effect in self.modal_effects]
        self.guard_tolerance = np.concatenate(tolerances) if tolerances else np.zeros(0)
        self._guard_offsets = np.cumsum([0] + [len(tolerance) for tolerance in tolerances])
        self._linear_modes: Dict[Hashable, LinearMode] = {}

    # -- modes -----------------------------------------------------------------------------

    def initial_mode(self) -> Tuple:
        """Return the mode at rest with no command (one entry per modal effect)."""
        return tuple(effect.initial_mode() for effect in self.modal_effects)

    def classify(self, state: np.ndarray, command: np.ndarray) -> Tuple:
        """Return the mode of ``state`` under ``command`` [A]."""
        return tuple(effect.classify(state, command) for effect in self.modal_effects)

    def effect_mode(self, effect: Effect, mode: Tuple):
        """Return ``effect``'s own mode in the sum's ``mode`` (None if it is not modal)."""
        slot = self._mode_slots[id(effect)]
        return None if slot is None else mode[slot]

    def linear_mode(self, mode: Tuple) -> LinearMode:
        """Return the (cached) :class:`LinearMode` of the linear effects in ``mode``."""
        linear = self._linear_modes.get(mode)
        if linear is None:
            driver_mode = self.effect_mode(self.driver, mode)
            parts = [effect.linear_part(self.effect_mode(effect, mode))
                     for effect in self.linear_effects]
            pattern = self.driver.pattern(driver_mode)
            guards = (self.driver.affine_guards(driver_mode) if self.driver.modal else None)
            linear = LinearMode(mode, self.base.inertia, self.base.inverse_inertia, parts,
                                self.integral_names, pattern.saturated, pattern.emf_current,
                                guards)
            self._linear_modes[mode] = linear
        return linear

    # -- the right-hand side ---------------------------------------------------------------

    def forces(self, effects: Sequence[Effect], state: np.ndarray, command: np.ndarray,
               mode: Tuple) -> np.ndarray:
        """Return ``Σ F_e`` of ``effects`` on the dynamic rows, shape (m,) or (m, k)."""
        out = np.zeros((self.layout.dynamic.stop,) + state.shape[1:])
        for effect in effects:
            effect.add_force(state, command, self.effect_mode(effect, mode), out)
        return out

    def accelerate(self, forces: np.ndarray) -> np.ndarray:
        """Return the dynamic rates of ``forces``: ``M⁻¹`` applied to the VELOCITY rows."""
        velocity = self.layout.velocity
        forces[velocity] = self.base.inverse_inertia.dot(forces[velocity])
        return forces

    def integrands(self, state: np.ndarray, command: np.ndarray, mode: Tuple) -> np.ndarray:
        """Return the rates of the integral blocks, shape (i,) or (i, k)."""
        out = np.zeros((self.layout.size,) + state.shape[1:])
        for effect in self.effects:
            effect.add_integrands(state, command, self.effect_mode(effect, mode), out)
        return out[self.layout.integral]

    def rate(self, state: np.ndarray, command: np.ndarray, mode: Tuple) -> np.ndarray:
        """
        Return ``x' = f(x, u)`` of the whole layout in ``mode``, shape (size,).

        Parameters
        ----------
        state : ndarray, shape (size,)
            A state of :attr:`layout`.
        command : ndarray, shape (n,)
            The clamped current command [A].
        mode : tuple
            The mode (see :meth:`classify`).

        """
        rate = np.empty(self.layout.size)
        dynamic = self.layout.dynamic
        rate[dynamic] = self.accelerate(self.forces(self.effects, state, command, mode))
        rate[self.layout.integral] = self.integrands(state, command, mode)
        return rate

    # -- guards ----------------------------------------------------------------------------

    def guards(self, state: np.ndarray, command: np.ndarray, mode: Tuple) -> np.ndarray:
        """Return every modal effect's guards, concatenated: ``> 0`` inside ``mode``."""
        if len(self.modal_effects) == 1:
            return self.modal_effects[0].guards(state, command, mode[0])
        return np.concatenate([effect.guards(state, command, mode[slot])
                               for slot, effect in enumerate(self.modal_effects)])

    def guard_rates(self, rate: np.ndarray, command: np.ndarray, mode: Tuple) -> np.ndarray:
        """Return d/dt of :meth:`guards` given the state's rate ``rate``."""
        if len(self.modal_effects) == 1:
            return self.modal_effects[0].guard_rates(rate, command, mode[0])
        return np.concatenate([effect.guard_rates(rate, command, mode[slot])
                               for slot, effect in enumerate(self.modal_effects)])

    def after_crossing(self, state: np.ndarray, command: np.ndarray, mode: Tuple,
                       guard: int) -> Tuple:
        """Return the mode after guard ``guard`` (an index of :meth:`guards`) crossed zero."""
        slot = int(np.searchsorted(self._guard_offsets, guard, side='right')) - 1
        effect = self.modal_effects[slot]
        modes = list(self.classify(state, command))
        modes[slot] = effect.after_crossing(state, command, mode[slot],
                                            guard - int(self._guard_offsets[slot]))
        return tuple(modes)
