"""
Where our plant says the robot went against where the simulator put it.

Both paths are taken from their own start and turned into the robot's frame at that start
(:func:`relative_pose`): the plant's ``ground_truth`` lives in ``odom`` and starts at the
origin, the simulator's vision in the field frame wherever grSim placed the robot, so only the
motion from the start can be compared. :class:`PathComparison` pairs each vision sample with
the plant's pose of the same moment (the newest one the bridge had when the frame arrived);
their distance grows when the two physics disagree (a collision, the ball, a wall, the
simulator's own acceleration caps). :class:`PathReport` is what ``ssl_omni run --grsim``
adds to its report.
"""

from dataclasses import asdict, dataclass
import math
from typing import List, Optional, Sequence, Tuple

import numpy as np
from ssl_omni_control.model.se2 import wrap_angle

Pose = Tuple[float, float, float]


def relative_pose(start: Sequence[float], pose: Sequence[float]) -> Pose:
    """Return ``pose`` [x, y, psi] in the frame of ``start``: R(-psi_0) (p - p_0), psi - psi_0."""
    x0, y0, psi0 = start
    dx, dy = pose[0] - x0, pose[1] - y0
    cos0, sin0 = math.cos(psi0), math.sin(psi0)
    return (cos0 * dx + sin0 * dy, -sin0 * dx + cos0 * dy, wrap_angle(pose[2] - psi0))


@dataclass(frozen=True)
class PathReport:
    """The two paths' figures: distances [m], the heading difference at the end [rad]."""

    samples: int
    end_distance_m: float
    max_distance_m: float
    end_heading_difference_rad: float
    plant_end: Tuple[float, float, float]
    simulator_end: Tuple[float, float, float]

    def as_dict(self) -> dict:
        """Return the figures as JSON-ready values."""
        return asdict(self)


class PathComparison:
    """The plant's and the simulator's paths from their starts, sample by sample."""

    def __init__(self):
        """Start empty: the first pair of poses added is the start of both."""
        self._plant_start: Optional[Pose] = None
        self._vision_start: Optional[Pose] = None
        self.times: List[float] = []
        self.plant: List[Pose] = []
        self.simulator: List[Pose] = []

    def reset(self) -> None:
        """Forget both paths; the next pair starts them again."""
        self.__init__()

    def add(self, time: float, plant_pose: Sequence[float],
            vision_pose: Sequence[float]) -> float:
        """Add the poses of one moment (``time`` [s]); return their distance [m]."""
        if self._plant_start is None:
            self._plant_start = tuple(plant_pose)
            self._vision_start = tuple(vision_pose)
        self.times.append(float(time))
        self.plant.append(relative_pose(self._plant_start, plant_pose))
        self.simulator.append(relative_pose(self._vision_start, vision_pose))
        return self.distance

    @property
    def distance(self) -> float:
        """Return the distance [m] between the two paths' last points (NaN before any)."""
        if not self.plant:
            return math.nan
        return math.hypot(self.plant[-1][0] - self.simulator[-1][0],
                          self.plant[-1][1] - self.simulator[-1][1])

    def report(self) -> PathReport:
        """Return the figures of the paths so far (NaN when there is no sample)."""
        if not self.plant:
            nan = (math.nan,) * 3
            return PathReport(0, math.nan, math.nan, math.nan, nan, nan)
        plant, simulator = np.array(self.plant), np.array(self.simulator)
        distances = np.hypot(*(plant[:, :2] - simulator[:, :2]).T)
        return PathReport(
            samples=len(self.plant), end_distance_m=float(distances[-1]),
            max_distance_m=float(distances.max()),
            end_heading_difference_rad=abs(wrap_angle(plant[-1, 2] - simulator[-1, 2])),
            plant_end=tuple(float(v) for v in plant[-1]),
            simulator_end=tuple(float(v) for v in simulator[-1]))


def format_path_report(report: PathReport) -> str:
    """Return the report's lines as ``ssl_omni run --grsim`` prints them."""
    if not report.samples:
        return "  grSim: no vision of the robot arrived (see the bridge's warnings)"
    plant, sim = report.plant_end, report.simulator_end
    return '\n'.join([
        f"  grSim: {report.samples} vision samples; from the start, in the robot's frame:",
        f'    our plant ended at   x {plant[0]:+.4f} m  y {plant[1]:+.4f} m  psi '
        f'{plant[2]:+.4f} rad',
        f'    the simulator put it x {sim[0]:+.4f} m  y {sim[1]:+.4f} m  psi {sim[2]:+.4f} rad',
        f'    end-point distance {report.end_distance_m:.4f} m (largest on the way '
        f'{report.max_distance_m:.4f} m), heading difference '
        f'{report.end_heading_difference_rad:.4f} rad'])
