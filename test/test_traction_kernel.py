"""
The compiled traction step against the batch's, an independent implementation of it.

:class:`~ssl_omni_sim.plant.integrators.traction_kernel.TractionKernel` (numba loops, its own
LU factorization with partial pivoting) and :class:`~ssl_omni_sim.batch.traction.BatchTraction`
(numpy on arrays of robots, einsum and matrix inverses) integrate the same law with the same
decisions (sub-steps, rejections, Jacobian reuse). From the same state under the same
commands their plant steps agree to round-off: allowed 1e-12 of each quantity's scale.
"""

from dataclasses import replace

from batch_helpers import SCENARIO
import numpy as np
from numpy.testing import assert_allclose, assert_array_equal
import pytest

from ssl_omni_control.model.dynamics import OmniModel
from ssl_omni_sim.batch.traction import BatchTraction
from ssl_omni_sim.plant.effects import ContactError
from ssl_omni_sim.plant.integrators import traction_kernel
from ssl_omni_sim.plant.integrators.traction_kernel import TractionKernel
from ssl_omni_sim.plant.omni_plant import DEFAULT_MAX_SUBSTEP, DEFAULT_TOLERANCE, OmniPlant
from ssl_omni_sim.studies.lockstep import run_lockstep
from test_batch_traction import _floors
from test_plant import make_params

#: Agreement of the two steps, relative to each quantity's largest value.
RELATIVE = 1e-12
#: Dry friction at the motor shaft and the axle [N*m].
DRY = {'motor.coulomb_friction': 2e-3, 'wheel.coulomb_friction': 1e-3}
FIVE_WHEELS = {'robot.wheel_angles_deg': [30.0, 100.0, 180.0, 260.0, 330.0],
               'robot.wheel_betas_deg': [0.0, 5.0, 0.0, -5.0, 0.0],
               'robot.com_offset': [-0.004, 0.007]}
#: (layout, overrides, spread of the wheels' slip [rad/s]): 3, 4 and 5 wheels, floors,
#: rollers, CM offsets, both drivers.
ROBOTS = [
    ('three_wheel', {'floor.mu': 0.3, 'floor.slip_velocity': 0.02}, 5.0),
    ('skewed', {**DRY, 'floor.roller_mu': 0.2, 'plant.coulomb_speed': 0.05}, 5.0),
    ('asymmetric', {'plant.driver': 'ideal_current', 'floor.roller_mu': 0.0,
                    'floor.slip_velocity': 0.003}, 5.0),
    ('report', {**FIVE_WHEELS, **DRY, 'floor.mu': 0.6, 'floor.roller_mu': 0.1}, 5.0),
    # A high CM on a sticky floor: wheels lift off (loads clamped at zero). Gentler slips:
    # a violent start whose loads cross zero over and over is a chain of decisions at their
    # threshold (a lifted wheel's Jacobian row is zero), where round-off alone moved the
    # numpy single plant of before 5.8e-7 from the batch (this step: 2.8e-9).
    ('report', {'floor.mu': 0.9, 'floor.cm_height': 0.09, 'motor.supply_voltage': 12.0}, 2.0),
]


def _params(layout, overrides):
    return make_params(layout, **{'plant.model': 'traction', **overrides})


def _start(model, rng, spread):
    """Return a random state z = [omega_w; v_r], its wheels slipping by about ``spread``."""
    twist = rng.normal(0.0, [1.5, 1.5, 8.0])
    speeds = model.M @ twist / model.wheel_radius + rng.normal(0.0, spread, model.wheel_count)
    return np.concatenate((speeds, twist))


@pytest.mark.parametrize('layout, overrides, spread', ROBOTS)
def test_the_compiled_step_is_the_batch_step(layout, overrides, spread):
    """Five steps from each of eight random states: within 1e-12 at every step."""
    params = _params(layout, overrides)
    model = OmniModel(params)
    n = model.wheel_count
    rng = np.random.default_rng(11)
    rejected = lifted = limited = 0
    for _ in range(8):
        plant = OmniPlant(params)
        kernel = plant._rosenbrock
        assert isinstance(kernel, TractionKernel)
        batch = BatchTraction([model], plant.period, DEFAULT_MAX_SUBSTEP, DEFAULT_TOLERANCE)
        z = _start(model, rng, spread)
        kernel.set_velocity(z)
        for _ in range(5):
            command = rng.uniform(-6.0, 6.0, n)
            out = kernel.step(command.tolist()).copy()
            theirs = batch.step(z[np.newaxis], command[np.newaxis])
            for name, expected in (('velocity', theirs.velocity[0]),
                                   ('travel', theirs.travel[0])):
                assert_allclose(out[kernel.span(name)], expected, rtol=0.0,
                                atol=RELATIVE * np.abs(expected).max(), err_msg=name)
            integrals = out[kernel.span('scalars')][:3]
            assert_allclose(integrals, theirs.integrals[0], rtol=0.0,
                            atol=RELATIVE * np.abs(theirs.integrals[0]).max())
            means = theirs.current_integral[0] / plant.period
            assert_allclose(out[kernel.span('means')], means, rtol=0.0,
                            atol=RELATIVE * max(1.0, np.abs(means).max()))
            assert_array_equal(out[kernel.span('limited')] != 0.0, theirs.limited[0])
            z = theirs.velocity[0]
            # The floor at the end: the batch's contact of the same state.
            contact = batch.contact(z[np.newaxis], np.arange(1))
            assert_allclose(out[kernel.span('loads')], contact.loads[0, :n], rtol=0.0,
                            atol=RELATIVE * np.abs(contact.loads).max())
            assert_allclose(out[kernel.span('slip')],
                            contact.scaled[0, :n] * params.floor.slip_velocity, rtol=0.0,
                            atol=RELATIVE * np.abs(contact.scaled).max())
            lifted += int(out[kernel.span('scalars')][8])
            limited += int(theirs.limited.sum())
        rejected += kernel.rejected
    assert rejected > 0                          # the step control was exercised
    if params.floor.cm_height > 0.05:
        assert lifted > 0
    if params.plant.driver == 'voltage_limited' and params.motor.supply_voltage < 20.0:
        assert limited > 0


def test_the_kernel_takes_float64_vectors_only_and_the_plant_gives_them():
    """Integer speeds at reset, a list command: the plant converts; the kernel refuses ints."""
    params = _params('report', DRY)
    plant = OmniPlant(params)
    plant.reset(wheel_speeds=[10, -10, 10, -10])
    plant.command([1, 1, -1, -1])
    sample = plant.step()
    assert np.all(np.isfinite(sample.wheel_speeds)) and np.any(sample.slip_speeds != 0.0)
    kernel = plant._rosenbrock
    with pytest.raises(TypeError, match='No matching definition'):
        traction_kernel._step(kernel._constants, kernel._state, np.zeros(4, int), kernel.out)
    assert len(traction_kernel._step.signatures) == 1


def test_a_step_the_floor_refuses_leaves_the_state_as_it_was():
    """A floor that would tip the robot: ContactError, the state as before the step."""
    tipping = _floors()[2]
    tipping = tipping.replace(floor=replace(tipping.floor, cm_height=0.1, mu=1.0))
    plant = OmniPlant(tipping)
    states = []
    step = plant.step

    def recorded_step():
        states.append(plant.state.copy())
        return step()

    plant.step = recorded_step
    with pytest.raises(ContactError, match='tip the robot over'):
        run_lockstep(tipping, SCENARIO, plant=plant)
    assert len(states) > 1
    assert_array_equal(plant.state, states[-1])
    assert_array_equal(plant._rosenbrock._z, states[-1][plant.layout.velocity])
