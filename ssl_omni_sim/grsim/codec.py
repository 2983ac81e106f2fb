"""
Robot commands for grSim (and the ER-Force simulator), as the bytes of one UDP datagram.

Two protocols (``grsim.protocol``), each encoded only through the generated classes of
:mod:`ssl_omni_sim.grsim.proto`:

- ``legacy``: grSim's own ``grSim_Packet`` to its command port (20011). ``veltangent``,
  ``velnormal``, ``velangular`` are the body twist ``[v, v_n, omega]`` [m/s, m/s, rad/s]; with
  ``wheelsspeed`` set, ``wheel1..wheel4`` are grSim's wheels 1..4 in rad/s.
- ``simulation``: the league's ``RobotControl`` to the team's control port (10301 blue, 10302
  yellow), with ``MoveLocalVelocity`` (forward, left, angular: the body twist) or
  ``MoveWheelVelocity``.

And two commands (``grsim.command``): ``local_velocity`` sends the twist and lets grSim turn
it into wheel speeds; ``wheel_speeds`` turns it into the wheel speeds of grSim's robot here,
``omega_i = (1 / r) (-sin(alpha_i) v + cos(alpha_i) v_n + R omega)`` (grSim's
``Robot::setSpeed``; our eq. (2) with beta = 0 and every l_i = R), with grSim's geometry
(:class:`GrsimGeometry`, its ``Parsian.ini`` by default), not our robot's.

The traps (``docs/grsim.md``), read from grSim fe2bd29:

- **Wheel order on the simulation protocol.** ``MoveWheelVelocity`` names its fields
  front_right, back_right, back_left, front_left, and grSim drives its wheels 1, 2, 3, 4 with
  them, in that order (``SSLWorld::processMoveCommand``). grSim's wheel 1 is at 60 degrees,
  front-LEFT; so ``front_right`` carries the speed of the front-left wheel, and so on round:
  the names are mirrored against the geometry. :data:`SIMULATION_WHEEL_FIELDS` keeps grSim's
  order.
- **Units of the wheel speeds.** The protocol says m/s per wheel; grSim uses the values as
  its motors' angular speeds, rad/s. We send rad/s, which is what moves grSim's robot as
  commanded (the ER-Force simulator reads them as the protocol says).
- **A single zero does not stop.** grSim limits each command to its acceleration caps
  relative to the robot's present speed and holds the resulting wheel speeds until the next
  command, so stopping takes a stream of zeros (the bridge's ``grsim.stop_duration``).
"""

from dataclasses import dataclass
from typing import Optional, Sequence, Tuple

import numpy as np
from ssl_omni_control.model.kinematics import wheel_matrix
from ssl_omni_sim.grsim.proto import grsim_legacy_pb2, ssl_simulation_robot_control_pb2

LEGACY = 'legacy'
SIMULATION = 'simulation'
LOCAL_VELOCITY = 'local_velocity'
WHEEL_SPEEDS = 'wheel_speeds'
BLUE = 'blue'
YELLOW = 'yellow'

#: ``MoveWheelVelocity``'s fields in the order grSim drives its wheels 1, 2, 3, 4 with them.
SIMULATION_WHEEL_FIELDS = ('front_right', 'back_right', 'back_left', 'front_left')
#: ``grSim_Robot_Command``'s wheel fields, grSim's wheels 1, 2, 3, 4.
LEGACY_WHEEL_FIELDS = ('wheel1', 'wheel2', 'wheel3', 'wheel4')


class CommandError(ValueError):
    """A command that cannot be encoded (non-finite or of the wrong shape)."""


@dataclass(frozen=True)
class GrsimGeometry:
    """
    grSim's robot, as its team file gives it (defaults: ``Parsian.ini``).

    ``wheel_radius`` r [m], ``robot_radius`` R [m] (grSim's kinematics uses R itself as every
    wheel's distance, although it mounts the wheels at R minus half their thickness),
    ``wheel_angles_deg`` alpha_1..alpha_4 [deg], counter-clockwise from forward; grSim's code
    falls back to a wheel radius of 0.0325 m only when it finds no team file.
    """

    wheel_radius: float = 0.027
    robot_radius: float = 0.09
    wheel_angles_deg: Tuple[float, ...] = (60.0, 135.0, 225.0, 300.0)

    def wheel_matrix(self) -> np.ndarray:
        """Return grSim's M, shape (4, 3): rim speeds [m/s] of wheels 1..4 per body twist."""
        angles = np.radians(self.wheel_angles_deg)
        return wheel_matrix(angles, np.zeros_like(angles), np.full_like(angles, self.robot_radius))

    def wheel_speeds(self, twist: Sequence[float]) -> np.ndarray:
        """Return grSim's wheel speeds 1..4 [rad/s] for a body twist [m/s, m/s, rad/s]."""
        return self.wheel_matrix() @ np.asarray(twist, dtype=float) / self.wheel_radius


def _checked_twist(twist: Sequence[float]) -> Tuple[float, float, float]:
    values = np.asarray(twist, dtype=float)
    if values.shape != (3,) or not np.all(np.isfinite(values)):
        raise CommandError(f'a twist must be 3 finite numbers [v, v_n, omega] (got {twist!r})')
    return float(values[0]), float(values[1]), float(values[2])


def _checked_wheels(speeds: Sequence[float]) -> Tuple[float, ...]:
    values = np.asarray(speeds, dtype=float)
    if values.shape != (4,) or not np.all(np.isfinite(values)):
        raise CommandError(f'grSim wheel speeds must be 4 finite numbers [rad/s] (got '
                           f'{speeds!r})')
    return tuple(float(value) for value in values)


def encode_legacy(robot_id: int, team: str, twist: Sequence[float], *,
                  wheel_speeds: Optional[Sequence[float]] = None,
                  timestamp: float = 0.0) -> bytes:
    """
    Return a ``grSim_Packet`` commanding one robot: the body twist, or grSim's wheel speeds.

    Parameters
    ----------
    robot_id : int
        The robot's id in its team.
    team : str
        ``'blue'`` or ``'yellow'``.
    twist : sequence of float, shape (3,)
        ``[v, v_n, omega]`` [m/s, m/s, rad/s], forward, left, counter-clockwise.
    wheel_speeds : sequence of float, shape (4,), optional
        grSim's wheels 1..4 [rad/s]; when given, ``wheelsspeed`` is set and grSim ignores
        the twist (which is still filled in, as every field is required).
    timestamp : float
        ``grSim_Commands.timestamp`` [s] (grSim does not read it).

    """
    forward, left, angular = _checked_twist(twist)
    packet = grsim_legacy_pb2.grSim_Packet()
    commands = packet.commands
    commands.timestamp = float(timestamp)
    commands.isteamyellow = team == YELLOW
    command = commands.robot_commands.add(
        id=int(robot_id), kickspeedx=0.0, kickspeedz=0.0, veltangent=forward, velnormal=left,
        velangular=angular, spinner=False, wheelsspeed=wheel_speeds is not None)
    if wheel_speeds is not None:
        for field, speed in zip(LEGACY_WHEEL_FIELDS, _checked_wheels(wheel_speeds)):
            setattr(command, field, speed)
    return packet.SerializeToString()


def encode_simulation(robot_id: int, twist: Sequence[float], *,
                      wheel_speeds: Optional[Sequence[float]] = None) -> bytes:
    """
    Return a ``RobotControl`` commanding one robot (the team is the port it goes to).

    ``twist`` as :func:`encode_legacy`'s, sent as ``MoveLocalVelocity``; with
    ``wheel_speeds`` (grSim's wheels 1..4 [rad/s]) a ``MoveWheelVelocity`` instead, in grSim's
    order (:data:`SIMULATION_WHEEL_FIELDS`: ``front_right`` is grSim's wheel 1).
    """
    forward, left, angular = _checked_twist(twist)
    control = ssl_simulation_robot_control_pb2.RobotControl()
    command = control.robot_commands.add(id=int(robot_id))
    if wheel_speeds is None:
        move = command.move_command.local_velocity
        move.forward, move.left, move.angular = forward, left, angular
    else:
        move = command.move_command.wheel_velocity
        for field, speed in zip(SIMULATION_WHEEL_FIELDS, _checked_wheels(wheel_speeds)):
            setattr(move, field, speed)
    return control.SerializeToString()


def encode_keepalive() -> bytes:
    """
    Return an empty ``RobotControl``: it commands no robot, and feeds grSim's team watchdog.

    grSim (fe2bd29, ``MainWindow::update``) zeroes the wheel speeds of one team's robots
    after every physics step when no datagram reached the OTHER team's control port for a
    second, or ever (the team numbers are swapped, and a timer never started counts as
    expired), whichever protocol commands them; so a blue client also sends this to the yellow
    port, and a yellow one to the blue port.
    """
    return ssl_simulation_robot_control_pb2.RobotControl().SerializeToString()


@dataclass(frozen=True)
class CommandEncoder:
    """
    The one robot's commands, as the bridge's configuration asks (see the module).

    ``encode(twist)`` returns the datagram; :attr:`port` is where it goes and
    :attr:`keepalive_port` where :func:`encode_keepalive` goes (None: not needed).
    """

    protocol: str
    command: str
    team: str
    robot_id: int
    geometry: GrsimGeometry
    command_port: int = 20011
    blue_control_port: int = 10301
    yellow_control_port: int = 10302
    watchdog_workaround: bool = True

    @property
    def port(self) -> int:
        """Return the simulator's port the commands go to."""
        if self.protocol == LEGACY:
            return self.command_port
        return self.blue_control_port if self.team == BLUE else self.yellow_control_port

    @property
    def keepalive_port(self) -> Optional[int]:
        """Return the other team's control port (the watchdog workaround), or None (off)."""
        if not self.watchdog_workaround:
            return None
        return self.yellow_control_port if self.team == BLUE else self.blue_control_port

    def encode(self, twist: Sequence[float], timestamp: float = 0.0) -> bytes:
        """Return the datagram commanding ``twist`` [m/s, m/s, rad/s] (body frame)."""
        forward, left, angular = _checked_twist(twist)
        wheels = None
        if self.command == WHEEL_SPEEDS:
            wheels = self.geometry.wheel_speeds((forward, left, angular))
        if self.protocol == LEGACY:
            return encode_legacy(self.robot_id, self.team, (forward, left, angular),
                                 wheel_speeds=wheels, timestamp=timestamp)
        return encode_simulation(self.robot_id, (forward, left, angular), wheel_speeds=wheels)
