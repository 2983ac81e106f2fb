"""
Test-wide set-up, and the one set of parameter fixtures of the tests.

Set-up: a private DDS domain and a writable ROS log folder per test process, and DDS on this
machine only: ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, which the test process serves as
the nodes do (:func:`~ssl_omni_control.ros.parameters.choose_dds_profile`: UDP on the
loopback interface, no shared memory), and the node processes it starts inherit.

Parameters: the default configuration of MODEL_NOTES as a flat dict, the wheel layouts the
tests share, and the shipped config files. Plain functions and constants, so that a test
module can also use them at import time (for parametrisation)::

    from conftest import default_flat, make_model, REPORT_CONFIG
    model = make_model(**{'robot.mass': 0.01})
    model = make_model(robot__mass=0.01)          # the same: '__' stands for '.'

and fixtures for a test's arguments: ``report_params`` (the shipped report config) and
``default_params`` (the MODEL_NOTES defaults).
"""

import fcntl
import os
import tempfile

#: Test processes claim a ROS domain each by a lock file here, held while they run.
DOMAIN_LOCKS = os.path.join(tempfile.gettempdir(), 'ssl_omni_test_domains')
_DOMAIN_LOCK = None


def claim_domain() -> int:
    """
    Return a ROS domain id in 1..100 that no other test process of this machine holds.

    Each id is a lock file (flock, released when the process ends, however it ends); the
    search starts at the process id's, so that parallel runs rarely compete. Two processes
    from the pid alone shared a domain now and then (one run's plant answered another's).
    """
    global _DOMAIN_LOCK
    os.makedirs(DOMAIN_LOCKS, exist_ok=True)
    first = os.getpid() % 100
    for offset in range(100):
        domain = 1 + (first + offset) % 100
        stream = open(os.path.join(DOMAIN_LOCKS, f'{domain}.lock'), 'w')
        try:
            fcntl.flock(stream, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            stream.close()
            continue
        _DOMAIN_LOCK = stream
        return domain
    raise RuntimeError(f'every ROS domain 1..100 is held by a test process ({DOMAIN_LOCKS})')


# Before anything imports rclpy: each pytest process gets its own ROS_DOMAIN_ID and stays on
# this machine, so parallel runs never talk to each other, and rclpy can log without HOME.
if 'ROS_DOMAIN_ID' not in os.environ:
    os.environ['ROS_DOMAIN_ID'] = str(claim_domain())
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.pop('ROS_STATIC_PEERS', None)
os.environ.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')
if not os.environ.get('ROS_LOG_DIR'):
    os.environ['ROS_LOG_DIR'] = tempfile.mkdtemp(prefix='ssl_omni_ros_log_')

from typing import Any, Dict  # noqa: E402 -- after the environment, as rclpy must be

import pytest  # noqa: E402
from ssl_omni_control.model.dynamics import OmniModel  # noqa: E402
from ssl_omni_control.model.schema import OmniParams  # noqa: E402
from ssl_omni_control.ros.parameters import (choose_dds_profile,  # noqa: E402
                                             DDS_PROFILE_VARIABLES)
from ssl_omni_sim.studies.config import load_params, params_from_flat  # noqa: E402

# A profile of the developer's own would make the suite measure their set-up, not ours.
for _name in DDS_PROFILE_VARIABLES:
    os.environ.pop(_name, None)
choose_dds_profile(os.environ)

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), '..'))
CONFIG_DIR = os.path.join(ROOT, 'config')
#: The report's robot (MODEL_NOTES), as shipped.
REPORT_CONFIG = os.path.join(CONFIG_DIR, 'itandroids_ss.yaml')
#: Front wheels at +-60 deg, rear at +-135 deg, as shipped.
ASYMMETRIC_CONFIG = os.path.join(CONFIG_DIR, 'ssl_asymmetric.yaml')

#: The default values of MODEL_NOTES.md (report layout of Table 1), SI units, angles in deg.
_DEFAULTS: Dict[str, Any] = {
    'robot.mass': 2.5,
    'robot.inertia': 0.008,
    'robot.com_offset': [0.0, 0.0],
    'robot.wheel_angles_deg': [45.0, 135.0, 225.0, 315.0],
    'robot.wheel_betas_deg': [0.0, 0.0, 0.0, 0.0],
    'robot.wheel_distance': 0.080,
    'robot.wheel_radius': 0.028,
    'motor.torque_constant': 0.0360,
    'motor.resistance': 0.942,
    'motor.rotor_inertia': 1.35e-5,
    'motor.viscous_friction': 7.0e-6,
    'motor.gear_ratio': 3.5,
    'motor.gear_efficiency': 0.9,
    'motor.max_current': 5.0,
    'motor.supply_voltage': 24.0,
    'wheel.inertia': 2.0e-5,
    'wheel.viscous_friction': 5.0e-5,
}

#: Wheel layouts used across the model tests, as overrides of :func:`default_flat`.
LAYOUTS: Dict[str, Dict[str, Any]] = {
    # Report Table 1 (with erratum E1: cos beta = 1).
    'report': {},
    # grSim's default, typical of real SSL robots.
    'asymmetric': {'robot.wheel_angles_deg': [60.0, 135.0, 225.0, 300.0]},
    # A symmetric three-wheel robot.
    'three_wheel': {'robot.wheel_angles_deg': [0.0, 120.0, 240.0],
                    'robot.wheel_betas_deg': [0.0, 0.0, 0.0],
                    'robot.wheel_distance': 0.09},
    # Axes that do not meet in one point, and a different distance per wheel.
    'skewed': {'robot.wheel_angles_deg': [50.0, 130.0, 230.0, 310.0],
               'robot.wheel_betas_deg': [5.0, -5.0, 10.0, -10.0],
               'robot.wheel_distance': None,
               'robot.wheel_distances': [0.080, 0.085, 0.078, 0.082]},
}


def default_flat(**overrides: Any) -> Dict[str, Any]:
    """
    Return the flat default configuration, ``{'robot.mass': 2.5, ...}``, with overrides.

    A key may be dotted (pass it as ``**{'robot.mass': 1.0}``) or use ``__`` for the dot
    (``robot__mass=1.0``). A value of None removes the key (its schema default applies).
    """
    flat = {name: list(value) if isinstance(value, list) else value
            for name, value in _DEFAULTS.items()}
    for name, value in overrides.items():
        name = name.replace('__', '.')
        if value is None:
            flat.pop(name, None)
        else:
            flat[name] = value
    return flat


def layout_flat(layout: str, **overrides: Any) -> Dict[str, Any]:
    """Return the flat configuration of one of :data:`LAYOUTS`, with further overrides."""
    return default_flat(**{**LAYOUTS[layout], **overrides})


def make_params(**overrides: Any) -> OmniParams:
    """Return validated parameters of :func:`default_flat` with ``overrides``."""
    return params_from_flat(default_flat(**overrides))


def make_model(**overrides: Any) -> OmniModel:
    """Return the :class:`OmniModel` of :func:`default_flat` with ``overrides``."""
    return OmniModel(make_params(**overrides))


@pytest.fixture
def report_params() -> OmniParams:
    """Return the validated parameters of the shipped report config, every section."""
    return load_params(REPORT_CONFIG)


@pytest.fixture
def default_params() -> OmniParams:
    """Return the validated parameters of :func:`default_flat`."""
    return make_params()
