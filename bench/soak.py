"""
Soak: both nodes in closed loop for N minutes, and whether any figure drifts.

``omni_plant`` and ``omni_controller`` run as processes (the report's robot, 1 kHz, real
time) in a private ROS domain, as a user runs them. This process plays a seeded random cmd_vel
scenario at 20 Hz: twists drawn uniformly within :data:`SCENARIO_SHARE` of the controller's
velocity limits, each held 0.5-2 s. Reported per minute:

- resident memory (psutil RSS) and CPU of each node;
- the controller's achieved rate and period jitter p99 (the mean and the median of its 1 Hz
  diagnostics, ``achieved_rate_hz`` and ``period_jitter_p99_us``);
- the command-to-current latency p50 / p99: from the publish of a new twist to the DDS
  reception of the first ``wheel_current_commands`` that differs by more than
  :data:`RESPONSE_CURRENT` from the steady currents before it (the acceleration
  feedforward). A change is timed only when the reference had reached the previous twist
  (time enough at the acceleration limits, and currents steady within :data:`STEADY_CURRENT`
  over the :data:`STEADY_SECONDS` before);
- the share of control steps at the current limit (``saturated_fraction``; a loop ringing in
  the wheels-fighting mode shows here, not in odom);
- the machine in the same minute: the share of 1 kHz periods :mod:`bench.tick_floor` serves
  over its first :data:`FLOOR_SECONDS`, and the 1-minute load average (other work on the
  machine moves the rate and the jitter as much as the nodes do: run it on a quiet machine).

At the end: first against last minute, and whether each figure is flat by the rules of
:data:`FLAT_RULES`. The table goes to stdout, the figures to ``bench/soak_results.json``.

Usage: ``.venv/bin/python -m bench.soak [--minutes 10] [--seed 0] [--out FILE]`` (``make
soak``). Exit code 0 when every figure is flat, 1 when one is not, 2 when a node died.
"""

import argparse
import collections
import json
import math
import os
import platform
import random
import subprocess
import sys
import tempfile
import time
from typing import Deque, Dict, List, Optional, Tuple

from bench.common import REPORT_CONFIG, ROOT
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Twist
import psutil
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile
from ssl_omni_sim.studies.config import load_params
from std_msgs.msg import Float64MultiArray

BIN = os.path.dirname(sys.executable)
STATUS = 'omni_controller: wheel speed control'
NODES = ('omni_plant', 'omni_controller')
#: The scenario's twists lie within this share of the controller's velocity limits.
SCENARIO_SHARE = 0.5
HOLD_SECONDS = (0.5, 2.0)
COMMAND_PERIOD = 0.05
#: A change is answered by the first current command this far [A] from the steady one.
RESPONSE_CURRENT = 0.25
#: Currents within this much [A] of their mean over STEADY_SECONDS before a change: steady.
STEADY_CURRENT = 0.1
STEADY_SECONDS = 0.05
#: Extra time after the acceleration limits would reach a twist before it counts as reached.
SETTLE_MARGIN = 0.2
#: A change not answered within this long [s] counts as unanswered.
ANSWER_TIMEOUT = 0.5
WARM_UP_SECONDS = 5.0
FLOOR_SECONDS = 10.0
START_TIMEOUT = 30.0
#: How a figure must compare, last minute against first, to be flat.
FLAT_RULES = {
    'rss_mib': 'each node gains < 5 MiB from the first minute to the last, and < 1 MiB/min '
               'over the whole run (least squares)',
    'rate_hz': 'last minute >= 0.9 x first, or within 3 % of the machine floor of its minute',
    'jitter_p99_us': 'last minute <= 2 x first + 200 us',
    'latency_p99_ms': 'last minute <= 2 x first + 5 ms',
}


def _progress(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def _percentile(values: List[float], share: float) -> float:
    """Return the ``share`` percentile, chosen as the controller chooses it (nan if none)."""
    ordered = sorted(values)
    if not ordered:
        return math.nan
    return ordered[min(len(ordered) - 1, int(share * len(ordered)))]


class _Scenario:
    """Seeded random twists within a share of the velocity limits, each held 0.5-2 s."""

    def __init__(self, seed: int, config: str):
        controller = load_params(config).controller
        self.linear = SCENARIO_SHARE * controller.max_linear_velocity
        self.angular = SCENARIO_SHARE * controller.max_angular_velocity
        self.linear_acceleration = controller.max_linear_acceleration
        self.angular_acceleration = controller.max_angular_acceleration
        self._rng = random.Random(seed)

    def draw(self) -> Tuple[Tuple[float, float, float], float]:
        """Return the next twist [v, v_n, omega] and how long it is held [s]."""
        rng = self._rng
        twist = (rng.uniform(-self.linear, self.linear), rng.uniform(-self.linear, self.linear),
                 rng.uniform(-self.angular, self.angular))
        return twist, rng.uniform(*HOLD_SECONDS)

    def reach_time(self, old, new) -> float:
        """Return how long the acceleration limits take from twist ``old`` to ``new`` [s]."""
        linear = math.hypot(new[0] - old[0], new[1] - old[1]) / self.linear_acceleration
        return max(linear, abs(new[2] - old[2]) / self.angular_acceleration)


class _Probe(Node):
    """Plays the scenario; records diagnostics and times the answers to each change."""

    def __init__(self, scenario: _Scenario, context: Context):
        super().__init__('soak_probe', context=context)
        self._scenario = scenario
        self._publisher = self.create_publisher(Twist, 'cmd_vel', QoSProfile(depth=10))
        self.create_subscription(DiagnosticArray, 'diagnostics', self._on_diagnostics, 10)
        self.create_subscription(Float64MultiArray, 'wheel_current_commands',
                                 self._on_currents, QoSProfile(depth=1000))
        self.reports: List[Tuple[float, Dict[str, str]]] = []
        self.latencies: List[Tuple[float, float]] = []
        self.unanswered: List[float] = []
        self.skipped: List[float] = []
        self.currents = 0
        self._recent: Deque[Tuple[int, Tuple[float, ...]]] = collections.deque(maxlen=500)
        self._pending: Optional[Tuple[int, Tuple[float, ...]]] = None
        self._twist = Twist()
        self._target = (0.0, 0.0, 0.0)
        self._changed = time.monotonic()
        self._settled_at = self._changed
        self._next_change = self._changed
        self.create_timer(COMMAND_PERIOD, self._on_command_timer)

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            if status.name == STATUS:
                self.reports.append((time.monotonic(),
                                     {item.key: item.value for item in status.values}))

    def _on_currents(self, msg: Float64MultiArray, info: dict) -> None:
        self.currents += 1
        received = info['received_timestamp']
        values = tuple(msg.data)
        self._recent.append((received, values))
        pending = self._pending
        if pending is None or received <= pending[0]:
            return
        if (received - pending[0]) * 1e-9 > ANSWER_TIMEOUT:
            self.unanswered.append(time.monotonic())
            self._pending = None
        elif max(abs(a - b) for a, b in zip(values, pending[1])) > RESPONSE_CURRENT:
            self.latencies.append((time.monotonic(), (received - pending[0]) * 1e-9))
            self._pending = None

    def _steady(self, now_ns: int) -> Optional[Tuple[float, ...]]:
        """Return the mean currents of the last STEADY_SECONDS if steady, else None."""
        window = [values for stamp, values in self._recent
                  if now_ns - stamp <= STEADY_SECONDS * 1e9]
        if len(window) < 10:
            return None
        mean = tuple(sum(column) / len(window) for column in zip(*window))
        if any(abs(value - average) > STEADY_CURRENT
               for values in window for value, average in zip(values, mean)):
            return None
        return mean

    def _on_command_timer(self) -> None:
        now = time.monotonic()
        if now < self._next_change:
            self._publisher.publish(self._twist)
            return
        twist, hold = self._scenario.draw()
        steady = self._steady(time.time_ns()) if now >= self._settled_at else None
        self._settled_at = now + self._scenario.reach_time(self._target, twist) + SETTLE_MARGIN
        self._target = twist
        self._next_change = now + hold
        self._twist.linear.x, self._twist.linear.y, self._twist.angular.z = twist
        if self._pending is not None:
            self.unanswered.append(now)
        if steady is None:
            self.skipped.append(now)
        stamp = time.time_ns()
        self._publisher.publish(self._twist)
        self._pending = None if steady is None else (stamp, steady)


class _Processes:
    """The node processes: output to files, checked alive, stopped at the end."""

    def __init__(self, folder: str, environment: Dict[str, str]):
        self._folder = folder
        self._environment = environment
        self.started: Dict[str, subprocess.Popen] = {}
        self._logs = {}

    def start(self, name: str, command: List[str]) -> subprocess.Popen:
        log = self._logs[name] = open(os.path.join(self._folder, f'{name}.log'), 'w+',
                                      encoding='utf-8')
        self.started[name] = subprocess.Popen(command, cwd=ROOT, env=self._environment,
                                              stdout=log, stderr=subprocess.STDOUT,
                                              stdin=subprocess.DEVNULL)
        return self.started[name]

    def dead(self) -> Optional[str]:
        """Return the name, exit code and last output of a node that has exited, if any."""
        for name in NODES:
            process = self.started.get(name)
            if process is not None and process.poll() is not None:
                log = self._logs[name]
                log.flush()
                log.seek(0)
                return f'{name} exited with {process.returncode}:\n{log.read()[-3000:]}'
        return None

    def close(self) -> None:
        for process in self.started.values():
            if process.poll() is None:
                process.terminate()
        for process in self.started.values():
            try:
                process.wait(timeout=10.0)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
        for log in self._logs.values():
            log.close()


def _minute_row(probe: _Probe, begin: float, end: float, resources: Dict[str, Tuple],
                floor: Optional[float]) -> dict:
    reports = [values for stamp, values in probe.reports if begin + 1.0 < stamp <= end]
    rates = [float(values['achieved_rate_hz']) for values in reports]
    jitters = [float(values['period_jitter_p99_us']) for values in reports]
    latencies = [value for stamp, value in probe.latencies if begin < stamp <= end]
    row = {
        'reports': len(reports),
        'rate_hz': sum(rates) / len(rates) if rates else math.nan,
        'rate_min_hz': min(rates) if rates else math.nan,
        'jitter_p99_us': _percentile(jitters, 0.5),
        'latency_p50_ms': _percentile(latencies, 0.5) * 1e3,
        'latency_p99_ms': _percentile(latencies, 0.99) * 1e3,
        'changes_timed': len(latencies),
        'changes_unanswered': sum(begin < stamp <= end for stamp in probe.unanswered),
        'changes_skipped': sum(begin < stamp <= end for stamp in probe.skipped),
        'floor_hz': floor,
        'load_average': os.getloadavg()[0],
    }
    for name, (rss, cpu) in resources.items():
        row[f'{name}_rss_mib'] = rss / 2**20
        row[f'{name}_cpu_percent'] = cpu
    row['saturated_pct'] = (100.0 * sum(float(values.get('saturated_fraction', 0.0))
                                        for values in reports) / len(reports)
                            if reports else math.nan)
    return row


def _slope(values: List[float]) -> float:
    """Return the least-squares slope of ``values`` per index (0 for fewer than two)."""
    count = len(values)
    if count < 2:
        return 0.0
    mean_x, mean_y = (count - 1) / 2.0, sum(values) / count
    numerator = sum((index - mean_x) * (value - mean_y) for index, value in enumerate(values))
    return numerator / sum((index - mean_x) ** 2 for index in range(count))


def flatness(rows: List[dict]) -> Dict[str, dict]:
    """Return, per figure, its first and last minute and whether it is flat (FLAT_RULES)."""
    first, last = rows[0], rows[-1]
    verdicts = {}
    for name in NODES:
        key = f'{name}_rss_mib'
        series = [row[key] for row in rows]
        growth, slope = last[key] - first[key], _slope(series)
        verdicts[key] = {'first': first[key], 'last': last[key], 'growth': growth,
                         'slope_per_minute': slope, 'flat': growth < 5.0 and slope < 1.0}
    floor = last.get('floor_hz')
    rate_flat = (last['rate_hz'] >= 0.9 * first['rate_hz']
                 or (floor is not None and last['rate_hz'] >= 0.97 * floor))
    verdicts['rate_hz'] = {'first': first['rate_hz'], 'last': last['rate_hz'],
                           'flat': bool(rate_flat)}
    verdicts['jitter_p99_us'] = {
        'first': first['jitter_p99_us'], 'last': last['jitter_p99_us'],
        'flat': bool(last['jitter_p99_us'] <= 2.0 * first['jitter_p99_us'] + 200.0)}
    latency_flat = (math.isnan(first['latency_p99_ms']) or math.isnan(last['latency_p99_ms'])
                    or last['latency_p99_ms'] <= 2.0 * first['latency_p99_ms'] + 5.0)
    verdicts['latency_p99_ms'] = {'first': first['latency_p99_ms'],
                                  'last': last['latency_p99_ms'], 'flat': bool(latency_flat)}
    return verdicts


def _table(rows: List[dict]) -> str:
    columns = (('min', None, '{:>3d}'), ('plant MiB', 'omni_plant_rss_mib', '{:>9.1f}'),
               ('ctrl MiB', 'omni_controller_rss_mib', '{:>8.1f}'),
               ('plant CPU%', 'omni_plant_cpu_percent', '{:>10.0f}'),
               ('ctrl CPU%', 'omni_controller_cpu_percent', '{:>9.0f}'),
               ('rate Hz', 'rate_hz', '{:>7.1f}'), ('min Hz', 'rate_min_hz', '{:>6.1f}'),
               ('floor Hz', 'floor_hz', '{:>8.1f}'), ('jit p99 us', 'jitter_p99_us', '{:>10.0f}'),
               ('lat p50 ms', 'latency_p50_ms', '{:>10.2f}'),
               ('lat p99 ms', 'latency_p99_ms', '{:>10.2f}'),
               ('timed', 'changes_timed', '{:>5d}'), ('lost', 'changes_unanswered', '{:>4d}'),
               ('sat %', 'saturated_pct', '{:>5.1f}'), ('load', 'load_average', '{:>4.1f}'))
    lines = ['  '.join(title for title, _, _ in columns)]
    for index, row in enumerate(rows, 1):
        cells = []
        for title, key, form in columns:
            value = index if key is None else row.get(key)
            text = 'n/a' if value is None else form.format(value)
            cells.append(text.rjust(len(title)))
        lines.append('  '.join(cells))
    return '\n'.join(lines)


def _environment() -> Dict[str, str]:
    environment = dict(os.environ)
    environment.update({'ROS_DOMAIN_ID': str(1 + os.getpid() % 100),
                        'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'})
    environment.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')
    if not environment.get('ROS_LOG_DIR'):
        environment['ROS_LOG_DIR'] = tempfile.mkdtemp(prefix='soak_ros_log_')
    os.makedirs(environment['ROS_LOG_DIR'], exist_ok=True)
    return environment


def soak(minutes: float, seed: int, config: str = REPORT_CONFIG,
         interval: float = 60.0) -> dict:
    """Run the soak, one row per ``interval`` [s]; return the document for the JSON file."""
    environment = _environment()
    os.environ.update(environment)   # this process's own participant, before rclpy.init
    scenario = _Scenario(seed, config)
    context = Context()
    rclpy.init(context=context, args=[])
    rows: List[dict] = []
    died = None
    started = time.monotonic()
    with tempfile.TemporaryDirectory(prefix='soak_') as folder:
        processes = _Processes(folder, environment)
        executor = SingleThreadedExecutor(context=context)
        probe = _Probe(scenario, context)
        executor.add_node(probe)
        try:
            for name in NODES:
                processes.start(name, [os.path.join(BIN, name), '--ros-args', '--params-file',
                                       config])
            deadline = time.monotonic() + START_TIMEOUT
            while not (probe.currents and probe.reports
                       and float(probe.reports[-1][1]['achieved_rate_hz']) > 0):
                died = processes.dead()
                if died or time.monotonic() > deadline:
                    raise RuntimeError(died or 'the nodes did not come up')
                executor.spin_once(timeout_sec=0.05)
            _progress(f'nodes up after {time.monotonic() - started:.1f} s; warm-up '
                      f'{WARM_UP_SECONDS:g} s, then {minutes:g} min')
            warm_end = time.monotonic() + WARM_UP_SECONDS
            while time.monotonic() < warm_end:
                executor.spin_once(timeout_sec=0.05)
            handles = {name: psutil.Process(processes.started[name].pid) for name in NODES}
            for minute in range(max(1, int(round(minutes * 60.0 / interval)))):
                begin = time.monotonic()
                cpu_start = {name: sum(handle.cpu_times()[:2])
                             for name, handle in handles.items()}
                floor_process = subprocess.Popen(
                    [sys.executable, '-m', 'bench.tick_floor', '--rate', '1000', '--seconds',
                     f'{min(FLOOR_SECONDS, interval / 2):g}'],
                    cwd=ROOT, stdout=subprocess.PIPE, text=True)
                floor = None
                while time.monotonic() - begin < interval:
                    executor.spin_once(timeout_sec=0.05)
                    died = processes.dead()
                    if died:
                        break
                    if floor_process is not None and floor_process.poll() is not None:
                        output = floor_process.stdout.read()
                        floor_process.stdout.close()
                        floor_process = None
                        floor = json.loads(output)['served_fraction'] * 1000.0
                if floor_process is not None:
                    floor_process.kill()
                    floor_process.communicate()
                if died:
                    break
                end = time.monotonic()
                resources = {name: (handle.memory_info().rss,
                                    (sum(handle.cpu_times()[:2]) - cpu_start[name])
                                    / (end - begin) * 100.0)
                             for name, handle in handles.items()}
                rows.append(_minute_row(probe, begin, end, resources, floor))
                row = rows[-1]
                _progress(f'minute {minute + 1}: RSS plant {row["omni_plant_rss_mib"]:.1f} / '
                          f'controller {row["omni_controller_rss_mib"]:.1f} MiB, rate '
                          f'{row["rate_hz"]:.1f} Hz (floor {floor or math.nan:.1f} Hz), '
                          f'jitter p99 {row["jitter_p99_us"]:.0f} us, latency p99 '
                          f'{row["latency_p99_ms"]:.2f} ms over {row["changes_timed"]}, '
                          f'saturated {row["saturated_pct"]:.1f} %')
        finally:
            processes.close()
            executor.shutdown()
            probe.destroy_node()
            rclpy.try_shutdown(context=context)
    document = {
        'machine': {'python': platform.python_version(), 'cpus': os.cpu_count(),
                    'platform': platform.platform()},
        'config': os.path.relpath(config, ROOT), 'seed': seed, 'minutes': minutes,
        'interval_seconds': interval,
        'wall_seconds': time.monotonic() - started, 'rules': FLAT_RULES,
        'minutes_measured': rows, 'died': died,
        'flatness': flatness(rows) if rows else {},
    }
    return document


def _no_nan(value):
    """Return ``value`` with every NaN replaced by None (strict JSON)."""
    if isinstance(value, float) and math.isnan(value):
        return None
    if isinstance(value, dict):
        return {key: _no_nan(item) for key, item in value.items()}
    if isinstance(value, list):
        return [_no_nan(item) for item in value]
    return value


def main(argv=None) -> int:
    """Run the soak, print the table, write the JSON; see the module's exit codes."""
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--minutes', type=float, default=10.0,
                        help='length of the measured run (whole minutes, at least 1)')
    parser.add_argument('--seed', type=int, default=0, help='seed of the cmd_vel scenario')
    parser.add_argument('--config', default=REPORT_CONFIG, help='params file of both nodes')
    parser.add_argument('--interval', type=float, default=60.0,
                        help='seconds per reported row (60: a minute; shorter to try it out)')
    parser.add_argument('--out', default=os.path.join(os.path.dirname(__file__),
                                                      'soak_results.json'))
    arguments = parser.parse_args(argv)
    if not arguments.interval >= 10.0 or not arguments.minutes * 60.0 >= arguments.interval:
        parser.error('--interval must be at least 10 s and --minutes at least one interval')
    document = soak(arguments.minutes, arguments.seed, arguments.config, arguments.interval)
    rows = document['minutes_measured']
    if rows:
        print(_table(rows))
        print('\nfirst minute -> last minute:')
        for name, verdict in document['flatness'].items():
            extra = (f' (growth {verdict["growth"]:+.2f}, slope '
                     f'{verdict["slope_per_minute"]:+.3f}/min)' if 'growth' in verdict else '')
            print(f'  {name:26s} {verdict["first"]:10.2f} -> {verdict["last"]:10.2f}{extra}  '
                  f'{"flat" if verdict["flat"] else "NOT FLAT"}')
        for key, rule in FLAT_RULES.items():
            print(f'  rule {key}: {rule}')
    with open(arguments.out, 'w', encoding='utf-8') as stream:
        json.dump(_no_nan(document), stream, indent=2)
    print(f'written {arguments.out} ({document["wall_seconds"]:.0f} s wall)')
    if document['died']:
        print(document['died'], file=sys.stderr)
        return 2
    return 0 if all(verdict['flat'] for verdict in document['flatness'].values()) else 1


if __name__ == '__main__':
    sys.exit(main())
