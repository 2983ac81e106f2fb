"""What the batch plant's tests share: robots of every model, dry friction, both drivers."""

from dataclasses import replace
import os

import numpy as np
from numpy.testing import assert_allclose, assert_array_equal
from ssl_omni_sim.batch.lockstep import run_batch
from ssl_omni_sim.studies.config import load_config
from ssl_omni_sim.studies.lockstep import run_lockstep
from ssl_omni_sim.studies.scenarios import random_scenario

CONFIG = os.path.join(os.path.dirname(os.path.abspath(__file__)), '..', 'config',
                      'itandroids_ss.yaml')
#: 1.1 s of random twists, spins up to 6 rad/s (the velocity product matters).
SCENARIO = random_scenario(1, segments=2, hold=0.3)
#: The traces every model's pin compares.
SIGNALS = ('reference', 'twist', 'pose', 'currents', 'applied_currents', 'wheel_speeds')


def base_params():
    """Return the report's robot with the reference's traction limit off (not batched)."""
    return load_config(CONFIG, {'controller.traction_limit': False})[1]


def robot(base, model, *, mass=2.5, mode='lqr', driver='voltage_limited', noise=0.0,
          supply=24.0, motor_friction=0.0, wheel_friction=0.0, coulomb_speed=0.1):
    """Return ``base`` as a robot of plant ``model`` with the values given (SI units)."""
    return base.replace(
        robot=replace(base.robot, mass=mass),
        motor=replace(base.motor, supply_voltage=supply, coulomb_friction=motor_friction),
        wheel=replace(base.wheel, coulomb_friction=wheel_friction),
        controller=replace(base.controller, mode=mode, max_linear_velocity=3.5,
                           max_linear_acceleration=12.0),
        plant=replace(base.plant, model=model, driver=driver, encoder_noise_std=noise,
                      noise_seed=int(mass * 100), coulomb_speed=coulomb_speed))


def variants(model):
    """Return (controllers, plants): dry friction of every kind, both drivers, model error."""
    base = base_params()
    controllers = [
        robot(base, model, motor_friction=0.002),
        # A stiff regularisation: six sub-steps per plant step for this robot only.
        robot(base, model, mass=3.0, mode='siso', noise=0.5, wheel_friction=0.01,
              coulomb_speed=0.02),
        robot(base, model, mass=2.0, driver='ideal_current', noise=0.2,
              motor_friction=0.004, coulomb_speed=0.5),
        robot(base, model, mass=2.7),                                 # no dry friction
        robot(base, model, mass=2.6, motor_friction=0.003),
    ]
    plants = list(controllers)
    # Half the supply its controller expects: the drivers saturate, and the batch hands the
    # steps that may switch to the single plant's integrator.
    plants[-1] = robot(base, model, mass=2.6, supply=6.0, motor_friction=0.003)
    return controllers, plants


def run_both(controllers, plants):
    """Return the batch run of the robots (with traces) and each one's run_lockstep."""
    record = run_batch(controllers, SCENARIO, plant_params=plants, traces=True)
    singles = [run_lockstep(c, SCENARIO, plant_params=p) for c, p in zip(controllers, plants)]
    return record, singles


def assert_pinned(record, singles, signals, relative):
    """
    Assert the batch's traces, saturation flags and books are each single run's.

    Each trace within ``relative`` of the signal's largest value, the flags exactly, the
    electrical energy and copper loss within ``relative``.
    """
    for index, single in enumerate(singles):
        for name in signals:
            expected = getattr(single, name)
            assert_allclose(record.traces[name][:, index], expected, rtol=0.0,
                            atol=relative * np.max(np.abs(expected)),
                            err_msg=f'robot {index}, {name}')
        assert_array_equal(record.traces['saturated'][:, index], single.saturated)
        assert_allclose(record.electrical_energy[index], single.electrical_energy,
                        rtol=relative)
        assert_allclose(record.copper_loss[index], single.copper_loss, rtol=relative)
