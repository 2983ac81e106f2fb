"""
What an effect of the plant is: one term of its right-hand side (no ROS; numpy).

The plant integrates ``x' = f(x, u)`` on a :class:`~ssl_omni_sim.plant.layout.StateLayout`
with f a sum of effects. An effect adds, on the state's rows,

* a generalized force on the VELOCITY blocks (a torque [N*m] on ``wheel_speeds``), which the
  base dynamics maps to accelerations with its inverse inertia (eq. 21: ``H_j omega' =
  sum of torques``);
* a rate on the COORDINATE blocks (``theta' = omega``) and on the INTEGRAL blocks (the powers
  [W] of the energy books);
* for the Rosenbrock integrator, the Jacobian of its force and rates on the dynamic states
  (:meth:`Effect.add_jacobian`).

An effect may have per-wheel *modes* (the motor driver: current-driven or voltage-saturated);
it then gives its guards, the signed distances to the mode boundaries, and what each crossing
switches to. Within a mode an effect may be *linear*: it then gives its :class:`LinearPart`,
which the integrators treat exactly. See ``docs/plant_numerics.md``.
"""

from typing import Hashable, NamedTuple, Optional, Sequence, Tuple

import numpy as np

from ssl_omni_sim.plant.layout import StateBlock, StateLayout

#: An effect's mode: a tuple of per-wheel codes for a modal effect, None for the others.
Mode = Optional[Tuple[Hashable, ...]]


class LinearPart(NamedTuple):
    """
    An effect's torque on the wheels in one mode, affine and wheel by wheel.

    ``tau_i = -damping_i omega_i + gain (scale_i u_i + offset_i)`` [N*m], i = 1..n, with u the
    command [A]; ``u_p = scale u + offset`` is the effective input [A] of the mode. The powers
    into the energy books are quadratic forms of ``z = [omega; u_p]``.

    Attributes
    ----------
    damping : ndarray, shape (n,)
        ``-d tau_i / d omega_i`` [N*m*s/rad].
    gain : float
        Torque per ampere of effective input [N*m/A] (0 for an effect without input).
    scale : ndarray, shape (n,)
        Factor of the command in the effective input (1 or 0).
    offset : ndarray, shape (n,)
        Constant part of the effective input [A].
    powers : tuple of (str, ndarray of shape (2n, 2n))
        ``(integral block, Q)``: the effect adds ``zᵀ Q z`` [W] to that block's rate.

    """

    damping: np.ndarray
    gain: float
    scale: np.ndarray
    offset: np.ndarray
    powers: Tuple[Tuple[str, np.ndarray], ...] = ()


class AffineGuards(NamedTuple):
    """
    Guards affine in one wheel's speed and command: ``g_k = slope_k d_w + constant_k``.

    ``w = wheel[k]`` and ``d = omega + input_factor u`` [rad/s]; ``g_k > 0`` inside the mode.
    """

    slope: np.ndarray
    wheel: np.ndarray
    constant: np.ndarray
    input_factor: float


class Effect:
    """
    One term of the plant's right-hand side (see the module).

    A subclass overrides :meth:`add_force` and, as it needs, :meth:`state_blocks`,
    :meth:`add_integrands` and :meth:`linear_part`; a modal effect sets :attr:`modal` and
    overrides the mode methods. Before use an effect is bound to the plant's layout
    (:meth:`bind`); its methods then take state vectors of that layout.

    States and outputs
        ``state`` is a layout vector, shape (size,), or several as columns, shape (size, k);
        an effect reads only its dynamic rows (VELOCITY and COORDINATE) in :meth:`add_force`.
        ``command`` is the clamped current command [A], shape (n,). ``out`` has the shape of
        ``state``; the effect adds to it and never overwrites it.
    """

    #: Name used in messages.
    name = 'effect'
    #: Whether the effect has per-wheel modes (then it implements the mode methods).
    modal = False
    #: Bound on ``|d tau_i / d omega_i|`` [N*m*s/rad] of a torque that is not linear per
    #: mode: the general integrator keeps its sub-step stable for it.
    stiffness = 0.0

    def __init__(self):
        """Start unbound (see :meth:`bind`)."""
        self.layout: Optional[StateLayout] = None

    def state_blocks(self) -> Sequence[StateBlock]:
        """Return the state blocks this effect needs (shared by name with other effects)."""
        return ()

    def bind(self, layout: StateLayout) -> None:
        """Bind the effect to the plant's layout; a subclass keeps the slices it needs."""
        self.layout = layout

    def add_force(self, state: np.ndarray, command: np.ndarray, mode: Mode,
                  out: np.ndarray) -> None:
        """Add the generalized force and the coordinate rates to ``out`` (dynamic rows)."""
        raise NotImplementedError

    def add_integrands(self, state: np.ndarray, command: np.ndarray, mode: Mode,
                       out: np.ndarray) -> None:
        """Add the rates of integral blocks [e.g. W] to ``out`` (integral rows); none here."""

    def add_jacobian(self, state: np.ndarray, command: np.ndarray, mode: Mode,
                     out: np.ndarray) -> None:
        """
        Add ``d(force and coordinate rates) / d(dynamic states)`` to ``out``, shape (m, m).

        ``state`` is a 1-D layout vector; ``out`` has the rows and columns of the dynamic
        states (VELOCITY and COORDINATE). The Rosenbrock integrator uses it for its
        linearly implicit stages; an effect that adds none leaves its part out of the
        Jacobian, which keeps that integrator's order (a W-method) but not its stability for
        a stiff term. None here.
        """

    def add_force_and_jacobian(self, state: np.ndarray, command: np.ndarray, mode: Mode,
                               force: np.ndarray, jacobian: np.ndarray) -> None:
        """Add the force (:meth:`add_force`) and the Jacobian (:meth:`add_jacobian`) at once."""
        self.add_force(state, command, mode, force)
        self.add_jacobian(state, command, mode, jacobian)

    def linear_part(self, mode: Mode) -> Optional[LinearPart]:
        """Return the effect's :class:`LinearPart` in ``mode``, or None if it has none."""
        return None

    # -- modal effects -------------------------------------------------------------------

    def initial_mode(self) -> Mode:
        """Return the mode of a wheel at rest with no command (None: not modal)."""
        return None

    def classify(self, state: np.ndarray, command: np.ndarray) -> Mode:
        """Return the mode the state is in under ``command``."""
        return None

    def guards(self, state: np.ndarray, command: np.ndarray, mode: Mode) -> np.ndarray:
        """Return the guards, shape (g,) (or (g, k)): ``> 0`` while inside ``mode``."""
        raise NotImplementedError

    def guard_rates(self, rate: np.ndarray, command: np.ndarray, mode: Mode) -> np.ndarray:
        """Return d/dt of :meth:`guards` given the state's rate ``rate``, shape (g,)."""
        raise NotImplementedError

    def guard_tolerance(self) -> float:
        """Return how far past a boundary [guard units] a guard must be to count as crossed."""
        raise NotImplementedError

    def after_crossing(self, state: np.ndarray, command: np.ndarray, mode: Mode,
                       guard: int) -> Mode:
        """Return the mode after ``guard`` of ``mode`` crossed zero at ``state``."""
        raise NotImplementedError

    def affine_guards(self, mode: Mode) -> Optional[AffineGuards]:
        """Return the guards of ``mode`` in affine form if they have one (the exact path)."""
        return None
