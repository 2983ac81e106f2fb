"""
Speed of the plant core alone (no ROS): :meth:`OmniPlant.step` in each model and driver.

The steady command is 0.1 A per wheel in the forward sign pattern: the robot settles well
inside the current-driven mode of the voltage-limited driver (the fast path of almost every
step a controller sees). The watchdog is set out of reach so that one command holds for the
whole run; the saturating figure (2 A, the voltage limit reached) shows the other fast path.
``traction`` (issue 10: the floor contact on the Rosenbrock integrator) is timed steady and
with a command that changes every step, as a controller's does (its per-command inputs and
the contact's Jacobian are then redone as they must).
"""

import sys
from typing import List

from bench.common import calls_per_second, Figure, REPORT_CONFIG
import numpy as np
from ssl_omni_control.model.schema import read_params_file
from ssl_omni_sim.plant.omni_plant import OmniPlant
from ssl_omni_sim.studies.config import params_from_flat

#: Forward sign pattern of the report's layout, per ampere.
FORWARD = np.array([-1.0, -1.0, 1.0, 1.0])
STEADY_CURRENT = 0.1
SATURATING_CURRENT = 2.0
#: A watchdog that never trips within a run [s].
NO_WATCHDOG = 1e9
#: Steps before the timing starts: 2 s simulated, past the start-up transient of the mode.
WARM_UP_STEPS = 2000


def _plant(**overrides) -> OmniPlant:
    flat = read_params_file(REPORT_CONFIG)
    flat['plant.command_timeout'] = NO_WATCHDOG
    flat.update({f'plant.{name}': value for name, value in overrides.items()})
    return OmniPlant(params_from_flat(flat))


def _steps(plant: OmniPlant, current: float, seconds: float, saturated: bool) -> float:
    """Return steps per second of ``plant`` under one steady command of ``current`` [A]."""
    plant.command(current * FORWARD)
    for _ in range(WARM_UP_STEPS):
        plant.step()
    rate = calls_per_second(plant.step, seconds=seconds)
    _check(plant, plant.step(), saturated)
    return rate


def _command_and_step(plant: OmniPlant, current: float, seconds: float,
                      changing: bool = False) -> float:
    """Return command+step pairs per second, the command renewed before every step."""
    currents = current * FORWARD
    # A command that changes every step: ±1 % about the steady one, alternately.
    wobble = [currents * (1.0 + 0.01 * sign) for sign in (1.0, -1.0)]
    counter = [0]

    def work():
        if changing:
            counter[0] ^= 1
            plant.command(wobble[counter[0]])
        else:
            plant.command(currents)
        plant.step()

    for _ in range(WARM_UP_STEPS):
        work()
    rate = calls_per_second(work, seconds=seconds)
    _check(plant, plant.step(), False)
    return rate


def _check(plant: OmniPlant, sample, saturated: bool) -> None:
    """Raise if the run left the regime its figure names."""
    limited = bool(np.any(sample.voltage_limited))
    if sample.watchdog_tripped or limited != saturated:
        raise RuntimeError(f'plant not in the benchmarked regime: watchdog tripped '
                           f'{sample.watchdog_tripped}, voltage-limited {limited}')
    print(f'  {plant.params.plant.model}, {plant.params.plant.driver}: {sample.time:.0f} s '
          f'simulated, wheel speeds {np.round(sample.wheel_speeds, 1)} rad/s', file=sys.stderr)


def run(quick: bool = False) -> List[Figure]:
    """Return the figures of the plant core."""
    seconds = 0.3 if quick else 1.5
    seed = _steps(_plant(), STEADY_CURRENT, seconds, False)
    saturated = _steps(_plant(), SATURATING_CURRENT, seconds, True)
    ideal = _steps(_plant(driver='ideal_current'), STEADY_CURRENT, seconds, False)
    rigid = _steps(_plant(model='rigid_body'), STEADY_CURRENT, seconds, False)
    traction = _steps(_plant(model='traction'), STEADY_CURRENT, seconds, False)
    loop = _command_and_step(_plant(), STEADY_CURRENT, seconds)
    traction_loop = _command_and_step(_plant(model='traction'), STEADY_CURRENT, seconds,
                                      changing=True)
    return [
        Figure('plant core step, seed, voltage_limited, 0.1 A steady', seed, 'steps/s'),
        Figure('plant core step, seed, voltage_limited, 2 A (voltage-limited)', saturated,
               'steps/s'),
        Figure('plant core step, seed, ideal_current, 0.1 A steady', ideal, 'steps/s'),
        Figure('plant core step, rigid_body, voltage_limited, 0.1 A steady', rigid, 'steps/s'),
        Figure('plant core step, traction, voltage_limited, 0.1 A steady', traction, 'steps/s',
               baseline=seed, baseline_name='seed, the same command'),
        Figure('plant core command+step loop, seed, voltage_limited', loop, 'steps/s'),
        Figure('plant core command+step loop, traction, command changing every step',
               traction_loop, 'steps/s'),
    ]
