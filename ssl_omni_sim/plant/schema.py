"""
The simulated plant's section of the configuration: ``plant.*``.

The format and the loader are :mod:`ssl_omni_control.model.schema`'s.
:data:`PLANT_SCHEMA` is what the plant node validates and declares: the robot's sections and
this one.
"""

from dataclasses import dataclass
from typing import Any, Mapping, Tuple

from ssl_omni_control.model.params import ROBOT_SECTIONS
from ssl_omni_control.model.schema import (BOOL, ConfigError, DOUBLE, INTEGER, NON_NEGATIVE,
                                           ParamSpec, POSITIVE, Rule, Schema, Section,
                                           section_values, spec, STRING)

#: plant.encoder_noise_std: beyond this the noisy speeds mean nothing (and can overflow).
ENCODER_NOISE = Rule(lambda x: 0.0 <= x <= 1000.0, 'must be in [0, 1000] rad/s', (0.0, 1000.0))

#: The parameters of the simulated plant.
PLANT_SPECS: Tuple[ParamSpec, ...] = (
    spec('plant.model', STRING, 'seed', '',
         "'seed': eq. (25) as the report has it (with E2's back-EMF); 'rigid_body': adds the "
         "velocity-product term of MODEL_NOTES E3; 'traction': wheels that slip, the body "
         'twist as its own states, driven by the floor contact (floor.*, issue 10).',
         choices=('seed', 'rigid_body', 'traction')),
    spec('plant.driver', STRING, 'voltage_limited', '',
         "'voltage_limited': a current-loop driver clamped by the supply voltage; "
         "'ideal_current': eq. (21) with the clamped currents and no voltage limit.",
         choices=('voltage_limited', 'ideal_current')),
    spec('plant.rate_hz', DOUBLE, 1000.0, 'Hz', 'Fixed integration rate of the plant.',
         POSITIVE),
    spec('plant.odom_rate_hz', DOUBLE, 100.0, 'Hz', 'Rate of the odom messages.', POSITIVE),
    spec('plant.real_time_factor', DOUBLE, 1.0, '1',
         'Simulated seconds per wall-clock second; 0 runs as fast as it can.', NON_NEGATIVE),
    spec('plant.encoder_noise_std', DOUBLE, 0.0, 'rad/s',
         'Standard deviation of the white noise on the measured wheel speeds.', ENCODER_NOISE),
    spec('plant.noise_seed', INTEGER, 0, '', 'Seed of the encoder noise generator.',
         NON_NEGATIVE),
    spec('plant.lockstep', BOOL, False, '',
         'Step only when a current command answers the last published state (for '
         'deterministic closed-loop runs); the node then ignores real_time_factor.'),
    spec('plant.coulomb_speed', DOUBLE, 0.1, 'rad/s',
         'Wheel speed over which the dry friction T_c tanh(omega / this) builds up, T_c = '
         'N eta motor.coulomb_friction + wheel.coulomb_friction (every plant model; none '
         'when T_c = 0): smaller is closer to ideal Coulomb friction and stiffer (a wheel at '
         'rest is held by a viscous-like slope T_c / this, which shortens the sub-steps; '
         'docs/plant_numerics.md). 0.1 rad/s is 3 mm/s at the rim, an estimate.', POSITIVE),
    spec('plant.command_timeout', DOUBLE, 0.1, 's',
         'No valid current command for this long means zero current (watchdog).', POSITIVE),
    spec('plant.max_steps_per_command', INTEGER, 0, 'steps',
         'Paced (real_time_factor > 0), at most this many steps on one current command: it waits '
         'for the next, and simulated time falls behind the wall clock, rather than run the '
         'robot on a command its controller has not renewed (a CPU the controller shares with '
         'the simulation cannot starve the loop into a longer delay than it was designed '
         'for). 0: never waits (real time).', NON_NEGATIVE),
    spec('plant.max_wait_for_command', DOUBLE, 0.1, 's',
         'With plant.max_steps_per_command, a wait ends after this much wall-clock time '
         'without a command: the controller is gone, not late; the watchdog zeroes the '
         'current and the plant runs on the wall clock until a command comes in. 0: a wait '
         'never ends (a controller in the same executor, ssl_omni run --realtime).',
         NON_NEGATIVE),
)


@dataclass(frozen=True)
class PlantParams:
    """Options of the simulated plant (ssl_omni_sim)."""

    model: str
    driver: str
    rate_hz: float
    odom_rate_hz: float
    real_time_factor: float
    encoder_noise_std: float
    noise_seed: int
    lockstep: bool
    command_timeout: float
    coulomb_speed: float = 0.1
    max_steps_per_command: int = 0
    max_wait_for_command: float = 0.1


def _plant_params(values: Mapping[str, Any], built: Mapping[str, Any]) -> PlantParams:
    plant = PlantParams(**section_values(values, 'plant.'))
    if plant.odom_rate_hz > plant.rate_hz:
        raise ConfigError('plant.odom_rate_hz', f'must be <= plant.rate_hz ({plant.rate_hz:g})',
                          plant.odom_rate_hz)
    return plant


#: The plant's section.
PLANT_SECTION = Section('plant', PLANT_SPECS, _plant_params)
#: What the plant node validates and declares; the plant applies the ``runtime`` ones while
#: running (:meth:`~ssl_omni_sim.plant.omni_plant.OmniPlant.update_params`).
PLANT_SCHEMA = Schema(*ROBOT_SECTIONS, PLANT_SECTION,
                      runtime=('motor.max_current', 'motor.supply_voltage',
                               'plant.encoder_noise_std', 'plant.command_timeout'))
