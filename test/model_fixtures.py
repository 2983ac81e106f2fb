"""
Shared helpers of the model tests: the default configuration of MODEL_NOTES as a flat dict.

Plain functions, no pytest fixtures, so that any test module can import them::

    from model_fixtures import default_flat, make_model
    model = make_model(**{'robot.mass': 0.01})
    model = make_model(robot__mass=0.01)          # the same: '__' stands for '.'
"""

from typing import Any, Dict

from ssl_omni_control.model.dynamics import OmniModel
from ssl_omni_control.model.schema import OmniParams
from ssl_omni_sim.studies.config import params_from_flat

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
