"""
The grSim protocols without ROS: commands, vision, paths, the grsim.* schema, the generated code.

Oracles: grSim's own formula for its wheel speeds (``Robot::setSpeed``, written out here with
its default team file's numbers, not through our kinematics), the generated classes to decode
what we encode, SE(2) arcs integrated by :func:`se2.advance_pose` for the differentiated twist,
and hand-computed weighted means for the camera merge.
"""

import filecmp
import math
import os

from conftest import ROOT
from google.protobuf.message import DecodeError
from numpy.testing import assert_allclose
import pytest
from ssl_omni_control.model import se2
from ssl_omni_control.model.schema import ConfigError
from ssl_omni_sim.grsim import codec
from ssl_omni_sim.grsim.paths import format_path_report, PathComparison, relative_pose
from ssl_omni_sim.grsim.proto import generate
from ssl_omni_sim.grsim.proto import grsim_legacy_pb2, ssl_simulation_robot_control_pb2
from ssl_omni_sim.grsim.proto import ssl_vision_pb2
from ssl_omni_sim.grsim.schema import GRSIM_SCHEMA
from ssl_omni_sim.grsim.vision import (body_twist_between, CameraView, decode_vision, Detection,
                                       FrameMerger, MERGE_TIMEOUT, VisionPacketError,
                                       VisionTracker)

#: float32 on the wire: about 7 significant digits.
FLOAT32 = dict(rtol=1e-6, atol=1e-6)
TWIST = (0.7, -0.3, 2.5)


def grsim_wheel_speeds(vx, vy, vw, radius=0.027, robot_radius=0.09,
                       angles=(60.0, 135.0, 225.0, 300.0)):
    """Return grSim's wheel speeds 1..4 [rad/s] as its Robot::setSpeed computes them."""
    return [(robot_radius * vw - vx * math.sin(math.radians(a)) + vy * math.cos(math.radians(a)))
            / radius for a in angles]


# -- generated code --------------------------------------------------------------------------

def test_the_committed_modules_are_what_protoc_generates(tmp_path):
    """Regenerating from the .proto files gives the committed *_pb2.py, byte for byte."""
    texts = generate.generate(str(tmp_path))
    assert sorted(texts) == sorted(generate.generated_name(name)
                                   for name in generate.PROTO_FILES)
    for module, text in texts.items():
        regenerated = tmp_path / ('regenerated_' + module)
        regenerated.write_text(text, encoding='utf-8')
        committed = os.path.join(ROOT, 'ssl_omni_sim', 'grsim', 'proto', module)
        assert filecmp.cmp(regenerated, committed, shallow=False), (
            f'{module} is stale: run python -m ssl_omni_sim.grsim.proto.generate')


def test_field_numbers_are_the_leagues():
    """Spot checks of the wire numbers against the league's definitions."""
    command = grsim_legacy_pb2.grSim_Robot_Command.DESCRIPTOR.fields_by_name
    assert [command[f].number for f in ('id', 'veltangent', 'velnormal', 'velangular',
                                        'wheelsspeed', 'wheel1', 'wheel4')] == [
        1, 4, 5, 6, 8, 9, 12]
    wheels = ssl_simulation_robot_control_pb2.MoveWheelVelocity.DESCRIPTOR.fields_by_name
    assert [wheels[f].number for f in codec.SIMULATION_WHEEL_FIELDS] == [1, 2, 3, 4]
    move = ssl_simulation_robot_control_pb2.RobotMoveCommand.DESCRIPTOR.fields_by_name
    assert move['wheel_velocity'].number == 1 and move['local_velocity'].number == 2
    frame = ssl_vision_pb2.SSL_DetectionFrame.DESCRIPTOR.fields_by_name
    assert [frame[f].number for f in ('t_capture', 'camera_id', 'robots_yellow',
                                      'robots_blue')] == [2, 4, 6, 7]


# -- commands --------------------------------------------------------------------------------

@pytest.mark.parametrize('team', ['blue', 'yellow'])
def test_legacy_twist_decodes_to_the_command(team):
    """grSim_Packet: id, team, the body twist in m/s and rad/s, no wheel speeds."""
    packet = grsim_legacy_pb2.grSim_Packet()
    packet.ParseFromString(codec.encode_legacy(7, team, TWIST, timestamp=12.5))
    assert packet.IsInitialized()
    commands = packet.commands
    assert commands.isteamyellow == (team == 'yellow') and commands.timestamp == 12.5
    (command,) = commands.robot_commands
    assert command.id == 7 and not command.wheelsspeed and not command.HasField('wheel1')
    assert_allclose([command.veltangent, command.velnormal, command.velangular], TWIST,
                    **FLOAT32)
    assert command.kickspeedx == 0.0 and not command.spinner


def test_legacy_wheel_speeds_are_grsims_wheels_in_rad_per_s():
    """wheel1..wheel4 are grSim's wheels 1..4 at 60, 135, 225, 300 deg, in rad/s."""
    encoder = GRSIM_SCHEMA.build({'grsim.command': 'wheel_speeds'}).grsim.encoder()
    packet = grsim_legacy_pb2.grSim_Packet()
    packet.ParseFromString(encoder.encode(TWIST))
    (command,) = packet.commands.robot_commands
    assert command.wheelsspeed
    assert_allclose([command.wheel1, command.wheel2, command.wheel3, command.wheel4],
                    grsim_wheel_speeds(*TWIST), **FLOAT32)


def test_simulation_wheel_fields_are_mirrored_against_the_geometry():
    """Forward: front_right carries grSim's wheel 1 (60 deg, front-LEFT), so it is negative."""
    data = codec.encode_simulation(3, (1.0, 0.0, 0.0),
                                   wheel_speeds=codec.GrsimGeometry().wheel_speeds((1, 0, 0)))
    control = ssl_simulation_robot_control_pb2.RobotControl()
    control.ParseFromString(data)
    (command,) = control.robot_commands
    wheels = command.move_command.wheel_velocity
    assert command.id == 3 and command.move_command.WhichOneof('command') == 'wheel_velocity'
    # Forward at 1 m/s: -sin(60 deg) / 0.027 m on grSim's wheel 1; a robot whose front_right
    # is its real front-right wheel (300 deg) would get +32.08 there and drive backwards.
    assert_allclose(wheels.front_right, -math.sin(math.radians(60)) / 0.027, rtol=1e-6)
    assert_allclose([getattr(wheels, f) for f in codec.SIMULATION_WHEEL_FIELDS],
                    grsim_wheel_speeds(1.0, 0.0, 0.0), **FLOAT32)
    assert wheels.front_right < 0 < wheels.front_left


def test_simulation_local_velocity_and_ports():
    """The twist as MoveLocalVelocity; blue to 10301, yellow to 10302, keepalive across."""
    for team, port, other in (('blue', 10301, 10302), ('yellow', 10302, 10301)):
        params = GRSIM_SCHEMA.build({'grsim.protocol': 'simulation', 'grsim.team': team,
                                     'grsim.robot_id': 5}).grsim
        encoder = params.encoder()
        assert (encoder.port, encoder.keepalive_port) == (port, other)
        control = ssl_simulation_robot_control_pb2.RobotControl()
        control.ParseFromString(encoder.encode(TWIST))
        move = control.robot_commands[0].move_command.local_velocity
        assert control.robot_commands[0].id == 5
        assert_allclose([move.forward, move.left, move.angular], TWIST, **FLOAT32)
    legacy = GRSIM_SCHEMA.build({'grsim.team': 'yellow'}).grsim.encoder()
    assert (legacy.port, legacy.keepalive_port) == (20011, 10301)
    off = GRSIM_SCHEMA.build({'grsim.watchdog_workaround': False}).grsim.encoder()
    assert off.keepalive_port is None
    keepalive = ssl_simulation_robot_control_pb2.RobotControl()
    keepalive.ParseFromString(codec.encode_keepalive())
    assert len(keepalive.robot_commands) == 0


@pytest.mark.parametrize('twist', [(math.nan, 0, 0), (0, math.inf, 0), (1, 2)])
def test_a_bad_twist_is_refused(twist):
    """Non-finite or short twists raise CommandError for either protocol."""
    with pytest.raises(codec.CommandError, match='3 finite numbers'):
        codec.encode_legacy(0, 'blue', twist)
    with pytest.raises(codec.CommandError, match='3 finite numbers'):
        codec.encode_simulation(0, twist)


def test_bad_wheel_speeds_are_refused():
    """Wheel speeds must be 4 finite numbers."""
    with pytest.raises(codec.CommandError, match='4 finite numbers'):
        codec.encode_legacy(0, 'blue', (0, 0, 0), wheel_speeds=[1.0, 2.0, 3.0])
    with pytest.raises(codec.CommandError, match='4 finite numbers'):
        codec.encode_simulation(0, (0, 0, 0), wheel_speeds=[1.0, 2.0, math.nan, 0.0])


# -- vision ----------------------------------------------------------------------------------

def vision_packet(camera_id, t_capture, blue=(), yellow=(), frame_number=1):
    """Return an SSL_WrapperPacket's bytes; robots as (id, x_mm, y_mm, psi, confidence)."""
    wrapper = ssl_vision_pb2.SSL_WrapperPacket()
    frame = wrapper.detection
    frame.frame_number, frame.t_capture, frame.t_sent = frame_number, t_capture, t_capture
    frame.camera_id = camera_id
    for field, robots in (('robots_blue', blue), ('robots_yellow', yellow)):
        for robot_id, x, y, psi, confidence in robots:
            robot = getattr(frame, field).add(confidence=confidence, robot_id=robot_id, x=x,
                                              y=y, pixel_x=0.0, pixel_y=0.0)
            if psi is not None:
                robot.orientation = psi
    return wrapper.SerializeToString()


def test_decode_keeps_only_our_robot_in_metres():
    """Robot 2 of blue, mm to m; robot 2 of yellow and robot 3 of blue are ignored."""
    data = vision_packet(1, 5.0, blue=[(2, 1500.0, -250.0, 0.5, 0.9), (3, 0.0, 0.0, 0.0, 1.0)],
                         yellow=[(2, -100.0, 100.0, 1.0, 1.0)])
    view = decode_vision(data, team='blue', robot_id=2)
    assert (view.camera_id, view.t_capture) == (1, 5.0)
    (detection,) = view.detections
    assert_allclose([detection.x, detection.y, detection.orientation, detection.confidence],
                    [1.5, -0.25, 0.5, 0.9], **FLOAT32)
    yellow = decode_vision(data, team='yellow', robot_id=2).detections
    assert_allclose([yellow[0].x, yellow[0].y], [-0.1, 0.1], **FLOAT32)
    assert decode_vision(data, team='yellow', robot_id=3).detections == ()


def test_a_packet_without_detection_is_no_error():
    """An empty wrapper (as a geometry-only packet is to us) gives None."""
    assert decode_vision(ssl_vision_pb2.SSL_WrapperPacket().SerializeToString(),
                         team='blue', robot_id=0) is None


@pytest.mark.parametrize('data,match', [
    (codec.encode_legacy(0, 'blue', (1.0, 0.0, 0.0)), 'no SSL-Vision packet'),
    (codec.encode_simulation(0, (1.0, 0.0, 0.0)), 'no SSL-Vision packet'),
    (b'\xff\xff\xff\xff', 'no protobuf message'),
    (b'GET / HTTP/1.1\r\n', 'no protobuf message'),
    (vision_packet(0, 1.0, blue=[(0, math.nan, 0.0, 0.0, 1.0)]), 'non-finite'),
    (vision_packet(0, 1.0, blue=[(0, 1e6, 0.0, 0.0, 1.0)]), 'off any field'),
])
def test_foreign_and_malformed_packets_raise(data, match):
    """Other protocols, garbage and impossible detections are VisionPacketError."""
    with pytest.raises(VisionPacketError, match=match):
        decode_vision(data, team='blue', robot_id=0)


def test_a_foreign_packet_really_is_no_vision_packet():
    """The oracle for the case above: protobuf itself finds required fields missing."""
    wrapper = ssl_vision_pb2.SSL_WrapperPacket()
    try:
        wrapper.ParseFromString(codec.encode_legacy(0, 'blue', (1.0, 0.0, 0.0)))
    except DecodeError:
        return
    assert not wrapper.IsInitialized()


def view(camera, t, *detections):
    """Return a CameraView of detections (x, y, psi, confidence)."""
    return CameraView(camera, 1, t, tuple(Detection(*d) for d in detections))


def test_cameras_of_one_frame_merge_by_confidence():
    """Two cameras see the robot; the pose is their weighted mean, the heading circular."""
    merger = FrameMerger()
    merger.add(view(0, 0.9), 0.0)                   # the first frame: cameras 0 and 1 known
    merger.add(view(1, 0.9), 0.0)
    merger.expire(1.0)
    assert merger.add(view(0, 1.0, (1.0, 2.0, 3.1, 0.75)), 0.0) == []
    (frame,) = merger.add(view(1, 1.0, (1.2, 2.4, -3.1, 0.25)), 0.0)
    assert frame.cameras == (0, 1) and frame.t_capture == 1.0
    expected_heading = math.atan2(0.75 * math.sin(3.1) + 0.25 * math.sin(-3.1),
                                  0.75 * math.cos(3.1) + 0.25 * math.cos(-3.1))
    assert_allclose(frame.pose, (1.05, 2.1, expected_heading), rtol=1e-12)
    assert abs(frame.pose[2]) > 3.1     # across +-pi, not the arithmetic mean 1.55


def test_a_frame_completes_once_every_known_camera_reported():
    """After a frame of cameras 0-3, the next completes with its fourth camera, not before."""
    merger = FrameMerger()
    # The very first frame waits for the next one (which cameras there are is not known yet).
    for camera in range(4):
        assert merger.add(view(camera, 1.0, (0.0, 0.0, 0.0, 1.0)), 0.0) == []
    assert merger.add(view(0, 1.0, (0.0, 0.0, 0.0, 1.0)), 0.0) == []   # again: dropped
    assert merger.late_views == 1
    (first,) = merger.add(view(0, 1.1, (0.1, 0.0, 0.0, 1.0)), 0.0)
    assert first.cameras == (0, 1, 2, 3) and first.t_capture == 1.0
    for camera in range(1, 3):
        assert merger.add(view(camera, 1.1, (0.1, 0.0, 0.0, 1.0)), 0.0) == []
    (frame,) = merger.add(view(3, 1.1), 0.0)
    assert frame.cameras == (0, 1, 2, 3)
    assert_allclose(frame.pose, (0.1, 0.0, 0.0), rtol=1e-12)


def test_a_frame_missing_a_camera_is_published_by_the_next_or_on_expiry():
    """A camera that stopped: the frame goes out when a later one starts, or after a timeout."""
    merger = FrameMerger()
    for camera in range(2):
        merger.add(view(camera, 1.0, (0.0, 0.0, 0.0, 1.0)), 0.0)
    (first,) = merger.add(view(0, 2.0, (1.0, 0.0, 0.0, 1.0)), 10.0)
    assert first.cameras == (0, 1)
    assert merger.expire(10.0 + MERGE_TIMEOUT / 2) == []
    (frame,) = merger.expire(10.0 + 2 * MERGE_TIMEOUT)
    assert frame.cameras == (0,) and frame.pose == (1.0, 0.0, 0.0)
    (frame,) = merger.add(view(0, 3.0, (2.0, 0.0, 0.0, 1.0)), 20.0) + \
        merger.add(view(1, 3.0), 20.0)
    assert frame.pose == (2.0, 0.0, 0.0)


def test_a_simulator_restart_starts_the_frames_again():
    """A capture time far behind the last frame is a new clock, not a late view."""
    merger = FrameMerger()
    merger.add(view(0, 50.0, (0.0, 0.0, 0.0, 1.0)), 0.0)
    old, new = merger.add(view(0, 0.5, (1.0, 0.0, 0.0, 1.0)), 1.0)
    assert (old.t_capture, new.t_capture, merger.late_views) == (50.0, 0.5, 0)


@pytest.mark.parametrize('twist', [(0.8, 0.0, 0.0), (0.5, -0.3, 2.0), (0.0, 0.0, -6.0),
                                   (1.5, 0.4, 12.0)])
def test_the_differentiated_twist_is_the_arcs(twist):
    """Poses on an exact SE(2) arc give back its body twist."""
    dt = 1.0 / 60.0
    start = (0.3, -1.2, 2.9)
    end = se2.advance_pose(start, twist[0] * dt, twist[1] * dt, twist[2] * dt, twist, twist, dt)
    assert_allclose(body_twist_between(start, end, dt), twist, rtol=1e-9, atol=1e-9)


def test_the_tracker_publishes_pose_and_twist_per_frame():
    """60 Hz frames of a robot on an arc: the first without a twist, then the arc's twist."""
    twist, dt = (0.6, 0.1, 1.5), 1.0 / 60.0
    tracker = VisionTracker(team='yellow', robot_id=4, max_gap=0.2)
    pose, samples = (1.0, 0.5, 0.2), []
    for step in range(5):
        data = vision_packet(0, step * dt, yellow=[(4, pose[0] * 1000, pose[1] * 1000,
                                                    pose[2], 1.0)])
        samples += tracker.feed(data, 0.0)
        pose = se2.advance_pose(pose, twist[0] * dt, twist[1] * dt, twist[2] * dt, twist,
                                twist, dt)
    assert len(samples) == 5 and samples[0].twist is None
    for sample in samples[1:]:
        assert_allclose(sample.twist, twist, rtol=2e-3, atol=2e-3)   # float32 mm on the wire
    gap = tracker.feed(vision_packet(0, 1.0, yellow=[(4, 0.0, 0.0, 0.0, 1.0)]), 0.0)
    assert gap[0].twist is None                                      # 0.93 s > max_gap
    with pytest.raises(VisionPacketError):
        tracker.feed(b'\xff\xff', 0.0)
    tracker.feed(vision_packet(0, 1.1, blue=[(4, 0.0, 0.0, 0.0, 1.0)]), 0.0)
    assert (tracker.datagrams, tracker.dropped, tracker.frames_without_robot) == (8, 1, 1)


# -- paths -----------------------------------------------------------------------------------

def test_relative_pose_is_in_the_start_frame():
    """A robot facing +y that drives 1 m forward has moved (1, 0) in its start frame."""
    assert_allclose(relative_pose((1.0, 2.0, math.pi / 2), (1.0, 3.0, math.pi / 2)),
                    (1.0, 0.0, 0.0), atol=1e-12)


def test_the_paths_distance_from_the_start():
    """Plant from the origin, the simulator from where it placed the robot."""
    paths = PathComparison()
    assert math.isnan(paths.distance) and paths.report().samples == 0
    assert 'no vision' in format_path_report(paths.report())
    paths.add(0.0, (0.0, 0.0, 0.0), (-1.5, 1.12, math.pi))
    distance = paths.add(1.0, (1.0, 0.0, 0.0), (-2.4, 1.12, math.pi))   # 0.9 m forward
    assert_allclose(distance, 0.1, rtol=1e-12)
    report = paths.report()
    assert report.samples == 2 and report.max_distance_m == pytest.approx(0.1)
    assert_allclose(report.simulator_end, (0.9, 0.0, 0.0), atol=1e-12)
    assert 'end-point distance 0.1000 m' in format_path_report(report)


# -- the schema ------------------------------------------------------------------------------

@pytest.mark.parametrize('name,value,match', [
    ('grsim.protocol', 'udp', 'must be one of legacy, simulation'),
    ('grsim.team', 'red', 'must be one of blue, yellow'),
    ('grsim.robot_id', 16, r'robot id in \[0, 15\]'),
    ('grsim.command_rate_hz', 0.0, r'must be in \(0, 1000\]'),
    ('grsim.command_port', 0, r'UDP port in \[1, 65535\]'),
    ('grsim.vision_port', 70000, r'UDP port in \[0, 65535\]'),
    ('grsim.stop_duration', 0.1, r'must be in \[0.2, 10\] s'),
    ('grsim.source_timeout', 0.001, 'at least one command period'),
    ('grsim.address', 'not an address!', 'IPv4 address or a host name'),
    ('grsim.vision_address', 'vision.local', 'must be an IPv4 address'),
    ('grsim.wheel_angles_deg', [0.0, 0.0, 180.0, 180.0], 'every direction'),
    ('grsim.wheel_angles_deg', [60.0, 135.0, 225.0], 'must have 4 elements'),
    ('grsim.wheel_radius', -0.027, 'must be > 0'),
    ('grsim.sorce', 'plant', "did you mean 'grsim.source'"),
])
def test_every_rule_of_the_section(name, value, match):
    """Each bad value is a ConfigError naming the parameter and the rule."""
    with pytest.raises(ConfigError, match=match) as error:
        GRSIM_SCHEMA.build({name: value})
    assert name in str(error.value)


def test_the_defaults_are_grsims():
    """Defaults: loopback legacy at 100 Hz, the league's vision group, Parsian.ini's robot."""
    params = GRSIM_SCHEMA.build({}).grsim
    assert (params.address, params.protocol, params.command_rate_hz) == (
        '127.0.0.1', 'legacy', 100.0)
    assert (params.vision_address, params.vision_port) == ('224.5.23.2', 10020)
    assert params.vision_is_multicast
    assert params.geometry == codec.GrsimGeometry(0.027, 0.09, (60.0, 135.0, 225.0, 300.0))
