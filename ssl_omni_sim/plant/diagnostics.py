"""
What the plant node reports about the floor: slip, normal loads and lifted wheels (no ROS).

:class:`FloorWindow` gathers the samples of one diagnostics window (the node publishes once a
second) and :meth:`FloorWindow.report` turns them into a level, a message and key-value
pairs; the node only copies them into a ``diagnostic_msgs/DiagnosticArray``.
"""

import enum
from typing import Dict, NamedTuple, Optional

import numpy as np

#: A wheel counts as slipping once its slip speed passes this many ``floor.slip_velocity``
#: (the contact force is then tanh(5) = 99.99 % of mu N: the wheel spins or skids).
SLIP_FACTOR = 5.0


class Level(enum.IntEnum):
    """The report's level, with diagnostic_msgs/DiagnosticStatus's values."""

    OK = 0
    WARN = 1


class FloorReport(NamedTuple):
    """One window's report: its level, a one-line message and its values as text."""

    level: Level
    message: str
    values: Dict[str, str]


class FloorWindow:
    """
    Slip and loads of the samples since the last report, and lift-off since the start.

    Parameters
    ----------
    wheel_count : int
        n.
    slip_velocity : float
        ``floor.slip_velocity`` [m/s]; a wheel slips beyond :data:`SLIP_FACTOR` times it.

    """

    def __init__(self, wheel_count: int, slip_velocity: float):
        """Start an empty window (see the class)."""
        self._count = wheel_count
        self._threshold = SLIP_FACTOR * slip_velocity
        #: Steps with a lifted wheel since the node started.
        self.lifted_steps_total = 0
        self._last = None
        self._clear()

    def _clear(self) -> None:
        self._steps = 0
        self._peak_slip = np.zeros(self._count)
        self._least_load: Optional[np.ndarray] = None
        self._lifted_steps = 0
        self._slipping_steps = 0

    def add(self, sample) -> None:
        """Take one :class:`~ssl_omni_sim.plant.omni_plant.PlantSample` into the window."""
        slip = np.abs(sample.slip_speeds)
        self._peak_slip = np.maximum(self._peak_slip, slip)
        loads = sample.normal_loads
        self._least_load = (loads if self._least_load is None
                            else np.minimum(self._least_load, loads))
        if sample.lifted_wheels:
            self._lifted_steps += 1
            self.lifted_steps_total += 1
        if slip.max() > self._threshold:
            self._slipping_steps += 1
        self._steps += 1
        self._last = sample

    def report(self) -> FloorReport:
        """Return the window's :class:`FloorReport` and start a new window."""
        sample, steps = self._last, self._steps
        values = {'window_steps': str(steps),
                  'lifted_steps_total': str(self.lifted_steps_total)}
        level, message = Level.OK, 'rolling'
        if sample is not None:
            values.update({
                'slip_speeds_m_s': _numbers(sample.slip_speeds),
                'peak_slip_speeds_m_s': _numbers(self._peak_slip),
                'normal_loads_n': _numbers(sample.normal_loads),
                'least_normal_loads_n': _numbers(self._least_load),
                'lifted_wheels': str(sample.lifted_wheels),
                'lifted_steps': str(self._lifted_steps),
                'slipping_steps': str(self._slipping_steps),
            })
            if self._lifted_steps:
                level = Level.WARN
                message = f'wheels lifting off in {self._lifted_steps} of {steps} steps'
            elif self._slipping_steps:
                level = Level.WARN
                message = f'wheels slipping in {self._slipping_steps} of {steps} steps'
        self._clear()
        return FloorReport(level, message, values)


def _numbers(values) -> str:
    return ', '.join(f'{value:.4g}' for value in np.asarray(values).tolist())
