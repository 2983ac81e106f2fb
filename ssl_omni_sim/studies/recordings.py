"""
Wheel recordings for identification: read from an MCAP file, or made by a headless run.

A :class:`WheelRecording` holds, for each sample k, the stamp ``time[k]`` [s], the measured
wheel speeds ``speeds[k]`` [rad/s] and ``currents[k]`` [A], the current applied over the
interval that ends at ``time[k]`` (what ``omni_plant`` publishes as ``effort``: the mean over
its step). Samples are sorted by stamp, a stamp heard twice is kept once (the first), and the
recording is cut into :attr:`WheelRecording.segments` wherever a sample is missing, so a
robot's bag with duplicates and gaps reads as well as a lockstep recording. When the
recording has a ground-truth topic (nav_msgs/Odometry, ``ground_truth`` of ``ssl_omni run``),
the body's true twist in ``base_link`` is interpolated onto the wheel samples'
stamps (:attr:`WheelRecording.true_twist`): what the floor's identification needs.

The MCAP reader decodes the ROS 2 message encoding (CDR, ``ros2msg`` schemas) with
``mcap-ros2-support``: no rclpy, as ``ssl_omni run --record`` and ``ros2 bag record -s mcap``
write it. Bad input raises :class:`RecordingError`, one line naming what is missing.
"""

from dataclasses import dataclass
import math
import os
from typing import List, Optional, Sequence, Tuple

import numpy as np
from ssl_omni_control.control.controller import OmniController
from ssl_omni_control.model.schema import OmniParams
from ssl_omni_sim.plant.omni_plant import OmniPlant
from ssl_omni_sim.studies.scenarios import Scenario

#: A step longer than this many times the median step is a gap (samples were lost).
GAP_FACTOR = 1.5
#: Fewest samples a recording must have to be identified from.
MIN_SAMPLES = 200


class RecordingError(ValueError):
    """A recording that cannot be identified from; the message names what is missing."""


@dataclass(frozen=True)
class WheelRecording:
    """
    Measured wheel speeds and applied currents, uniformly sampled within each segment.

    Attributes
    ----------
    name : str
        Where it came from (the file's base name).
    time : ndarray, shape (k,)
        Stamps [s], increasing.
    speeds : ndarray, shape (k, n)
        Measured wheel speeds omega_w [rad/s].
    currents : ndarray, shape (k, n)
        Current applied over the interval ending at ``time[k]`` [A].
    period : float
        The sampling period [s] (median step).
    segments : tuple of (start, stop)
        Index ranges with no sample missing (``stop`` exclusive).
    duplicates : int
        Samples dropped because their stamp was heard already.
    true_twist : ndarray, shape (k, 3), or None
        The body's true twist ``[v, v_n, omega]`` in base_link [m/s, m/s, rad/s] at each
        sample (ground truth), NaN rows where none was heard near the stamp; None when the
        recording has no ground truth.

    """

    name: str
    time: np.ndarray
    speeds: np.ndarray
    currents: np.ndarray
    period: float
    segments: Tuple[Tuple[int, int], ...]
    duplicates: int = 0
    true_twist: Optional[np.ndarray] = None

    @property
    def wheel_count(self) -> int:
        """Return the number of wheels n."""
        return self.speeds.shape[1]

    @property
    def gaps(self) -> int:
        """Return the number of places where samples are missing."""
        return len(self.segments) - 1

    def split(self, fraction: float) -> Tuple['WheelRecording', 'WheelRecording']:
        """Return the first ``fraction`` of the samples and the rest, as two recordings."""
        cut = int(round(fraction * len(self.time)))
        return self._part(0, cut), self._part(cut, len(self.time))

    def _part(self, start: int, stop: int) -> 'WheelRecording':
        segments = tuple((max(a, start) - start, min(b, stop) - start)
                         for a, b in self.segments if min(b, stop) - max(a, start) > 1)
        truth = None if self.true_twist is None else self.true_twist[start:stop]
        return WheelRecording(self.name, self.time[start:stop], self.speeds[start:stop],
                              self.currents[start:stop], self.period, segments,
                              true_twist=truth)


def recording_from_samples(name: str, time: Sequence[float], speeds, currents,
                           true_twist=None) -> WheelRecording:
    """
    Return the :class:`WheelRecording` of raw samples in any order, with duplicates.

    ``true_twist`` (k, 3), optional: the body's true twist at each sample (NaN rows: not
    known there), sorted and deduplicated with the samples.

    Raises
    ------
    RecordingError
        For non-finite values, shapes that do not agree, or fewer than
        :data:`MIN_SAMPLES` distinct samples.

    """
    time = np.asarray(time, dtype=float)
    speeds = np.asarray(speeds, dtype=float)
    currents = np.asarray(currents, dtype=float)
    if speeds.ndim != 2 or currents.shape != speeds.shape or time.shape != speeds.shape[:1]:
        raise RecordingError(f'{name}: wheel speeds {speeds.shape}, currents {currents.shape} '
                             f'and stamps {time.shape} do not agree')
    truth = None if true_twist is None else np.asarray(true_twist, dtype=float)
    if truth is not None and truth.shape != (len(time), 3):
        raise RecordingError(f'{name}: true twists {truth.shape} for {len(time)} samples')
    for label, values in (('stamps', time), ('wheel speeds (velocity)', speeds),
                          ('applied currents (effort)', currents)):
        if not np.all(np.isfinite(values)):
            bad = int(np.count_nonzero(~np.isfinite(values)))
            raise RecordingError(f'{name}: {bad} non-finite {label}')
    order = np.argsort(time, kind='stable')
    time, speeds, currents = time[order], speeds[order], currents[order]
    keep = np.concatenate(([True], np.diff(time) > 0.0))
    duplicates = int(np.count_nonzero(~keep))
    time, speeds, currents = time[keep], speeds[keep], currents[keep]
    if truth is not None:
        truth = truth[order][keep]
    if len(time) < MIN_SAMPLES:
        raise RecordingError(f'{name}: {len(time)} distinct samples, at least {MIN_SAMPLES} '
                             'are needed')
    steps = np.diff(time)
    period = float(np.median(steps))
    cuts = np.flatnonzero(steps > GAP_FACTOR * period) + 1
    bounds = np.concatenate(([0], cuts, [len(time)]))
    segments = tuple((int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:]) if b - a > 1)
    return WheelRecording(name, time, speeds, currents, period, segments, duplicates, truth)


def align_truth(name: str, stamps: np.ndarray, truth_stamps: Sequence[float],
                twists) -> np.ndarray:
    """
    Return the true twists (k, 3) at ``stamps``, linear between the ground truth's samples.

    Exact at a stamp the ground truth has (``ssl_omni run --record`` publishes both topics
    at every plant step); NaN outside its span and within its gaps (a step longer than
    :data:`GAP_FACTOR` times its median step).

    Raises
    ------
    RecordingError
        For a non-finite ground-truth value.

    """
    truth_stamps = np.asarray(truth_stamps, dtype=float)
    twists = np.asarray(twists, dtype=float).reshape(-1, 3)
    if not np.all(np.isfinite(twists)) or not np.all(np.isfinite(truth_stamps)):
        bad = int(np.count_nonzero(~np.isfinite(twists)))
        raise RecordingError(f'{name}: {bad} non-finite ground-truth twist values')
    order = np.argsort(truth_stamps, kind='stable')
    truth_stamps, twists = truth_stamps[order], twists[order]
    keep = np.concatenate(([True], np.diff(truth_stamps) > 0.0))
    truth_stamps, twists = truth_stamps[keep], twists[keep]
    stamps = np.asarray(stamps, dtype=float)
    result = np.full((len(stamps), 3), np.nan)
    if len(truth_stamps) < 2:
        return result
    for column in range(3):
        result[:, column] = np.interp(stamps, truth_stamps, twists[:, column])
    step = float(np.median(np.diff(truth_stamps)))
    after = np.clip(np.searchsorted(truth_stamps, stamps), 1, len(truth_stamps) - 1)
    span = truth_stamps[after] - truth_stamps[after - 1]
    at_sample = np.minimum(np.abs(stamps - truth_stamps[after]),
                           np.abs(stamps - truth_stamps[after - 1])) <= 1e-9
    outside = (stamps < truth_stamps[0] - 1e-9) | (stamps > truth_stamps[-1] + 1e-9)
    result[outside | ((span > GAP_FACTOR * step) & ~at_sample)] = np.nan
    return result


def read_mcap(path: str, *, topic: str = '/wheel_states', joint_names: Sequence[str],
              truth_topic: Optional[str] = '/ground_truth') -> WheelRecording:
    """
    Read the wheel states of an MCAP recording (ROS 2 message encoding).

    ``topic`` holds sensor_msgs/JointState: ``velocity`` the measured wheel speeds [rad/s],
    ``effort`` the applied currents [A], for ``joint_names`` (any order in the message; the
    recording's columns follow ``joint_names``). The stamp is ``header.stamp``.
    ``truth_topic`` (nav_msgs/Odometry, the twist in base_link), when the recording has it,
    gives :attr:`WheelRecording.true_twist` (:func:`align_truth`); absent, None.

    Raises
    ------
    RecordingError
        If the file is not a readable MCAP file, has no such topic, a message lacks a joint,
        its velocity or its effort, or a value is not finite.

    """
    from mcap.exceptions import McapError
    from mcap_ros2.reader import read_ros2_messages
    name = os.path.basename(path)
    if not os.path.isfile(path):
        raise RecordingError(f'--recording {path}: no such file')
    times: List[float] = []
    speeds: List[List[float]] = []
    currents: List[List[float]] = []
    index: Optional[List[int]] = None
    index_names: List[str] = []
    wanted = list(joint_names)
    truth_stamps: List[float] = []
    truth: List[Tuple[float, float, float]] = []
    topics = [topic] + ([truth_topic] if truth_topic and truth_topic != topic else [])
    try:
        for message in read_ros2_messages(path, topics=topics):
            if message.channel.topic != topic:
                odometry = message.ros_msg
                twist = odometry.twist.twist
                truth_stamps.append(_stamp(odometry))
                truth.append((twist.linear.x, twist.linear.y, twist.angular.z))
                continue
            state = message.ros_msg
            names = list(state.name)
            if index is None or names != index_names:
                missing = [joint for joint in wanted if joint not in names]
                if missing:
                    raise RecordingError(f'{name}: {topic} has joints {names}, not '
                                         f'{missing} (--joint-names)')
                index, index_names = [names.index(joint) for joint in wanted], names
            velocity, effort = list(state.velocity), list(state.effort)
            if len(velocity) != len(names) or len(effort) != len(names):
                raise RecordingError(f'{name}: {topic} needs a velocity and an effort (applied '
                                     f'current) per joint; a message at stamp '
                                     f'{_stamp(state):.6f} s has {len(velocity)} and '
                                     f'{len(effort)} for {len(names)} joints')
            times.append(_stamp(state))
            speeds.append([velocity[i] for i in index])
            currents.append([effort[i] for i in index])
    except RecordingError:
        raise
    except (McapError, ValueError, KeyError, AttributeError, EOFError, OSError) as error:
        raise RecordingError(f'{name}: not a readable MCAP recording of {topic} '
                             f'({error.__class__.__name__}: {error})'[:240]) from None
    if not times:
        raise RecordingError(f'{name}: no {topic} messages (sensor_msgs/JointState) in the '
                             'recording (--wheel-states-topic)')
    true_twist = (align_truth(name, np.array(times), truth_stamps, truth) if truth
                  else None)
    return recording_from_samples(name, times, speeds, currents, true_twist)


def _stamp(state) -> float:
    return state.header.stamp.sec + 1e-9 * state.header.stamp.nanosec


def simulate_recording(params: OmniParams, plant_params: OmniParams, scenario: Scenario, *,
                       name: str = '', ground_truth: bool = False) -> WheelRecording:
    """
    Return what ``ssl_omni run --record`` records of ``/wheel_states``, without ROS.

    The controller (``params``) and the plant (``plant_params``, its hidden values, model and
    encoder noise) in lockstep at one plant step per control step, as in a lockstep run: the
    measured speeds and the applied currents of every plant step, and with ``ground_truth``
    the body's true twist of each (``/ground_truth``). Deterministic.
    """
    rate = params.controller.rate_hz
    if plant_params.plant.rate_hz != rate:
        raise ValueError(f'plant.rate_hz ({plant_params.plant.rate_hz:g}) must equal '
                         f'controller.rate_hz ({rate:g}), as in a lockstep run')
    controller, plant = OmniController(params), OmniPlant(plant_params)
    controller.reset()
    sample = plant.reset()
    steps = int(round(scenario.duration * rate))
    count = plant.model.wheel_count
    times, speeds, currents = np.empty(steps + 1), np.empty((steps + 1, count)), \
        np.empty((steps + 1, count))
    times[0], speeds[0], currents[0] = sample.time, sample.measured_wheel_speeds, \
        sample.applied_currents
    twists = np.empty((steps + 1, 3))
    twists[0] = sample.true_twist
    period = 1.0 / rate
    for step in range(steps):
        now = step * period
        controller.set_command(scenario.command_at(now), now)
        controller.set_feedback(sample.measured_wheel_speeds, now)
        plant.command(controller.step(now).currents)
        sample = plant.step()
        times[step + 1] = sample.time
        speeds[step + 1] = sample.measured_wheel_speeds
        currents[step + 1] = sample.applied_currents
        twists[step + 1] = sample.true_twist
    if not math.isfinite(float(np.sum(speeds))):
        raise RuntimeError('the simulated run diverged')
    return recording_from_samples(name or scenario.name, times, speeds, currents,
                                  twists if ground_truth else None)
