"""
``ssl_omni run --grsim`` end to end, against a fake simulator in the test.

The command runs as a subprocess, as a user runs it, with a params file whose ``grsim:``
section points the bridge at the fake's ports on loopback. The fake (a thread here, no ROS)
decodes every command datagram with the generated classes, integrates the body twist of the
newest command to its robot (blue 0) over the time to the next one, exactly, from a start pose
of its own in the field, and sends SSL-Vision frames built with the definitions (four
cameras, two of which see the robot, with a decoy of another id standing still and one of
the other team mirrored) at 60 Hz, as grSim does. So the simulator follows our plant exactly,
and the run's report must find the two paths together up to the link's pacing.
"""

import json
import math
import os
import select
import subprocess
import sys
import threading
import time

from conftest import REPORT_CONFIG
import numpy as np
import pytest
from ssl_omni_control.model.se2 import wrap_angle
from ssl_omni_sim.grsim.paths import relative_pose
from ssl_omni_sim.grsim.proto import grsim_legacy_pb2, ssl_simulation_robot_control_pb2
from test_grsim_bridge import udp_socket
from test_grsim_protocol import vision_packet
from test_grsim_real import free_ports

pytestmark = pytest.mark.ros

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), '..')
#: Gentle: 0.3 m/s forward, then 0.2 m/s to the left, then at rest (both paths stand still
#: at the end, so the delay of the link does not count in the end distance).
SCENARIO = """\
duration: 2.4
segments:
  - {t: 0.0, twist: [0.3, 0.0, 0.0]}
  - {t: 1.0, twist: [0.0, 0.2, 0.0]}
  - {t: 1.6, twist: [0.0, 0.0, 0.0]}
"""
COMMAND_RATE_HZ = 50.0
STOP_DURATION = 0.4
VISION_RATE_HZ = 60.0
#: Where the fake's robot starts in the field [m, m, rad]: turned, so that the report's paths
#: (from the start, in the robot's frame) are only equal if the frames are handled right.
START = (-1.0, 0.5, 2.0)


def advance(pose, twist, seconds):
    """Return ``pose`` [x, y, psi] after a constant body ``twist`` for ``seconds`` (an arc)."""
    x, y, psi = pose
    v, v_n, omega = twist
    turned = omega * seconds
    if abs(turned) < 1e-9:
        along, across = seconds, 0.0
    else:
        along, across = math.sin(turned) / omega, (1.0 - math.cos(turned)) / omega
    # The displacement in the start frame: [along, -across; across, along] [v, v_n].
    dx, dy = along * v - across * v_n, across * v + along * v_n
    return (x + math.cos(psi) * dx - math.sin(psi) * dy,
            y + math.sin(psi) * dx + math.cos(psi) * dy, psi + turned)


class FakeSimulator(threading.Thread):
    """grSim's legacy command and control ports on loopback, and its vision at 60 Hz."""

    def __init__(self, vision_port: int):
        """Bind the ports; vision goes to ``vision_port`` on loopback."""
        super().__init__(daemon=True)
        self.command, self.blue, self.yellow = udp_socket(), udp_socket(), udp_socket()
        self.sender = udp_socket()
        self.vision_port = vision_port
        self.stopping = threading.Event()
        #: (arrival [monotonic s], isteamyellow, robot id, (veltangent, velnormal, velangular),
        #: wheelsspeed) of every robot command.
        self.commands = []
        self.keepalives = []        # (arrival, RobotControl) on the yellow port
        self.foreign = 0            # datagrams on the blue port (none expected)
        self.path = []              # (monotonic s, pose) of each frame sent
        self.pose, self.twist, self.since = START, (0.0, 0.0, 0.0), None

    def ports(self) -> dict:
        """Return the bridge's grsim.* names of the fake's ports."""
        return {'command_port': self.command.getsockname()[1],
                'blue_control_port': self.blue.getsockname()[1],
                'yellow_control_port': self.yellow.getsockname()[1]}

    def _integrate_to(self, now: float) -> None:
        if self.since is not None:
            self.pose = advance(self.pose, self.twist, now - self.since)
        self.since = now

    def _on_command(self, data: bytes, now: float) -> None:
        packet = grsim_legacy_pb2.grSim_Packet()
        packet.ParseFromString(data)
        assert packet.IsInitialized()
        for robot in packet.commands.robot_commands:
            twist = (robot.veltangent, robot.velnormal, robot.velangular)
            self.commands.append((now, packet.commands.isteamyellow, robot.id, twist,
                                  robot.wheelsspeed))
            if robot.id == 0 and not packet.commands.isteamyellow:
                # The newest command stands until the next one, as grSim's wheels keep it.
                self._integrate_to(now)
                self.twist = twist

    def _send_frame(self, now: float, frame: int) -> None:
        self._integrate_to(now)
        self.path.append((now, self.pose))
        x, y, psi = self.pose[0] * 1000.0, self.pose[1] * 1000.0, self.pose[2]
        t_capture = 1.0 + frame / VISION_RATE_HZ
        # A decoy of another id standing still, one of the other team mirrored.
        cameras = {0: [(0, x, y, psi, 0.9), (1, 400.0, -300.0, 0.0, 0.9)],
                   1: [(0, x, y, psi, 0.7)], 2: [], 3: []}
        for camera, blue in cameras.items():
            data = vision_packet(camera, t_capture, blue=blue, yellow=[(0, -x, -y, 0.0, 0.9)],
                                 frame_number=frame)
            try:
                self.sender.sendto(data, ('127.0.0.1', self.vision_port))
            except OSError:         # the bridge's port not bound yet
                pass

    def run(self) -> None:
        """Read commands as they come (their arrival times are the integration's), send frames."""
        frame, next_frame = 0, time.monotonic()
        names = {self.command: 'command', self.blue: 'blue', self.yellow: 'yellow'}
        while not self.stopping.is_set():
            ready, _, _ = select.select(list(names), [], [],
                                        max(0.0, next_frame - time.monotonic()))
            for sock in ready:
                data, now = sock.recv(65535), time.monotonic()
                if names[sock] == 'command':
                    self._on_command(data, now)
                elif names[sock] == 'yellow':
                    keepalive = ssl_simulation_robot_control_pb2.RobotControl()
                    keepalive.ParseFromString(data)
                    self.keepalives.append((now, keepalive))
                else:
                    self.foreign += 1
            now = time.monotonic()
            if now >= next_frame:
                self._send_frame(now, frame)
                frame += 1
                next_frame += 1.0 / VISION_RATE_HZ

    def close(self) -> None:
        """Stop the thread and close every socket."""
        self.stopping.set()
        self.join(timeout=5.0)
        for sock in (self.command, self.blue, self.yellow, self.sender):
            sock.close()


@pytest.fixture(scope='module')
def run(tmp_path_factory):
    """Run ``ssl_omni run --grsim --json`` once against the fake; return (result, fake)."""
    folder = tmp_path_factory.mktemp('grsim_run')
    scenario = folder / 'gentle.yaml'
    scenario.write_text(SCENARIO)
    (vision_port,) = free_ports(1)
    fake = FakeSimulator(vision_port)
    grsim = {**fake.ports(), 'vision_address': '127.0.0.1', 'vision_port': vision_port,
             'command_rate_hz': COMMAND_RATE_HZ, 'stop_duration': STOP_DURATION}
    config = folder / 'with_grsim.yaml'
    config.write_text(open(REPORT_CONFIG, encoding='utf-8').read().replace(
        '  ros__parameters:\n', '  ros__parameters:\n    grsim:\n' + ''.join(
            f'      {name}: {json.dumps(value)}\n' for name, value in grsim.items()), 1))
    fake.start()
    try:
        started = time.monotonic()
        result = subprocess.run(
            [sys.executable, '-m', 'ssl_omni_sim.cli.main', 'run', '--config', str(config),
             '--scenario', str(scenario), '--grsim', '--json'],
            capture_output=True, text=True, timeout=120, cwd=ROOT)
        print(f'ssl_omni run --grsim: {time.monotonic() - started:.1f} s wall')
    finally:
        fake.close()
    return result, fake


def report_of(run) -> dict:
    """Return the run's JSON report (the run must have exited 0)."""
    result, _ = run
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout)


def test_exit_0_and_the_grsim_figures(run):
    """Exit 0; --json has the run's report and a "grsim" object of finite figures."""
    report = report_of(run)
    assert report['duration'] == pytest.approx(2.4)
    grsim = report['grsim']
    assert set(grsim) == {'samples', 'end_distance_m', 'max_distance_m',
                          'end_heading_difference_rad', 'plant_end', 'simulator_end'}
    figures = [grsim['end_distance_m'], grsim['max_distance_m'],
               grsim['end_heading_difference_rad'], *grsim['plant_end'],
               *grsim['simulator_end']]
    assert all(math.isfinite(value) for value in figures), grsim
    # The fake sent 60 frames a second over the run's 2.4 s, and some before and after.
    assert grsim['samples'] >= 0.7 * VISION_RATE_HZ * 2.4, grsim


def test_commands_go_to_blue_0_at_the_command_rate(run):
    """Every command is a body twist to blue 0, at 50 Hz while driving; keepalives on yellow."""
    _, fake = run
    commands = fake.commands
    assert len(commands) > COMMAND_RATE_HZ * 2.0
    assert {(yellow, robot_id, wheels) for _, yellow, robot_id, _, wheels in commands} == \
        {(False, 0, False)}
    times = np.array([c[0] for c in commands])
    # The run's part (the shutdown's zeros are sent by a sleep loop, not the timer).
    moving = [i for i, c in enumerate(commands) if any(c[3])]
    span = times[moving[-1]] - times[moving[0]]
    rate = (moving[-1] - moving[0]) / span
    print(f'command rate {rate:.1f} Hz over {span:.2f} s; largest gap '
          f'{np.diff(times).max() * 1e3:.0f} ms')
    assert 0.6 * COMMAND_RATE_HZ <= rate <= 1.2 * COMMAND_RATE_HZ
    # The watchdog workaround: an empty RobotControl to the other team's port with each.
    assert len(fake.keepalives) >= len(commands) - 2
    assert all(len(k.robot_commands) == 0 for _, k in fake.keepalives)
    assert fake.foreign == 0


def test_the_run_ends_with_a_stream_of_zeros(run):
    """The bridge's shutdown streams exact zeros for grsim.stop_duration, and they are last."""
    _, fake = run
    commands = fake.commands
    last_moving = max(i for i, c in enumerate(commands) if any(c[3]))
    zeros = commands[last_moving + 1:]
    assert zeros, 'no zero command after the last moving one'
    span = zeros[-1][0] - zeros[0][0]
    print(f'{len(zeros)} zeros over {span:.3f} s at the end')
    assert span >= 0.2 and span >= STOP_DURATION - 2.0 / COMMAND_RATE_HZ
    assert len(zeros) >= 0.8 * STOP_DURATION * COMMAND_RATE_HZ
    assert fake.twist == (0.0, 0.0, 0.0)


def test_the_reported_simulator_path_is_the_fakes(run):
    """The report's simulator end is a pose of the fake's path, from its start, in metres."""
    grsim = report_of(run)['grsim']
    _, fake = run
    # The report's start is the fake's pose when the bridge first paired a frame with the
    # plant, within a merged frame (<= 33 ms) of the plant's start: the fake may have begun to
    # follow it, at most 0.5 * 4 m/s^2 * (33 ms)^2 = 2.2 mm (the controller's acceleration).
    assert fake.path[0][1] == START
    moved = [relative_pose(START, pose) for _, pose in fake.path]
    gaps = [math.hypot(x - grsim['simulator_end'][0], y - grsim['simulator_end'][1])
            for x, y, _ in moved]
    nearest = int(np.argmin(gaps))
    print(f'simulator_end {grsim["simulator_end"]}; nearest fake frame {moved[nearest]} '
          f'({gaps[nearest] * 1e3:.3f} mm), {len(moved) - 1 - nearest} frames before its last')
    assert gaps[nearest] < 2.2e-3
    # It went somewhere: the commanded path ends 0.32 m away (runs here: 0.25-0.44 m); the
    # decoy of id 1 stands still, so the wrong robot's path would end at the start.
    assert math.hypot(*grsim['simulator_end'][:2]) > 0.1
    assert abs(wrap_angle(grsim['simulator_end'][2] - moved[nearest][2])) < 0.02


#: The loop rang when more of its commands than this were at the current limit (the gentle
#: scenario saturates none in lockstep: 0.0).
RANG_SATURATED_FRACTION = 0.05
#: Beyond this bound the run could not tell a wrong sign of the 0.12 m to the left.
USEFUL_BOUND_M = 0.05


def test_our_plant_and_the_fake_simulators_path_agree(run):
    """
    The fake follows the commands exactly: the end points agree up to the link's pacing.

    The fake holds each sample of the plant's twist from its arrival to the next one's. Both
    paths are at rest at the end, so a constant delay cancels; what remains is the hold (the
    twist's change within one interval) and the interval's wobble, each at most the largest
    interval times the twist's total variation, and a heading error (likewise bounded by
    omega's variation) turning the path: ``2 gap TV(v) + gap TV(omega) L + 2 mm``. That bound
    holds for a twist that is smooth at the command rate; a loop that rang (a twist that
    changes within one command period) aliases and is no test of the link.
    """
    report = report_of(run)
    grsim = report['grsim']
    _, fake = run
    driving = [c for c in fake.commands if c[0] <= fake.commands[-1][0] - STOP_DURATION]
    times = np.array([c[0] for c in driving])
    twists = np.array([c[3] for c in driving])
    gap = float(np.diff(times).max())
    variation = float(np.hypot(*np.diff(twists[:, :2], axis=0).T).sum())
    turn_variation = float(np.abs(np.diff(twists[:, 2])).sum())
    length = float(np.hypot(*(twists[:-1, :2] * np.diff(times)[:, None]).T).sum())
    bound = 2.0 * gap * variation + gap * turn_variation * length + 0.002
    figures = (f'end distance {grsim["end_distance_m"]:.4f} m, heading difference '
               f'{grsim["end_heading_difference_rad"]:.4f} rad, bound {bound:.4f} m '
               f'(largest command gap {gap * 1e3:.0f} ms, TV(v) {variation:.2f} m/s, '
               f'TV(omega) {turn_variation:.2f} rad/s, path {length:.3f} m), saturated '
               f'{report["saturated_fraction"]:.1%} of the time')
    print(figures)
    if report['saturated_fraction'] > RANG_SATURATED_FRACTION or bound > USEFUL_BOUND_M:
        pytest.skip('the real-time loop rang or lost its pace on this machine (a known issue '
                    f'of --realtime, README): {figures}')
    assert grsim['end_distance_m'] <= bound, figures
