"""
Timed body-twist commands (cmd_vel scenarios) for closed-loop runs.

A scenario is a list of segments, each a body twist [v, v_n, omega] (REP-103, base_link)
held from its start time to the next segment's start or to ``duration``; the built-ins end
with a stop. Built in: ``step``, ``square``, ``circle``, ``spin_drive``, ``random``. A YAML
file gives the same structure::

    duration: 4.0                  # optional: default last segment start + 1 s
    segments:
      - {t: 0.0, twist: [1.0, 0.0, 0.0]}
      - {t: 1.5, twist: [0.0, 0.0, 3.0]}
"""

from dataclasses import dataclass
import math
import os
from typing import Callable, Dict, Optional, Tuple

import numpy as np
import yaml

Twist = Tuple[float, float, float]


class ScenarioError(ValueError):
    """A scenario that cannot be run: unknown name or malformed file."""


@dataclass(frozen=True)
class Scenario:
    """
    Piecewise-constant twist commands: ``times[k]`` starts ``twists[k]``.

    Start times [s] are finite, >= 0 and increasing; ``duration`` [s] is finite and after the
    last start; each twist is 3 finite numbers. Anything else raises :class:`ScenarioError`.
    """

    name: str
    times: Tuple[float, ...]
    twists: Tuple[Twist, ...]
    duration: float

    def __post_init__(self):
        if len(self.times) != len(self.twists) or not self.times:
            raise ScenarioError(f'scenario {self.name!r}: needs one twist per start time')
        for index, start in enumerate(self.times):
            if not (math.isfinite(start) and start >= 0.0):
                raise ScenarioError(f'scenario {self.name!r}: segment {index}: start time t '
                                    f'must be a finite number >= 0, got {start!r}')
        if any(b <= a for a, b in zip(self.times, self.times[1:])):
            raise ScenarioError(f'scenario {self.name!r}: start times must be increasing')
        if not (math.isfinite(self.duration) and self.duration > 0.0):
            raise ScenarioError(f'scenario {self.name!r}: duration must be a finite number '
                                f'> 0, got {self.duration!r}')
        if not self.duration > self.times[-1]:
            raise ScenarioError(f'scenario {self.name!r}: duration must be after the last '
                                'segment start')
        values = np.array(self.twists, dtype=float)
        if values.shape != (len(self.times), 3) or not np.isfinite(values).all():
            raise ScenarioError(f'scenario {self.name!r}: each twist must be 3 finite numbers')

    def command_at(self, time: float) -> Twist:
        """Return the commanded twist at ``time`` [s] (zero before the first and at the end)."""
        if time < self.times[0] or time >= self.duration:
            return (0.0, 0.0, 0.0)
        index = int(np.searchsorted(self.times, time, side='right')) - 1
        return self.twists[index]

    def segments(self):
        """Yield (start, end, twist) of each segment."""
        ends = self.times[1:] + (self.duration,)
        yield from zip(self.times, ends, self.twists)


def require_control_steps(scenario: Scenario, rate_hz: float) -> int:
    """
    Return the control steps of ``scenario`` at ``rate_hz`` [Hz], as the runners count them.

    Raises
    ------
    ScenarioError
        If the scenario lasts less than one control period ``1 / rate_hz``: a run of it would
        have no control step, and no report.

    """
    period = 1.0 / rate_hz
    # The runners take round(duration * rate) steps; the tolerance keeps a duration of
    # exactly one period (0.001 s at 1 kHz) from failing on its last bit.
    if scenario.duration * rate_hz < 1.0 - 1e-9:
        raise ScenarioError(f'scenario {scenario.name!r}: duration must be at least one '
                            f'control period (1/controller.rate_hz = {period:g} s), got '
                            f'{scenario.duration:g} s')
    return int(round(scenario.duration * rate_hz))


def _step() -> Scenario:
    return Scenario('step', (0.0, 1.0, 1.5, 2.5, 3.0, 4.0),
                    ((1.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 0.0),
                     (0.0, 0.0, 4.0), (0.0, 0.0, 0.0)), 4.5)


def _square() -> Scenario:
    speed, side = 1.0, 1.0
    leg = side / speed
    twists = ((speed, 0.0, 0.0), (0.0, speed, 0.0), (-speed, 0.0, 0.0), (0.0, -speed, 0.0),
              (0.0, 0.0, 0.0))
    return Scenario('square', tuple(k * leg for k in range(5)), twists, 4 * leg + 0.5)


def _circle() -> Scenario:
    # One full turn of a 0.5 m radius circle at 1 m/s, then stop.
    turn = 2.0 * math.pi / 2.0
    return Scenario('circle', (0.0, turn), ((1.0, 0.0, 2.0), (0.0, 0.0, 0.0)), turn + 0.5)


def _spin_drive() -> Scenario:
    # Translate at 1 m/s along odom x while spinning at 3 rad/s: the body-frame velocity
    # turns against the spin (3 m/s², within the default acceleration limit), where the
    # coupling and the velocity-product term matter.
    spin = 3.0
    times = tuple(0.01 * k for k in range(300))
    twists = tuple((math.cos(spin * t), -math.sin(spin * t), spin) for t in times)
    return Scenario('spin_drive', times + (3.0,), twists + ((0.0, 0.0, 0.0),), 3.5)


def random_scenario(seed: int = 0, *, segments: int = 8, hold: float = 0.4) -> Scenario:
    """Return seeded random twists within typical SSL limits, each held ``hold`` s."""
    generator = np.random.default_rng(seed)
    twists = []
    for _ in range(segments):
        heading = generator.uniform(-math.pi, math.pi)
        speed = generator.uniform(0.0, 2.0)
        twists.append((speed * math.cos(heading), speed * math.sin(heading),
                       float(generator.uniform(-6.0, 6.0))))
    twists.append((0.0, 0.0, 0.0))
    times = tuple(hold * k for k in range(segments + 1))
    return Scenario(f'random(seed={seed})', times, tuple(twists), segments * hold + 0.5)


BUILT_IN: Dict[str, Callable[[], Scenario]] = {
    'step': _step,
    'square': _square,
    'circle': _circle,
    'spin_drive': _spin_drive,
    'random': random_scenario,
}


def load_scenario_file(path: str) -> Scenario:
    """Read a scenario YAML file (see the module docstring); raise ScenarioError if bad."""
    try:
        with open(path, encoding='utf-8') as stream:
            document = yaml.safe_load(stream)
    except OSError as error:
        raise ScenarioError(f'scenario file {path}: {error.strerror}') from None
    except yaml.YAMLError as error:
        raise ScenarioError(f'scenario file {path}: not valid YAML ({error.__class__.__name__})'
                            ) from None
    if not isinstance(document, dict) or not isinstance(document.get('segments'), list) \
            or not document['segments']:
        raise ScenarioError(f"scenario file {path}: needs a non-empty 'segments' list")
    times, twists = [], []
    for index, segment in enumerate(document['segments']):
        if not isinstance(segment, dict) or set(segment) != {'t', 'twist'}:
            raise ScenarioError(f'scenario file {path}: segment {index} must have exactly '
                                "'t' and 'twist'")
        try:
            start = float(segment['t'])
            twist = tuple(float(x) for x in segment['twist'])
        except (TypeError, ValueError, OverflowError):
            raise ScenarioError(f'scenario file {path}: segment {index} must have a number t '
                                'and three numbers in twist') from None
        if len(twist) != 3:
            raise ScenarioError(f'scenario file {path}: segment {index}: twist needs 3 '
                                'numbers [v, v_n, omega]')
        times.append(start)
        twists.append(twist)
    duration = document.get('duration', times[-1] + 1.0)
    if isinstance(duration, bool) or not isinstance(duration, (int, float)):
        raise ScenarioError(f'scenario file {path}: duration must be a number')
    try:
        duration = float(duration)
    except OverflowError:
        duration = math.inf         # an integer beyond the float range: refused as not finite
    name = os.path.splitext(os.path.basename(path))[0]
    try:
        return Scenario(name, tuple(times), tuple(twists), duration)
    except ScenarioError as error:
        raise ScenarioError(f'scenario file {path}: {error}') from None


def get_scenario(name: str, *, seed: Optional[int] = None) -> Scenario:
    """Return the built-in scenario ``name``, or the one in the YAML file ``name``."""
    if name in BUILT_IN:
        if name == 'random':
            return random_scenario(0 if seed is None else seed)
        return BUILT_IN[name]()
    if name.endswith(('.yaml', '.yml')):
        return load_scenario_file(name)
    raise ScenarioError(f'unknown scenario {name!r}: use one of {", ".join(BUILT_IN)} or a '
                        '.yaml file')
