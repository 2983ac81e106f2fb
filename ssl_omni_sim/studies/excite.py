"""
An excitation scenario for identification (``ssl_omni excite``).

Three multisines, one per axis (v, v_n, omega), each on its own interleaved set of
log-spaced lines in :data:`BAND_HZ` with seeded random phases (the axes are uncorrelated),
held piecewise constant every :data:`UPDATE_PERIOD`, and scaled so that the commanded twist
stays within :data:`USE` of every limit: ``controller.max_linear_velocity`` (on |[v, v_n]|),
``max_angular_velocity``, ``max_linear_acceleration``, ``max_angular_acceleration``, the floor
(the envelope's floor-limited accelerations with ``floor.mu`` and load transfer) and the wheel
speed the supply allows (``voltage_margin``). Translation and rotation share the floor: each
gets its part of it. Every :data:`COAST_EVERY` seconds the command is zero for
:data:`COAST_SECONDS` (a coast-down: the controller brings the robot to rest, the wheels pass
through zero and slow speeds, so viscous and dry friction separate).

The scenario is written in the format ``ssl_omni run --scenario FILE`` reads; on a real robot
the same twists go out on its own cmd_vel.
"""

import math
from typing import List, Tuple

import numpy as np
from ssl_omni_control.model.dynamics import OmniModel
from ssl_omni_control.model.envelope import compute_envelope
from ssl_omni_control.model.schema import OmniParams
from ssl_omni_sim.studies.scenarios import Scenario

#: The band of the multisines [Hz].
BAND_HZ = (0.1, 2.0)
#: Lines per axis.
LINES = 8
#: The command changes every this long [s] (50 Hz).
UPDATE_PERIOD = 0.02
#: Fraction of each limit the excitation may use (translation and rotation each get
#: this share of the floor's acceleration limits, so together they stay within it).
USE = 0.45
#: A coast-down of COAST_SECONDS starts every COAST_EVERY seconds (and one at the end).
COAST_EVERY = 5.0
COAST_SECONDS = 1.0
#: The excitation fades out into each coast-down and in after it over this long [s].
TAPER_SECONDS = 0.5


def _multisines(duration: float, seed: int) -> Tuple[np.ndarray, np.ndarray]:
    """Return the times and the unscaled sums (k, 3), one multisine per axis."""
    generator = np.random.default_rng(seed)
    lines = np.geomspace(BAND_HZ[0], BAND_HZ[1], 3 * LINES)
    times = np.arange(0.0, duration, UPDATE_PERIOD)
    signals = np.zeros((len(times), 3))
    for axis in range(3):
        for frequency in lines[axis::3]:
            phase = generator.uniform(0.0, 2.0 * math.pi)
            # Amplitude 1/f: about the same acceleration from every line.
            signals[:, axis] += np.sin(2.0 * math.pi * frequency * times + phase) * (
                BAND_HZ[0] / frequency) ** 0.75
    return times, signals


def _window(times: np.ndarray, end: float) -> np.ndarray:
    """Return 1 while exciting, 0 in the coast-downs, raised-cosine fades (from rest too)."""
    phase = times % COAST_EVERY
    to_coast = np.minimum(COAST_EVERY - COAST_SECONDS - phase, end - times)
    distance = np.clip(np.minimum(to_coast, phase), 0.0, TAPER_SECONDS) / TAPER_SECONDS
    return np.where(to_coast <= 0.0, 0.0, 0.5 - 0.5 * np.cos(math.pi * distance))


def excitation_limits(params: OmniParams) -> dict:
    """Return the limits the excitation keeps to (before :data:`USE`)."""
    control = params.controller
    envelope = compute_envelope(params, mu=params.floor.mu, load_share='transfer')
    model = OmniModel(params)
    return {
        'linear_velocity': control.max_linear_velocity,
        'angular_velocity': control.max_angular_velocity,
        'linear_acceleration': min(control.max_linear_acceleration,
                                   float(np.min(envelope.usable_acceleration))),
        'angular_acceleration': min(control.max_angular_acceleration,
                                    float(envelope.floor_limited_angular_acceleration)),
        'wheel_speed': control.voltage_margin * model.free_speed_limit(),
    }


def excite_scenario(params: OmniParams, *, seconds: float = 20.0, seed: int = 0) -> Scenario:
    """
    Return the excitation of ``seconds`` [s] for the robot of ``params`` (see the module).

    Raises
    ------
    ValueError
        If ``seconds`` is not a finite number of at least ``2 * COAST_SECONDS``.

    """
    if not (math.isfinite(seconds) and seconds >= 2.0 * COAST_SECONDS):
        raise ValueError(f'argument --seconds: must be a finite number >= '
                         f'{2.0 * COAST_SECONDS:g}, got {seconds!r}')
    times, signals = _multisines(seconds - COAST_SECONDS, seed)
    signals *= _window(times, seconds - COAST_SECONDS)[:, np.newaxis]
    limits = excitation_limits(params)
    rates = np.gradient(signals, UPDATE_PERIOD, axis=0)
    linear_speed = np.max(np.hypot(signals[:, 0], signals[:, 1]))
    linear_rate = np.max(np.hypot(rates[:, 0], rates[:, 1]))
    linear = USE * min(limits['linear_velocity'] / linear_speed,
                       limits['linear_acceleration'] / linear_rate)
    angular = USE * min(limits['angular_velocity'] / np.max(np.abs(signals[:, 2])),
                        limits['angular_acceleration'] / np.max(np.abs(rates[:, 2])))
    twists = signals * np.array([linear, linear, angular])
    model = OmniModel(params)
    wheel = np.max(np.abs(model.wheel_speeds(twists.T)))
    if wheel > USE * limits['wheel_speed']:
        twists *= USE * limits['wheel_speed'] / wheel
    segments: List[Tuple[float, Tuple[float, float, float]]] = []
    for time, twist in zip(times, twists):
        value = tuple(round(float(x), 6) for x in twist)
        if not segments or segments[-1][1] != value:
            segments.append((round(float(time), 6), value))
    end = round(seconds - COAST_SECONDS, 6)
    if segments[-1][1] != (0.0, 0.0, 0.0) and end > segments[-1][0]:
        segments.append((end, (0.0, 0.0, 0.0)))      # the last coast-down
    return Scenario(f'excite(seed={seed})', tuple(t for t, _ in segments),
                    tuple(twist for _, twist in segments), float(seconds))


def scenario_yaml(scenario: Scenario, params: OmniParams, *, seed: int, config: str) -> str:
    """Return the scenario as the YAML ``ssl_omni run --scenario FILE`` reads, commented."""
    limits = excitation_limits(params)
    peak = np.max(np.abs(np.array(scenario.twists)), axis=0)
    lines = [
        f'# ssl_omni excite --config {config} --seconds {scenario.duration:g} --seed {seed}',
        f'# Multisines on v, v_n, omega: {3 * LINES} log-spaced lines in '
        f'{BAND_HZ[0]:g}-{BAND_HZ[1]:g} Hz (interleaved per axis), random phases,',
        f'# held {UPDATE_PERIOD:g} s; a coast-down (zero command) of {COAST_SECONDS:g} s every '
        f'{COAST_EVERY:g} s and at the end,',
        f'# faded out and in over {TAPER_SECONDS:g} s.',
        f'# Within {USE:.0%} of: |[v, v_n]| {limits["linear_velocity"]:g} m/s, |omega| '
        f'{limits["angular_velocity"]:g} rad/s, acceleration {limits["linear_acceleration"]:.3g}'
        f' m/s^2 and {limits["angular_acceleration"]:.3g} rad/s^2 (controller and floor), '
        f'wheel speed {limits["wheel_speed"]:.4g} rad/s.',
        f'# Peaks: v {peak[0]:.3f} m/s, v_n {peak[1]:.3f} m/s, omega {peak[2]:.3f} rad/s.',
        f'duration: {scenario.duration:g}',
        'segments:',
    ]
    for start, twist in zip(scenario.times, scenario.twists):
        values = ', '.join(repr(float(value)) for value in twist)
        lines.append(f'  - {{t: {float(start)!r}, twist: [{values}]}}')
    return '\n'.join(lines) + '\n'
