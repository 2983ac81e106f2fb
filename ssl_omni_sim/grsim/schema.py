"""
The grSim bridge's section of the configuration: ``grsim.*``.

The format and the loader are :mod:`ssl_omni_control.model.schema`'s. :data:`GRSIM_SCHEMA` is
what the ``omni_grsim_bridge`` node validates and declares (it reads no robot section: grSim's
robot has its own geometry, ``grsim.wheel_radius``, ``grsim.robot_radius``,
``grsim.wheel_angles_deg``, which ``grsim.command: wheel_speeds`` uses).
"""

from dataclasses import dataclass
import ipaddress
import math
import re
from typing import Any, Mapping, Tuple

import numpy as np
from ssl_omni_control.model.schema import (BOOL, ConfigError, DOUBLE, DOUBLE_ARRAY, INTEGER,
                                           ParamSpec, POSITIVE, Rule, Schema, Section,
                                           section_values, spec, STRING)
from ssl_omni_sim.grsim.codec import (BLUE, CommandEncoder, GrsimGeometry, LEGACY,
                                      LOCAL_VELOCITY, SIMULATION, WHEEL_SPEEDS, YELLOW)

PORT = Rule(lambda x: 1 <= x <= 65535, 'must be a UDP port in [1, 65535]')
#: 0 binds any free port (the tests' fake simulator reads which).
LISTEN_PORT = Rule(lambda x: 0 <= x <= 65535, 'must be a UDP port in [0, 65535] (0: any free)')
#: SSL robot ids are 0..15 (grSim has at most 16 robots a team).
ROBOT_ID = Rule(lambda x: 0 <= x <= 15, 'must be an SSL robot id in [0, 15]')
COMMAND_RATE = Rule(lambda x: 0.0 < x <= 1000.0, 'must be in (0, 1000] Hz', (0.0, 1000.0))
#: Fewer zeros than this do not stop grSim's robot from a walk (its brake cap is 4 m/s^2).
STOP_DURATION = Rule(lambda x: 0.2 <= x <= 10.0, 'must be in [0.2, 10] s', (0.2, 10.0))
#: A hostname as RFC 1123 allows it (resolved when the bridge sends).
_HOSTNAME = re.compile(r'^(?=.{1,253}$)([A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?\.?)+$')

GRSIM_SPECS: Tuple[ParamSpec, ...] = (
    spec('grsim.address', STRING, '127.0.0.1', '',
         "The simulator's host (an IPv4 address or a host name) the commands go to."),
    spec('grsim.protocol', STRING, LEGACY, '',
         "'legacy': grSim_Packet to grsim.command_port; 'simulation': the league's "
         "ssl-simulation-protocol RobotControl to the team's control port (grSim and the "
         'ER-Force simulator).', choices=(LEGACY, SIMULATION)),
    spec('grsim.team', STRING, BLUE, '', "The robot's team.", choices=(BLUE, YELLOW)),
    spec('grsim.robot_id', INTEGER, 0, '', "The robot's id in its team.", ROBOT_ID),
    spec('grsim.source', STRING, 'plant', '',
         "'plant': send the body twist of our plant's ground_truth (of odom when there is "
         "none); 'cmd_vel': pass the commanded twist through (grSim's own dynamics).",
         choices=('plant', 'cmd_vel')),
    spec('grsim.command', STRING, LOCAL_VELOCITY, '',
         "'local_velocity': the body twist; 'wheel_speeds': grSim's four wheel speeds [rad/s] "
         'from grsim.wheel_radius, grsim.robot_radius and grsim.wheel_angles_deg.',
         choices=(LOCAL_VELOCITY, WHEEL_SPEEDS)),
    spec('grsim.use_stamped_cmd_vel', BOOL, False, '',
         'With grsim.source cmd_vel: cmd_vel is geometry_msgs/TwistStamped, not Twist.'),
    spec('grsim.command_rate_hz', DOUBLE, 100.0, 'Hz',
         'Commands sent per second, whatever the rates of the ROS topics.', COMMAND_RATE),
    spec('grsim.command_port', INTEGER, 20011, '', "grSim's legacy command port.", PORT),
    spec('grsim.blue_control_port', INTEGER, 10301, '',
         "The simulation protocol's control port of the blue team.", PORT),
    spec('grsim.yellow_control_port', INTEGER, 10302, '',
         "The simulation protocol's control port of the yellow team.", PORT),
    spec('grsim.watchdog_workaround', BOOL, True, '',
         "With every command, also send an empty RobotControl to the other team's control "
         "port: grSim (fe2bd29) zeroes a team's wheel speeds after each physics step while "
         "the OTHER team's port has been silent for 1 s, or ever (docs/grsim.md)."),
    spec('grsim.vision_address', STRING, '224.5.23.2', '',
         'Where vision arrives: a multicast group (joined; every client on the host gets a '
         'copy) or a unicast address of this host (one receiver only).'),
    spec('grsim.vision_port', INTEGER, 10020, '', 'The vision port (0: any free one).',
         LISTEN_PORT),
    spec('grsim.vision_timeout', DOUBLE, 0.5, 's',
         'No detection of the robot for this long: a stale vision (diagnostics WARN), and the '
         'next twist is not differentiated across the gap.', POSITIVE),
    spec('grsim.source_timeout', DOUBLE, 0.1, 's',
         'The source silent for this long stops the robot (zeros for grsim.stop_duration).',
         POSITIVE),
    spec('grsim.stop_duration', DOUBLE, 0.5, 's',
         'How long zeros are streamed to stop the robot (source silent, shutdown): grSim '
         'brakes at its own cap (4 m/s^2 in Parsian.ini), so one zero does not stop it.',
         STOP_DURATION),
    spec('grsim.wheel_radius', DOUBLE, 0.027, 'm',
         "grSim's wheel radius (Parsian.ini; 0.0325 is its code default without a team "
         'file).', POSITIVE),
    spec('grsim.robot_radius', DOUBLE, 0.09, 'm',
         "grSim's robot radius, its kinematics' wheel distance (Parsian.ini).", POSITIVE),
    spec('grsim.wheel_angles_deg', DOUBLE_ARRAY, [60.0, 135.0, 225.0, 300.0], 'deg',
         "grSim's wheels 1..4, counter-clockwise from forward (Parsian.ini).", length=4),
)


@dataclass(frozen=True)
class GrsimParams:
    """The bridge's options (see :data:`GRSIM_SPECS` for each)."""

    address: str
    protocol: str
    team: str
    robot_id: int
    source: str
    command: str
    use_stamped_cmd_vel: bool
    command_rate_hz: float
    command_port: int
    blue_control_port: int
    yellow_control_port: int
    watchdog_workaround: bool
    vision_address: str
    vision_port: int
    vision_timeout: float
    source_timeout: float
    stop_duration: float
    wheel_radius: float
    robot_radius: float
    wheel_angles_deg: Tuple[float, ...]

    @property
    def geometry(self) -> GrsimGeometry:
        """Return grSim's robot as these parameters give it."""
        return GrsimGeometry(self.wheel_radius, self.robot_radius, self.wheel_angles_deg)

    def encoder(self) -> CommandEncoder:
        """Return the command encoder these parameters ask for."""
        return CommandEncoder(self.protocol, self.command, self.team, self.robot_id,
                              self.geometry, self.command_port, self.blue_control_port,
                              self.yellow_control_port, self.watchdog_workaround)

    @property
    def vision_is_multicast(self) -> bool:
        """Return whether the vision address is a multicast group."""
        return ipaddress.IPv4Address(self.vision_address).is_multicast


def _grsim_params(values: Mapping[str, Any], built: Mapping[str, Any]) -> GrsimParams:
    raw = section_values(values, 'grsim.')
    raw['wheel_angles_deg'] = tuple(raw['wheel_angles_deg'])
    params = GrsimParams(**raw)
    if not _HOSTNAME.match(params.address):
        raise ConfigError('grsim.address', 'must be an IPv4 address or a host name',
                          params.address)
    try:
        ipaddress.IPv4Address(params.vision_address)
    except ValueError:
        raise ConfigError('grsim.vision_address', 'must be an IPv4 address (a multicast '
                          'group, or an address of this host)', params.vision_address) from None
    matrix = params.geometry.wheel_matrix()
    if np.linalg.matrix_rank(matrix) < 3 or not math.isfinite(np.linalg.cond(matrix)) or \
            np.linalg.cond(matrix / np.array([1.0, 1.0, params.robot_radius])) > 100.0:
        raise ConfigError('grsim.wheel_angles_deg', 'must move the robot in every direction '
                          '(cond(M) at most 100)', list(params.wheel_angles_deg))
    if params.source_timeout * params.command_rate_hz < 1.0:
        raise ConfigError('grsim.source_timeout', 'must be at least one command period '
                          f'(1 / grsim.command_rate_hz = {1.0 / params.command_rate_hz:g} s)',
                          params.source_timeout)
    return params


#: The bridge's section.
GRSIM_SECTION = Section('grsim', GRSIM_SPECS, _grsim_params)
#: What the bridge validates and declares; it applies the ``runtime`` ones while running.
GRSIM_SCHEMA = Schema(GRSIM_SECTION, runtime=(
    'grsim.command', 'grsim.watchdog_workaround', 'grsim.vision_timeout',
    'grsim.source_timeout', 'grsim.stop_duration'))
