"""
SSL-Vision detections of one robot: decoded, merged over the cameras of a frame, differentiated.

What arrives on the vision port (``SSL_WrapperPacket``, one per camera and frame: grSim sends
four cameras per physics step, each seeing its quadrant of the field and 0.2 m beyond) becomes,
per frame, the robot's pose ``[x, y, psi]`` [m, m, rad] in the field frame and, from two
frames, its body twist ``[v, v_n, omega]`` [m/s, m/s, rad/s] in ``base_link``.

- :func:`decode_vision` keeps the detections of one robot (team and id); the others are
  ignored. A datagram that is no protobuf message, or no complete SSL-Vision packet (another
  protocol's datagram on the port: its required fields are missing), or whose detection of our
  robot holds a non-finite number or lies beyond :data:`FIELD_LIMIT`, raises
  :class:`VisionPacketError`. A packet without a detection (the geometry alone) is no error.
- :class:`FrameMerger` joins the cameras of one frame (the same ``t_capture`` within
  :data:`CAPTURE_TOLERANCE`): a frame is complete when every camera seen so far has reported,
  when a later frame starts, or when the bridge's timer expires it (:meth:`VisionTracker.expire`);
  the first frame waits for one of the latter two (which cameras there are is not known yet).
  Its pose is the confidence-weighted mean of the cameras' detections (the most confident per
  camera), the heading a circular mean.
- :func:`body_twist_between` is the exact SE(2) logarithm: the constant body twist that moves
  one pose to the next in ``dt``.
"""

from dataclasses import dataclass
import math
from typing import List, Optional, Sequence, Tuple

from google.protobuf.message import DecodeError
import numpy as np
from ssl_omni_control.model.se2 import arc_coefficients, wrap_angle
from ssl_omni_sim.grsim.codec import BLUE
from ssl_omni_sim.grsim.proto import ssl_vision_pb2

#: Vision positions are in millimetres.
MM = 1e-3
#: A detection farther than this from the field's centre on either axis is no field [m] (the
#: largest SSL field, division A, is 12 m x 9 m plus its margins).
FIELD_LIMIT = 20.0
#: Camera packets whose capture times differ by at most this belong to one frame [s].
CAPTURE_TOLERANCE = 1e-4
#: A capture time this far [s] behind the last frame means the simulator restarted.
RESTART_GAP = 1.0
#: A frame still missing a camera after this long [s, wall clock] is published without it.
MERGE_TIMEOUT = 0.01
#: Weight of a detection whose confidence is zero or less (it still counts, barely).
MIN_WEIGHT = 1e-3


class VisionPacketError(ValueError):
    """A datagram on the vision port that is malformed or no SSL-Vision detection packet."""


@dataclass(frozen=True)
class Detection:
    """One camera's detection of the robot: position [m], heading [rad] or None, confidence."""

    x: float
    y: float
    orientation: Optional[float]
    confidence: float


@dataclass(frozen=True)
class CameraView:
    """One camera's packet: its id, frame number, capture time [s], detections of the robot."""

    camera_id: int
    frame_number: int
    t_capture: float
    detections: Tuple[Detection, ...]


@dataclass(frozen=True)
class VisionFrame:
    """The cameras of one frame merged: capture time [s], cameras, pose [x, y, psi] or None."""

    t_capture: float
    cameras: Tuple[int, ...]
    pose: Optional[Tuple[float, float, float]]


@dataclass(frozen=True)
class VisionSample:
    """The robot's pose in one frame and, from the frame before, its body twist (or None)."""

    t_capture: float
    pose: Tuple[float, float, float]
    twist: Optional[Tuple[float, float, float]]
    cameras: Tuple[int, ...]


def _finite(*values: float) -> bool:
    return all(math.isfinite(value) for value in values)


def decode_vision(data: bytes, *, team: str, robot_id: int) -> Optional[CameraView]:
    """
    Return one camera's view of the robot ``robot_id`` of ``team``, or None (no detection).

    Raises
    ------
    VisionPacketError
        For bytes that are no SSL-Vision packet, or a detection of the robot that is not a
        finite position within :data:`FIELD_LIMIT`.

    """
    wrapper = ssl_vision_pb2.SSL_WrapperPacket()
    try:
        wrapper.ParseFromString(bytes(data))
    except DecodeError:
        raise VisionPacketError(f'a datagram of {len(data)} bytes that is no protobuf '
                                'message') from None
    if not wrapper.IsInitialized():
        missing = ', '.join(wrapper.FindInitializationErrors()[:3])
        raise VisionPacketError(f'a datagram of {len(data)} bytes that is no SSL-Vision packet '
                                f'(no {missing}): another protocol on the vision port?')
    if not wrapper.HasField('detection'):
        return None
    frame = wrapper.detection
    if not _finite(frame.t_capture):
        raise VisionPacketError(f'a detection frame with capture time {frame.t_capture}')
    robots = frame.robots_blue if team == BLUE else frame.robots_yellow
    detections = []
    for robot in robots:
        if not robot.HasField('robot_id') or robot.robot_id != robot_id:
            continue
        orientation = robot.orientation if robot.HasField('orientation') else None
        x, y = robot.x * MM, robot.y * MM
        if not _finite(x, y, robot.confidence, 0.0 if orientation is None else orientation):
            raise VisionPacketError(f'robot {robot_id} detected at non-finite values '
                                    f'({robot.x}, {robot.y}, {orientation}, {robot.confidence})')
        if abs(x) > FIELD_LIMIT or abs(y) > FIELD_LIMIT:
            raise VisionPacketError(f'robot {robot_id} detected off any field at ({x:g}, {y:g}) m')
        detections.append(Detection(x, y, orientation, robot.confidence))
    return CameraView(frame.camera_id, frame.frame_number, frame.t_capture, tuple(detections))


def merge_views(views: Sequence[CameraView]) -> Optional[Tuple[float, float, float]]:
    """
    Return the pose [x, y, psi] the cameras of one frame give the robot, or None.

    Per camera its most confident detection; over the cameras the mean weighted by
    confidence, the heading as the weighted circular mean of the detections that have one.
    None when no camera saw the robot with a heading.
    """
    best = [max(view.detections, key=lambda d: d.confidence) for view in views
            if view.detections]
    with_heading = [d for d in best if d.orientation is not None]
    if not with_heading:
        return None
    weights = np.array([max(d.confidence, MIN_WEIGHT) for d in best])
    x = float(np.dot(weights, [d.x for d in best]) / weights.sum())
    y = float(np.dot(weights, [d.y for d in best]) / weights.sum())
    heading_weights = np.array([max(d.confidence, MIN_WEIGHT) for d in with_heading])
    angles = np.array([d.orientation for d in with_heading])
    psi = math.atan2(float(heading_weights @ np.sin(angles)),
                     float(heading_weights @ np.cos(angles)))
    return x, y, psi


class FrameMerger:
    """Joins the camera views of one frame; see the module docstring for when one is done."""

    def __init__(self, tolerance: float = CAPTURE_TOLERANCE):
        """Start with no frame and no known camera."""
        self._tolerance = tolerance
        self._known = set()
        self._pending: List[CameraView] = []
        self._pending_since = 0.0
        self._last_done: Optional[float] = None
        #: Views that came after their frame was published (or a second time from a camera).
        self.late_views = 0
        # The cameras are learned from the first frame, which waits for the next or expires.
        self._learned = False

    def add(self, view: CameraView, arrival: float) -> List[VisionFrame]:
        """Take one view (``arrival``: wall time [s]); return the frames it completes."""
        done = []
        last = self._last_done
        restarted_from = self._pending[0].t_capture if self._pending else last
        if restarted_from is not None and view.t_capture < restarted_from - RESTART_GAP:
            done += self.flush()                # the simulator restarted its clock
            self._last_done = last = None
        if self._pending and abs(view.t_capture - self._pending[0].t_capture) <= self._tolerance:
            if any(other.camera_id == view.camera_id for other in self._pending):
                self.late_views += 1
                return done
            self._pending.append(view)
        elif (last is not None and view.t_capture <= last + self._tolerance) or \
                (self._pending and view.t_capture < self._pending[0].t_capture):
            self._known.add(view.camera_id)
            self.late_views += 1
            return done
        else:
            done += self.flush()
            self._learned = self._learned or bool(done)
            self._pending, self._pending_since = [view], arrival
        self._known.add(view.camera_id)
        if self._learned and self._known <= {other.camera_id for other in self._pending}:
            done += self.flush()
        return done

    def expire(self, now: float) -> List[VisionFrame]:
        """Return the pending frame if it has waited :data:`MERGE_TIMEOUT` since ``now``."""
        if self._pending and now - self._pending_since >= MERGE_TIMEOUT:
            self._learned = True
            return self.flush()
        return []

    def flush(self) -> List[VisionFrame]:
        """Return the pending frame, complete or not (empty list: none)."""
        if not self._pending:
            return []
        views, self._pending = self._pending, []
        self._last_done = views[0].t_capture
        return [VisionFrame(views[0].t_capture, tuple(sorted(v.camera_id for v in views)),
                            merge_views(views))]


def body_twist_between(start: Sequence[float], end: Sequence[float],
                       dt: float) -> Tuple[float, float, float]:
    """
    Return the constant body twist [v, v_n, omega] that moves pose ``start`` to ``end`` in dt.

    The SE(2) logarithm: with ``a = wrap(psi_1 - psi_0)``, the displacement in the start
    frame is ``[[s, -c], [c, s]] [v, v_n] dt`` with ``s, c = sin(a)/a, (1 - cos(a))/a``
    (:func:`ssl_omni_control.model.se2.arc_coefficients`); solved for ``[v, v_n]``.
    Exact for a robot on a circular arc (and a straight line).
    """
    x0, y0, psi0 = start
    angle = wrap_angle(end[2] - psi0)
    dx, dy = end[0] - x0, end[1] - y0
    cos0, sin0 = math.cos(psi0), math.sin(psi0)
    local_x, local_y = cos0 * dx + sin0 * dy, -sin0 * dx + cos0 * dy
    sine_term, cosine_term = arc_coefficients(angle)
    det = sine_term * sine_term + cosine_term * cosine_term
    forward = (sine_term * local_x + cosine_term * local_y) / det
    left = (-cosine_term * local_x + sine_term * local_y) / det
    return forward / dt, left / dt, angle / dt


class VisionTracker:
    """
    One robot's vision: datagrams in, :class:`VisionSample` out, with the counts of what came.

    ``max_gap`` [s]: two frames further apart than this give no twist (the robot was out of
    sight; ``grsim.vision_timeout``).
    """

    def __init__(self, *, team: str, robot_id: int, max_gap: float):
        """Track robot ``robot_id`` of ``team`` (see the class)."""
        self.team = team
        self.robot_id = robot_id
        self.max_gap = max_gap
        self._merger = FrameMerger()
        self._last: Optional[Tuple[float, Tuple[float, float, float]]] = None
        #: Datagrams read, of which dropped (malformed or foreign) and without a detection.
        self.datagrams = 0
        self.dropped = 0
        self.without_detection = 0
        #: Frames published, and frames in which no camera saw the robot.
        self.frames = 0
        self.frames_without_robot = 0

    @property
    def late_views(self) -> int:
        """Return the camera views that came after their frame was published."""
        return self._merger.late_views

    def feed(self, data: bytes, arrival: float) -> List[VisionSample]:
        """
        Take one datagram (``arrival``: wall time [s]); return the samples it completes.

        Raises
        ------
        VisionPacketError
            For a malformed or foreign datagram (counted in :attr:`dropped`; nothing changes).

        """
        self.datagrams += 1
        try:
            view = decode_vision(data, team=self.team, robot_id=self.robot_id)
        except VisionPacketError:
            self.dropped += 1
            raise
        if view is None:
            self.without_detection += 1
            return []
        return self._samples(self._merger.add(view, arrival))

    def expire(self, now: float) -> List[VisionSample]:
        """Return the sample of a frame that waited too long for a camera (wall time [s])."""
        return self._samples(self._merger.expire(now))

    def _samples(self, frames: Sequence[VisionFrame]) -> List[VisionSample]:
        samples = []
        for frame in frames:
            self.frames += 1
            if frame.pose is None:
                self.frames_without_robot += 1
                continue
            twist = None
            if self._last is not None:
                dt = frame.t_capture - self._last[0]
                if 0.0 < dt <= self.max_gap:
                    twist = body_twist_between(self._last[1], frame.pose, dt)
            self._last = (frame.t_capture, frame.pose)
            samples.append(VisionSample(frame.t_capture, frame.pose, twist, frame.cameras))
        return samples
