"""
The record of a run over DDS: what the scenario driver heard, as the lockstep ``RunRecord``.

Row k of :class:`~ssl_omni_sim.studies.lockstep.RunRecord` is control step k: its command,
reference and answer at ``t = k T``, the plant's state at ``(k + 1) T``, so that a run of the
nodes and a headless run of :func:`~ssl_omni_sim.studies.lockstep.run_lockstep` give the same
report. Messages are keyed by their stamps in nanoseconds (:func:`stamp_ns`); the stamps of
the steps are those the plant node writes (:func:`msg_adapters.seconds_to_time`), which is
why this module is on the ROS side.
"""

from typing import Dict, List, Protocol, Tuple

from msg_adapters import seconds_to_time
import numpy as np
from ssl_omni_control.model.dynamics import OmniModel
from ssl_omni_control.model.schema import OmniParams
from ssl_omni_sim.studies.lockstep import RunRecord
from ssl_omni_sim.studies.scenarios import Scenario


class HeardTopics(Protocol):
    """What a run's driver keeps of each topic (the attributes of its ScenarioDriver)."""

    #: /wheel_states by stamp [ns]: (angles [rad], measured speeds [rad/s], applied currents
    #: [A]), each of shape (n,).
    states: Dict[int, tuple]
    #: /odom by stamp [ns]: (pose [x, y, psi] in odom, body twist [v, v_n, omega]).
    odometry: Dict[int, tuple]
    #: /ground_truth by stamp [ns]: the same, the body's true pose and twist.
    ground_truth: Dict[int, tuple]
    #: /reference_twist by stamp [ns]: the controller's limited reference, shape (3,).
    references: Dict[int, np.ndarray]
    #: cmd_vel the driver sent, by stamp [ns]: the twist (v, v_n, omega) [m/s, m/s, rad/s].
    commands: Dict[int, tuple]
    #: /wheel_current_commands in arrival order: (stamp of the state it answers [ns], (n,)).
    currents: List[Tuple[int, np.ndarray]]


def stamp_ns(stamp) -> int:
    """Return a ``builtin_interfaces/Time`` (or anything with sec, nanosec) in nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def latest_at(stamped: Dict[int, object], stamps: List[int], default) -> list:
    """Return, for each stamp, the value of the latest key at or before it (else default)."""
    keys = sorted(stamped)
    values, index, current = [], 0, default
    for stamp in stamps:
        while index < len(keys) and keys[index] <= stamp:
            current = stamped[keys[index]]
            index += 1
        values.append(current)
    return values


def assemble_record(heard: HeardTopics, params: OmniParams, scenario: Scenario, last_sample,
                    *, exact: bool) -> RunRecord:
    """
    Build the record a headless run gives, from the topics: row k is control step k.

    In lockstep every step has its state, command, reference and answer; with ``exact`` a
    missing one is an error. In real time the nodes run on their own clocks, so each row
    takes the latest message at or before its time. ``last_sample`` is the plant's last
    :class:`~ssl_omni_sim.plant.omni_plant.PlantSample` (the energy integrals of the run).

    Raises
    ------
    RuntimeError
        With ``exact``, if a state, an odometry or ground-truth message or a current command
        is missing.

    """
    period = 1.0 / params.controller.rate_hz
    steps = int(round(scenario.duration * params.controller.rate_hz))
    # The plant stamps step k with seconds_to_time(k T): the same conversion, or the keys of a
    # rate whose period is no whole number of nanoseconds drift apart.
    stamps = [stamp_ns(seconds_to_time(k * period)) for k in range(steps + 1)]
    if exact:
        lost = {name: sum(stamp not in stamped for stamp in stamps[1:])
                for name, stamped in (('wheel_states', heard.states),
                                      ('odom', heard.odometry),
                                      ('ground_truth', heard.ground_truth))}
        lost['wheel_current_commands'] = max(0, steps - len(heard.currents))
        if any(lost.values()):
            raise RuntimeError('the run lost messages: ' + ', '.join(
                f'{count} {name}' for name, count in lost.items() if count))
    count = params.robot.wheel_count
    zero_state = (np.zeros(count), np.zeros(count), np.zeros(count))
    states = latest_at(heard.states, stamps[1:], zero_state)
    odometry = latest_at(heard.odometry, stamps[1:], (np.zeros(3), np.zeros(3)))
    answers: Dict[int, np.ndarray] = {}
    for stamp, value in heard.currents:
        answers.setdefault(stamp, value)
    currents = np.array(latest_at(answers, stamps[:-1], np.zeros(count)))
    limit = params.motor.max_current
    applied = np.array([state[2] for state in states])
    speeds = np.array([state[1] for state in states])
    # Saturated: scaled to the current limit by the controller, or voltage-limited (the driver
    # applied less than the command it answered; only in lockstep is that pairing known).
    saturated = np.max(np.abs(currents), axis=1) >= limit * (1 - 1e-12)
    if exact:
        saturated |= np.max(np.abs(applied - np.clip(currents, -limit, limit)), axis=1) > 1e-9
    model = OmniModel(params)
    # The truth where the plant publishes it (every model does); else the wheel odometry.
    truth = (latest_at(heard.ground_truth, stamps[1:], (np.zeros(3), np.zeros(3)))
             if heard.ground_truth else odometry)
    true_twist = np.array([value[1] for value in truth]).reshape(-1, 3)
    # s = r omega - M v_r (the residual of eq. 2), from the measured speeds: exact without
    # encoder noise (the state and the truth carry the same stamp).
    slip = model.wheel_radius * speeds.reshape(-1, count) - true_twist @ model.M.T
    return RunRecord(
        scenario=scenario.name, mode=params.controller.mode, period=period,
        time=np.array(stamps[:-1]) * 1e-9,
        command=np.array(latest_at(heard.commands, stamps[:-1], (0.0, 0.0, 0.0)), dtype=float),
        reference=np.array(latest_at(heard.references, stamps[:-1], np.zeros(3))),
        twist=np.array([value[1] for value in odometry]),
        pose=np.array([value[0] for value in odometry]),
        currents=currents, applied_currents=applied, wheel_speeds=speeds,
        saturated=saturated,
        null_space_speed=np.linalg.norm(speeds @ model.null_projector.T, axis=1),
        copper_loss=float(last_sample.copper_loss),
        electrical_energy=float(last_sample.electrical_energy), max_current=limit,
        slip_speeds=slip, true_twist=true_twist,
        true_pose=np.array([value[0] for value in truth]).reshape(-1, 3),
        slip_velocity=params.floor.slip_velocity)
