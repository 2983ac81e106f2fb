"""
Speed of the nodes over real DDS, each node a separate process started as a user runs it.

Every phase starts fresh processes in a private ROS domain and stops them afterwards. The
phases with a 1 kHz timer run :mod:`bench.tick_floor` beside them during the unprobed window:
the share of 1 kHz periods a bare sleep loop served at that same time, the machine's ceiling
for the timer's rate.

0. :mod:`bench.tick_floor` alone (and its C twin where a compiler is found), before any node.
1. ``omni_plant`` free-running (``plant.real_time_factor:=0.0``) alone: steps per wall
   second from two samples of /clock, ``(simulated time advanced) * rate_hz / wall time``.
2. ``omni_plant`` and ``omni_controller`` at 1 kHz in real time, with the reactive echo node
   (:mod:`bench.echo_node`, namespace /echo) beside them. cmd_vel alternates between +0.5 and
   -0.5 m/s forward every 100 ms, for the controller and the echo node in turn (50 ms apart).

   a. Unprobed: this process reads only the 1 Hz diagnostics and two /clock samples: the
      plant's rate, the controller's own achieved rate and period jitter, CPU per process.
   b. Probed: this process also subscribes ``wheel_current_commands`` (reliable, depth 1, as
      the plant): the rate and inter-arrival jitter at a subscriber, and the latency from the
      call that publishes a cmd_vel to the DDS reception of the first current command whose
      forward component (along the forward sign pattern ``[-, -, +, +]``) has the new sign,
      for the controller and the echo node. The component, not the full sign pattern: it
      ignores the null-space part ``[+, -, +, -]`` (orthogonal to it), which oscillates when
      the loop delay is long; the acceleration feedforward flips the component on the first
      control step after a command, with or without that oscillation.
3. ``omni_plant`` with the echo node as a 1 kHz timer in the controller's place (the same I/O,
   no work): the floor of the rate, jitter and CPU figures of 2, measured the same way.

Times at a subscriber are the DDS reception stamps (``received_timestamp``), not the moment
this process runs the callback.
"""

import contextlib
import json
import os
import subprocess
import sys
import tempfile
import time
from typing import Callable, Dict, List, Optional, Sequence, Tuple

from bench import tick_floor
from bench.common import Figure, REPORT_CONFIG, ROOT
from bench.echo_node import STATUS_NAME as ECHO_STATUS
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Twist
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rosgraph_msgs.msg import Clock as ClockMsg
from std_msgs.msg import Float64MultiArray

BIN = os.path.dirname(sys.executable)
#: The nodes' QoS of cmd_vel, wheel_current_commands and /clock: reliable, keep the last.
COMMAND_QOS = QoSProfile(depth=1)
CONTROLLER_STATUS = 'omni_controller: wheel speed control'
ECHO_NAMESPACE = '/echo'
RATE_HZ = 1000.0
SPEED = 0.5
#: Period of the cmd_vel toggles; the targets take turns, so each toggles every 100 ms.
TOGGLE_PERIOD = 0.05
#: The forward sign pattern of the report's layout.
FORWARD = (-1.0, -1.0, 1.0, 1.0)
#: Longest wait for a node to come up [s].
START_TIMEOUT = 30.0
TARGET_RATE = f'>= {0.99 * RATE_HZ:g} Hz (99 % of {RATE_HZ:g})'
TIMER_FLOOR = 'bare rclpy 1 kHz timer node, same I/O, beside the plant'
MACHINE_FLOOR = 'bench.tick_floor loop at the same time'
ECHO_FLOOR = 'bare rclpy echo node, answers in its callback'
CLOCK_TICK = os.sysconf('SC_CLK_TCK')


def _progress(text: str) -> None:
    print(f'  {text}', file=sys.stderr)


def _percentiles(values: Sequence[float]) -> Tuple[float, float]:
    """Return the median and the 99th percentile, chosen as the controller chooses them."""
    ordered = sorted(values)
    if not ordered:
        return float('nan'), float('nan')
    return ordered[len(ordered) // 2], ordered[min(len(ordered) - 1, int(0.99 * len(ordered)))]


def _median(values: Sequence[float]) -> float:
    return _percentiles(values)[0]


def _rounded(cpu: Dict[str, float]) -> Dict[str, int]:
    return {name: round(value) for name, value in cpu.items()}


def _cpu_ticks(pid: int) -> int:
    """Return the user + system clock ticks a process has used so far."""
    with open(f'/proc/{pid}/stat', encoding='ascii') as stream:
        fields = stream.read().rsplit(')', 1)[1].split()
    return int(fields[11]) + int(fields[12])


class _Processes:
    """The node processes of one phase; ``close`` stops them (terminate, then kill)."""

    def __init__(self, environment: Dict[str, str], folder: str):
        self._environment = environment
        self._folder = folder
        self.started: Dict[str, subprocess.Popen] = {}
        self._logs = {}
        self._finite = set()

    def start(self, name: str, command: List[str], finite: bool = False) -> subprocess.Popen:
        """Start a process; a ``finite`` one may end by itself (with exit code 0)."""
        log = self._logs[name] = open(os.path.join(self._folder, f'{name}.log'), 'w+',
                                      encoding='utf-8')
        process = subprocess.Popen(command, cwd=ROOT, env=self._environment, stdout=log,
                                   stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
        self.started[name] = process
        if finite:
            self._finite.add(name)
        return process

    def output(self, name: str, timeout: float) -> str:
        """Wait for a finite process to end; return what it printed, and forget it."""
        self.started.pop(name).wait(timeout=timeout)
        self._finite.discard(name)
        log = self._logs.pop(name)
        log.seek(0)
        text = log.read()
        log.close()
        return text

    def check(self) -> None:
        """Raise if a node has exited (or a finite process failed), with its last output."""
        for name, process in self.started.items():
            if process.poll() is not None and not (name in self._finite
                                                   and process.returncode == 0):
                self._logs[name].seek(0)
                tail = self._logs[name].read()[-2000:]
                raise RuntimeError(f'{name} exited with {process.returncode}:\n{tail}')

    def close(self) -> None:
        for process in self.started.values():
            if process.poll() is None:
                process.terminate()
        for process in self.started.values():
            try:
                process.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
        for log in self._logs.values():
            log.close()
        self.started.clear()
        self._logs.clear()


class _Target:
    """One node answering cmd_vel: the toggles sent to it and the currents it answers with."""

    def __init__(self, probe: '_Probe', namespace: str):
        self.namespace = namespace
        self.publisher = probe.create_publisher(Twist, f'{namespace}/cmd_vel', COMMAND_QOS)
        self.speed = -SPEED
        self.subscription = None
        self.reset()

    def reset(self) -> None:
        """Forget what was received; start a new probed window."""
        self.last_sign: Optional[int] = None
        self.pending: Optional[Tuple[int, int]] = None
        self.latencies: List[float] = []
        self.arrivals: List[Tuple[int, int]] = []
        self.skipped = 0

    def toggle(self) -> None:
        self.speed = -self.speed
        expected = 1 if self.speed > 0.0 else -1
        self.pending = None
        if self.subscription is not None:
            if self.last_sign == -expected:
                self.pending = (expected, time.time_ns())
            else:
                self.skipped += 1
        msg = Twist()
        msg.linear.x = self.speed
        self.publisher.publish(msg)

    def on_currents(self, msg: Float64MultiArray, info: dict) -> None:
        received = info['received_timestamp']
        self.arrivals.append((info['publication_sequence_number'], received))
        forward = sum(value * sign for value, sign in zip(msg.data, FORWARD))
        sign = (forward > 0.0) - (forward < 0.0)
        if self.pending is not None and sign == self.pending[0]:
            if received > self.pending[1]:
                self.latencies.append((received - self.pending[1]) * 1e-9)
            else:
                self.skipped += 1
            self.pending = None
        self.last_sign = sign


class _Probe(Node):
    """This process's side: cmd_vel toggles, diagnostics, /clock samples, current probes."""

    def __init__(self, context: Context):
        super().__init__('bench_probe', context=context)
        self.targets = {'controller': _Target(self, ''),
                        'echo': _Target(self, ECHO_NAMESPACE)}
        self.diagnostics: List[Tuple[float, str, Dict[str, str]]] = []
        self.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics, 10)
        self._turn = 0
        self.create_timer(TOGGLE_PERIOD, self._on_toggle)

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        now = time.monotonic()
        for status in msg.status:
            self.diagnostics.append((now, status.name,
                                     {item.key: item.value for item in status.values}))

    def _on_toggle(self) -> None:
        targets = list(self.targets.values())
        targets[self._turn % len(targets)].toggle()
        self._turn += 1

    def listen(self, name: str) -> None:
        """Subscribe the currents answering ``name``'s cmd_vel, as the plant does."""
        target = self.targets[name]
        target.reset()
        target.subscription = self.create_subscription(
            Float64MultiArray, f'{target.namespace}/wheel_current_commands',
            target.on_currents, COMMAND_QOS)

    def stop_listening(self) -> None:
        for target in self.targets.values():
            if target.subscription is not None:
                self.destroy_subscription(target.subscription)
                target.subscription = None

    def reports(self, name: str, start: float, end: float) -> List[Dict[str, str]]:
        """Return the diagnostics of status ``name`` whose whole 1 s lies in [start, end]."""
        return [values for stamp, status, values in self.diagnostics
                if status == name and start + 1.0 < stamp <= end]


class _Session:
    """One phase: the processes, the probe node and its executor."""

    def __init__(self, processes: _Processes, probe: _Probe,
                 executor: SingleThreadedExecutor):
        self.processes = processes
        self.probe = probe
        self.executor = executor

    def spin_for(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        checked = time.monotonic()
        while True:
            left = deadline - time.monotonic()
            if left <= 0.0:
                return
            self.executor.spin_once(timeout_sec=min(0.05, left))
            if time.monotonic() - checked > 0.5:
                self.processes.check()
                checked = time.monotonic()

    def spin_until(self, condition: Callable[[], bool], what: str,
                   timeout: float = START_TIMEOUT) -> None:
        deadline = time.monotonic() + timeout
        while not condition():
            if time.monotonic() > deadline:
                raise RuntimeError(f'timed out waiting for {what}')
            self.processes.check()
            self.executor.spin_once(timeout_sec=0.05)

    def clock_sample(self) -> Tuple[float, float]:
        """Return one /clock message: (simulated time, wall time of its DDS reception) [s]."""
        got = []
        subscription = self.probe.create_subscription(
            ClockMsg, '/clock', lambda msg, info: got.append((msg, info)), COMMAND_QOS)
        try:
            self.spin_until(lambda: bool(got), '/clock')
        finally:
            self.probe.destroy_subscription(subscription)
        msg, info = got[0]
        return msg.clock.sec + msg.clock.nanosec * 1e-9, info['received_timestamp'] * 1e-9

    def wait_for_reports(self, name: str) -> None:
        self.spin_until(lambda: any(status == name for _, status, _ in self.probe.diagnostics),
                        f'diagnostics of {name!r}')

    def wait_for_echo(self) -> None:
        publisher = self.probe.targets['echo'].publisher
        self.spin_until(lambda: publisher.get_subscription_count() > 0, 'the echo node')


@contextlib.contextmanager
def _session(context: Context, environment: Dict[str, str], folder: str):
    processes = _Processes(environment, folder)
    probe = None
    executor = SingleThreadedExecutor(context=context)
    try:
        probe = _Probe(context)
        executor.add_node(probe)
        yield _Session(processes, probe, executor)
    finally:
        processes.close()
        executor.shutdown()
        if probe is not None:
            probe.destroy_node()


def _plant_command(*overrides: str) -> List[str]:
    command = [os.path.join(BIN, 'omni_plant'), '--ros-args', '--params-file', REPORT_CONFIG]
    for override in overrides:
        command += ['-p', override]
    return command


def _controller_command(trigger: str = 'timer') -> List[str]:
    return [os.path.join(BIN, 'omni_controller'), '--ros-args', '--params-file',
            REPORT_CONFIG, '-p', f'controller.rate_hz:={RATE_HZ}',
            '-p', f'controller.trigger:={trigger}']


def _echo_command(rate_hz: Optional[float] = None, namespace: str = '') -> List[str]:
    command = [sys.executable, '-m', 'bench.echo_node']
    if rate_hz is not None:
        command += ['--rate', f'{rate_hz:g}']
    command += ['--ros-args']
    if namespace:
        command += ['-r', f'__ns:={namespace}']
    return command


def _steps_per_second(first: Tuple[float, float], last: Tuple[float, float],
                      rate_hz: float) -> float:
    return (last[0] - first[0]) * rate_hz / (last[1] - first[1])


def _cpu_window(session: _Session, seconds: float) -> Dict[str, float]:
    """Spin ``seconds``; return the CPU of each process of the phase and of this one [% core]."""
    pids = {name: process.pid for name, process in session.processes.started.items()}
    pids['bench'] = os.getpid()
    start_wall = time.monotonic()
    start = {name: _cpu_ticks(pid) for name, pid in pids.items()}
    session.spin_for(seconds)
    wall = time.monotonic() - start_wall
    used = {name: (_cpu_ticks(pid) - start[name]) / CLOCK_TICK / wall * 100.0
            for name, pid in pids.items()}
    return used


def _floor_window(session: _Session, seconds: float) -> Tuple[Dict[str, float], float]:
    """Run :func:`_cpu_window` with :mod:`bench.tick_floor` beside; add its rate [Hz]."""
    session.processes.start('tick_floor', [sys.executable, '-m', 'bench.tick_floor',
                                           '--rate', f'{RATE_HZ:g}', '--seconds',
                                           f'{seconds:g}'], finite=True)
    cpu = _cpu_window(session, seconds)
    floor = json.loads(session.processes.output('tick_floor', timeout=seconds + 10.0))
    _progress(f'tick floor beside the nodes: {floor}')
    return cpu, floor['served_fraction'] * RATE_HZ


def _subscriber_view(target: _Target) -> Tuple[float, float, float]:
    """Return the rate [Hz] and inter-arrival jitter p50, p99 [us] of one probed window."""
    arrivals = target.arrivals
    if len(arrivals) < 2:
        return float('nan'), float('nan'), float('nan')
    rate = (len(arrivals) - 1) / ((arrivals[-1][1] - arrivals[0][1]) * 1e-9)
    period = 1.0 / RATE_HZ
    deviations = [abs((later[1] - earlier[1]) * 1e-9 - period) * 1e6
                  for earlier, later in zip(arrivals, arrivals[1:])
                  if later[0] - earlier[0] == 1]
    lost = (arrivals[-1][0] - arrivals[0][0] + 1) - len(arrivals)
    _progress(f'{target.namespace or "/"}: {len(arrivals)} current commands received, '
              f'{lost} published but not taken by this subscriber')
    return (rate, *_percentiles(deviations))


def _report_figures(reports: List[Dict[str, str]]) -> Dict[str, float]:
    """Return the mean achieved rate (and saturated fraction), the median jitter p50, p99."""
    if not reports:
        raise RuntimeError('no diagnostics within the measured window')

    def mean(key):
        values = [float(report[key]) for report in reports]
        return sum(values) / len(values)

    figures = {'rate': mean('achieved_rate_hz'),
               'p50': _median([float(report['period_jitter_p50_us']) for report in reports]),
               'p99': _median([float(report['period_jitter_p99_us']) for report in reports])}
    if 'saturated_fraction' in reports[0]:
        figures['saturated'] = mean('saturated_fraction')
    keys = ('achieved_rate_hz', 'period_jitter_p99_us', 'saturated_fraction')
    _progress(f'{len(reports)} reports: ' + '; '.join(
        ', '.join(f'{key} {report[key]}' for key in keys if key in report)
        for report in reports))
    return figures


def _free_running(context, environment, folder, seconds) -> float:
    with _session(context, environment, folder) as session:
        session.processes.start('omni_plant', _plant_command(f'plant.rate_hz:={RATE_HZ}',
                                                             'plant.real_time_factor:=0.0'))
        session.clock_sample()
        session.spin_for(1.0)
        first = session.clock_sample()
        cpu = _cpu_window(session, seconds)
        last = session.clock_sample()
    steps = _steps_per_second(first, last, RATE_HZ)
    _progress(f'free-running plant: {last[0] - first[0]:.2f} s simulated in '
              f'{last[1] - first[1]:.2f} s; CPU {_rounded(cpu)}')
    return steps


def _closed_loop(context, environment, folder, seconds, settle, trigger='timer') -> dict:
    with _session(context, environment, folder) as session:
        session.processes.start('omni_plant', _plant_command(f'plant.rate_hz:={RATE_HZ}',
                                                             'plant.real_time_factor:=1.0'))
        session.processes.start('omni_controller', _controller_command(trigger))
        session.processes.start('echo', _echo_command(namespace=ECHO_NAMESPACE))
        session.clock_sample()
        session.wait_for_reports(CONTROLLER_STATUS)
        session.wait_for_echo()
        session.spin_for(settle)
        # a: unprobed.
        start = time.monotonic()
        first = session.clock_sample()
        cpu, floor = _floor_window(session, seconds)
        last = session.clock_sample()
        session.spin_for(0.2)   # the report of the last second
        end = time.monotonic()
        plant_rate = _steps_per_second(first, last, RATE_HZ)
        reports = _report_figures(session.probe.reports(CONTROLLER_STATUS, start, end))
        # b: probed.
        for name in session.probe.targets:
            session.probe.listen(name)
        session.spin_for(settle)
        for target in session.probe.targets.values():
            target.reset()
        probed = _cpu_window(session, seconds)
        session.probe.stop_listening()
        controller, echo = session.probe.targets['controller'], session.probe.targets['echo']
    for name, target in (('controller', controller), ('echo', echo)):
        _progress(f'{name}: {len(target.latencies)} latencies, {target.skipped} toggles '
                  f'not measured')
    if not controller.latencies or not echo.latencies:
        raise RuntimeError('no cmd_vel -> wheel_current_commands latency measured')
    _progress(f'closed loop CPU [% of a core]: {_rounded(cpu)}; probed: {_rounded(probed)}')
    return {**reports, 'plant_rate': plant_rate, 'subscriber': _subscriber_view(controller),
            'latency': _percentiles(controller.latencies),
            'echo_latency': _percentiles(echo.latencies),
            'cpu': cpu, 'floor': floor}


def _timer_floor(context, environment, folder, seconds, settle) -> dict:
    with _session(context, environment, folder) as session:
        session.processes.start('omni_plant', _plant_command(f'plant.rate_hz:={RATE_HZ}',
                                                             'plant.real_time_factor:=1.0'))
        session.processes.start('echo', _echo_command(rate_hz=RATE_HZ))
        session.clock_sample()
        session.wait_for_reports(ECHO_STATUS)
        session.spin_for(settle)
        start = time.monotonic()
        cpu, floor = _floor_window(session, seconds)
        session.spin_for(0.2)
        reports = _report_figures(session.probe.reports(ECHO_STATUS, start, time.monotonic()))
        session.probe.listen('controller')
        session.spin_for(settle)
        session.probe.targets['controller'].reset()
        probed = _cpu_window(session, seconds)
        session.probe.stop_listening()
        subscriber = _subscriber_view(session.probe.targets['controller'])
    _progress(f'timer floor CPU [% of a core]: {_rounded(cpu)}; probed: {_rounded(probed)}')
    return {**reports, 'cpu': cpu, 'subscriber': subscriber, 'floor': floor}


def run(quick: bool = False) -> List[Figure]:
    """Return the figures of the nodes over DDS."""
    free_seconds, seconds, settle = (2.0, 4.0, 1.5) if quick else (5.0, 15.0, 2.0)
    environment = dict(os.environ)
    environment.update({'ROS_DOMAIN_ID': str(1 + os.getpid() % 100),
                        'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'})
    environment.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')
    environment.setdefault('ROS_LOG_DIR', '/tmp/roslog')
    os.makedirs(environment['ROS_LOG_DIR'], exist_ok=True)
    os.environ.update(environment)   # this process's own participant, before rclpy.init
    context = Context()
    rclpy.init(context=context, args=[])
    try:
        idle = tick_floor.measure(RATE_HZ, seconds)
        idle_c = tick_floor.c_floor(RATE_HZ, seconds)
        _progress(f'tick floor, idle machine: {idle}; in C: {idle_c}')
        with tempfile.TemporaryDirectory(prefix='bench_nodes_') as folder:
            free = _free_running(context, environment, folder, free_seconds)
            loop = _closed_loop(context, environment, folder, seconds, settle)
            triggered = _closed_loop(context, environment, folder, seconds, settle,
                                     trigger='feedback')
            floor = _timer_floor(context, environment, folder, seconds, settle)
    finally:
        rclpy.try_shutdown(context=context)
    subscriber, floor_subscriber = loop['subscriber'], floor['subscriber']
    us = 'us'
    figures = [
        Figure('machine floor: 1 kHz periods a bare sleep loop serves, idle machine',
               idle['served_fraction'] * RATE_HZ, 'Hz', target=TARGET_RATE),
    ]
    if idle_c is not None:
        figures.append(Figure('machine floor: the same loop in C, idle machine',
                              idle_c['served_fraction'] * RATE_HZ, 'Hz', target=TARGET_RATE))
    return figures + [
        Figure('machine floor: wall time lost in stalls > 2 ms, idle machine',
               idle['stalled_fraction'] * 100.0, '%'),
        Figure('plant node free-running (real_time_factor 0), alone', free, 'steps/s'),
        Figure('plant node at 1 kHz real time beside the controller (/clock)',
               loop['plant_rate'], 'steps/s', target=TARGET_RATE),
        Figure('controller achieved rate (its diagnostics)', loop['rate'], 'Hz',
               loop['floor'], MACHINE_FLOOR, TARGET_RATE),
        Figure('bare rclpy 1 kHz timer node beside the plant: achieved rate', floor['rate'],
               'Hz', floor['floor'], MACHINE_FLOOR, TARGET_RATE),
        Figure('controller period jitter p50 (its diagnostics)', loop['p50'], us,
               floor['p50'], TIMER_FLOOR),
        Figure('controller period jitter p99 (its diagnostics)', loop['p99'], us,
               floor['p99'], TIMER_FLOOR),
        Figure('wheel_current_commands rate at a subscriber', subscriber[0], 'Hz',
               floor_subscriber[0], TIMER_FLOOR, TARGET_RATE),
        Figure('wheel_current_commands inter-arrival jitter p50 at a subscriber',
               subscriber[1], us, floor_subscriber[1], TIMER_FLOOR),
        Figure('wheel_current_commands inter-arrival jitter p99 at a subscriber',
               subscriber[2], us, floor_subscriber[2], TIMER_FLOOR),
        Figure('cmd_vel -> wheel_current_commands latency p50', loop['latency'][0] * 1e3,
               'ms', loop['echo_latency'][0] * 1e3, ECHO_FLOOR),
        Figure('cmd_vel -> wheel_current_commands latency p99', loop['latency'][1] * 1e3,
               'ms', loop['echo_latency'][1] * 1e3, ECHO_FLOOR),
        Figure('controller current-limited steps (its saturated_fraction)',
               loop['saturated'] * 100.0, '%', target='0 (in process, no delay: 0)'),
        Figure('omni_plant CPU, closed loop', loop['cpu']['omni_plant'], '% core'),
        Figure('omni_controller CPU, closed loop', loop['cpu']['omni_controller'], '% core',
               floor['cpu']['echo'], TIMER_FLOOR),
        Figure('controller.trigger feedback: plant node rate (/clock)',
               triggered['plant_rate'], 'steps/s', target=TARGET_RATE),
        Figure('controller.trigger feedback: controller achieved rate', triggered['rate'],
               'Hz', triggered['floor'], MACHINE_FLOOR, TARGET_RATE),
        Figure('controller.trigger feedback: period jitter p99', triggered['p99'], us),
        Figure('controller.trigger feedback: cmd_vel -> currents latency p50',
               triggered['latency'][0] * 1e3, 'ms', triggered['echo_latency'][0] * 1e3,
               ECHO_FLOOR),
        Figure('controller.trigger feedback: omni_controller CPU',
               triggered['cpu']['omni_controller'], '% core'),
    ]
