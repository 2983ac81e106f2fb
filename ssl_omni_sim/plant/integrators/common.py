"""What both integrators return for one step of the plant."""

from typing import List, NamedTuple

import numpy as np

from ssl_omni_sim.plant.linear import LinearMode


class Piece(NamedTuple):
    """
    One piece of a step: an interval in one mode (a sub-step, or part of one at a switch).

    Attributes
    ----------
    duration : float
        Its length [s].
    angle : ndarray, shape (n,)
        Wheel angle increment Δtheta over the piece [rad].
    speeds : ndarray, shape (n,)
        omega_w at its end [rad/s].
    integrals : ndarray, shape (i,)
        Increments of the layout's integral blocks (the energy books first) [J, ...].

    """

    duration: float
    angle: np.ndarray
    speeds: np.ndarray
    integrals: np.ndarray


class StepResult(NamedTuple):
    """
    A step that is not a fast exact step: its pieces and the driver's totals.

    Attributes
    ----------
    speeds : ndarray, shape (n,)
        omega_w at the end of the step [rad/s].
    angle : ndarray, shape (n,)
        Δtheta over the step [rad].
    current_integral : ndarray, shape (n,)
        ``∫ j dt`` of the applied currents [A*s].
    limited : ndarray of bool, shape (n,)
        Wheels voltage-saturated at any time of the step.
    switches : int
        Mode switches located inside the step.
    mode : LinearMode
        The mode at the end of the step.
    pieces : list of Piece
        The pieces in time order.
    extra : ndarray, shape (e,)
        Any further dynamic states (beyond omega_w and theta) at the end of the step.
    rate : ndarray, shape (n,)
        omega_w' at the end of the step, in its last mode [rad/s²] (the body's acceleration,
        for the normal loads).

    """

    speeds: np.ndarray
    angle: np.ndarray
    current_integral: np.ndarray
    limited: np.ndarray
    switches: int
    mode: LinearMode
    pieces: List[Piece]
    extra: np.ndarray
    rate: np.ndarray


#: At most this many located mode switches per step (per sub-step of the general
#: integrator); the rest is then finished in the last mode (a guard that real inputs never
#: reach).
MAX_SWITCHES_PER_STEP = 16
