"""
ROS 2 parameters from the one schema of :mod:`ssl_omni_control.model.params`, for the nodes.

:class:`NodeParameters` declares every parameter of the schema on a node, typed and described
(read-only for structure such as the wheel layout), validates them all at once through
:func:`~ssl_omni_control.model.params.params_from_flat`, and validates every later change the same
way: a change that breaks a rule is rejected with the rule as the reason and the old value
stays. Integers are accepted where a double is meant, from a params file and at run time.
"""

import os
import signal
import sys
import threading
from typing import Any, Callable, Dict, Iterable, List, Optional

from rcl_interfaces.msg import (FloatingPointRange, ParameterDescriptor, ParameterType,
                                SetParametersResult)
import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.signals import SignalHandlerOptions

from ssl_omni_control.model.params import (BOOL, check_names, ConfigError, DOUBLE, DOUBLE_ARRAY,
                                           EFFICIENCY, ENCODER_NOISE, INTEGER, NON_NEGATIVE,
                                           OmniParams, PARAMETER_SPECS, params_from_flat,
                                           ParamSpec, POSITIVE, STRING)

EXIT_CONFIG = 2

#: Where Fast DDS looks for a profile file (its older name first, as Jazzy's Fast DDS 2.14).
DDS_PROFILE_VARIABLES = ('FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE')
#: The profile our nodes start with when none is set: UDP sends that never block (see it).
DDS_PROFILE = os.path.join(os.path.dirname(os.path.abspath(__file__)), 'fastdds_profile.xml')

_ROS_TYPES = {
    DOUBLE: ParameterType.PARAMETER_DOUBLE,
    DOUBLE_ARRAY: ParameterType.PARAMETER_DOUBLE_ARRAY,
    STRING: ParameterType.PARAMETER_STRING,
    BOOL: ParameterType.PARAMETER_BOOL,
    INTEGER: ParameterType.PARAMETER_INTEGER,
}
_PARAMETER_TYPES = {
    DOUBLE: Parameter.Type.DOUBLE,
    DOUBLE_ARRAY: Parameter.Type.DOUBLE_ARRAY,
    STRING: Parameter.Type.STRING,
    BOOL: Parameter.Type.BOOL,
    INTEGER: Parameter.Type.INTEGER,
}


#: The closed ranges ROS can show for the schema's rules (the rules themselves may be open at
#: an end, as > 0: the validator enforces them exactly, the range is what tools display).
_RANGES = {
    POSITIVE: (0.0, float('inf')),
    NON_NEGATIVE: (0.0, float('inf')),
    EFFICIENCY: (0.0, 1.0),
    ENCODER_NOISE: (0.0, 1000.0),
}


def _descriptor(spec: ParamSpec) -> ParameterDescriptor:
    unit = f' [{spec.unit}]' if spec.unit else ''
    constraints = spec.rule.text if spec.kind in (DOUBLE, DOUBLE_ARRAY, INTEGER) else ''
    if spec.choices:
        constraints = 'one of ' + ', '.join(spec.choices)
    descriptor = ParameterDescriptor(name=spec.name, type=_ROS_TYPES[spec.kind],
                                     description=spec.description + unit,
                                     additional_constraints=constraints,
                                     read_only=spec.read_only)
    if spec.kind == DOUBLE and spec.rule in _RANGES:
        low, high = _RANGES[spec.rule]
        descriptor.floating_point_range = [FloatingPointRange(from_value=low, to_value=high)]
    return descriptor


def _as_declared_type(spec: ParamSpec, parameter: Parameter) -> Parameter:
    """Return ``parameter`` as the spec's type where the value allows it (2 -> 2.0)."""
    kind, value = parameter.type_, parameter.value
    if spec.kind == DOUBLE and kind == Parameter.Type.INTEGER:
        return Parameter(parameter.name, Parameter.Type.DOUBLE, float(value))
    if spec.kind == DOUBLE_ARRAY and kind == Parameter.Type.INTEGER_ARRAY:
        return Parameter(parameter.name, Parameter.Type.DOUBLE_ARRAY, [float(v) for v in value])
    if spec.kind == DOUBLE_ARRAY and kind == Parameter.Type.NOT_SET:
        # An empty YAML list has no element type; it is the empty double array.
        return Parameter(parameter.name, Parameter.Type.DOUBLE_ARRAY, [])
    return parameter


def _plain(value: Any) -> Any:
    """Return a ROS parameter value as a plain Python value (arrays to lists)."""
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    return list(value)


class NodeParameters:
    """
    The schema's parameters on one node: declared, validated, and kept valid at run time.

    Parameters
    ----------
    node : rclpy.node.Node
        The node to declare on.
    on_change : callable, optional
        Called with the new :class:`OmniParams` before a run-time change is accepted; raising
        ``ValueError`` rejects the change with the exception's text as the reason. It runs in
        the parameter service's callback, never inside a control step.

    Raises
    ------
    ConfigError
        At construction, for the first invalid or unknown parameter.

    """

    def __init__(self, node: Node, *,
                 on_change: Optional[Callable[[OmniParams], None]] = None,
                 specs: Iterable[ParamSpec] = PARAMETER_SPECS):
        self._node = node
        self._specs = {spec.name: spec for spec in specs}
        self._on_change = on_change
        self._coerce_overrides()
        # Validate what the file and the command line give before declaring anything, so a
        # bad value is reported by our rule, in one line, not by a declaration exception.
        overrides = getattr(node, '_parameter_overrides', {})
        params_from_flat({name: _plain(parameter.value) for name, parameter in overrides.items()
                          if name in self._specs})
        self._flat: Dict[str, Any] = {}
        for spec in self._specs.values():
            if spec.required:  # always given (checked above): declared by type
                declared = node.declare_parameter(spec.name, _PARAMETER_TYPES[spec.kind],
                                                  _descriptor(spec))
            elif spec.default == []:
                declared = self._declare_empty_array(spec)
            else:
                declared = node.declare_parameter(spec.name, spec.default, _descriptor(spec))
            self._flat[spec.name] = _plain(declared.value)
        self.params = params_from_flat(self._flat)
        node.add_pre_set_parameters_callback(self._coerce_changes)
        node.add_on_set_parameters_callback(self._validate_changes)

    def _declare_empty_array(self, spec: ParamSpec) -> Parameter:
        """
        Declare a double array whose default is empty, with that value.

        rclpy infers no type from an empty list (it takes it for a byte array), and a
        parameter declared by type alone stays uninitialised, which makes GetParameters (and
        ``ros2 param dump``) answer nothing for a whole request that names it. So it is
        declared writable, set to the empty double array unless the file gave it, and only
        then made read-only where the schema says so.
        """
        node = self._node
        descriptor = _descriptor(spec)
        writable = ParameterDescriptor()
        writable.name, writable.type = descriptor.name, descriptor.type
        declared = node.declare_parameter(spec.name, _PARAMETER_TYPES[spec.kind], writable)
        if declared.value is None:
            node.set_parameters([Parameter(spec.name, _PARAMETER_TYPES[spec.kind], [])])
        node.set_descriptor(spec.name, descriptor)
        return node.get_parameter(spec.name)

    def _coerce_overrides(self) -> None:
        # rclpy compares the type of a params-file value with the declared type before any
        # callback runs, so `mass: 2` would be refused as an integer. The overrides are only
        # reachable through this attribute; convert ours in place before declaring.
        overrides = getattr(self._node, '_parameter_overrides', {})
        check_names({name: parameter.value for name, parameter in overrides.items()},
                    self._specs)
        for name, parameter in overrides.items():
            if name in self._specs:
                overrides[name] = _as_declared_type(self._specs[name], parameter)

    def _coerce_changes(self, parameters: List[Parameter]) -> List[Parameter]:
        return [_as_declared_type(self._specs[p.name], p) if p.name in self._specs else p
                for p in parameters]

    def _validate_changes(self, parameters: List[Parameter]) -> SetParametersResult:
        changed = dict(self._flat)
        for parameter in parameters:
            if parameter.name in self._specs:
                changed[parameter.name] = _plain(parameter.value)
        try:
            params = params_from_flat(changed)
            if self._on_change is not None and params != self.params:
                self._on_change(params)
        except ValueError as error:
            return SetParametersResult(successful=False, reason=str(error))
        except Exception as error:  # noqa: B902 -- an escape would kill the node: refuse
            return SetParametersResult(successful=False,
                                       reason=f'refused: {error.__class__.__name__}: {error}')
        self._flat = changed
        self.params = params
        return SetParametersResult(successful=True)


#: The longest rejection text a node logs or reports (a message's values can be 10^4 long).
MAX_REASON_LENGTH = 240


def clipped(text: str, limit: int = MAX_REASON_LENGTH) -> str:
    """Return ``text`` cut to ``limit`` characters, marked with '...' where it was cut."""
    return text if len(text) <= limit else text[:limit - 3] + '...'


def choose_dds_profile(environ=os.environ) -> Optional[str]:
    """
    Give Fast DDS the packaged profile (non-blocking UDP sends) unless one is chosen already.

    Call it before ``rclpy.init``. Nothing changes when the RMW is not Fast DDS or when the
    user set a profile file of their own; returns the profile set, or None.
    """
    rmw = environ.get('RMW_IMPLEMENTATION') or 'rmw_fastrtps_cpp'
    if not rmw.startswith('rmw_fastrtps') or any(environ.get(name)
                                                 for name in DDS_PROFILE_VARIABLES):
        return None
    environ[DDS_PROFILE_VARIABLES[0]] = DDS_PROFILE
    return DDS_PROFILE


def run_node(node_factory: Callable[[], Node], name: str,
             args: Optional[List[str]] = None) -> int:
    """
    Run a node the Jazzy way; a configuration error ends with one line and exit code 2.

    One thread spins every callback (on two cores a thread pool costs more than it gives).
    SIGINT and SIGTERM end the spin between callbacks; the context is shut down only after
    the last callback has returned, so no callback publishes on a dead context. Fast DDS gets
    the packaged profile first (:func:`choose_dds_profile`), so that no publish blocks the
    loop when a link goes down.
    """
    profile = choose_dds_profile()
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except Exception as error:  # rclpy raises its own RCLError for a bad --ros-args file
        print(f'{name}: error: {_first_line(error)}', file=sys.stderr)
        return EXIT_CONFIG
    try:
        node = node_factory()
    except (ConfigError, ValueError) as error:
        print(f'{name}: error: {error}', file=sys.stderr)
        rclpy.try_shutdown()
        return EXIT_CONFIG
    if profile is not None:
        node.get_logger().info(f'Fast DDS profile {profile} (non-blocking UDP sends); set '
                               f'{DDS_PROFILE_VARIABLES[0]} to use your own')
    stop = threading.Event()
    for number in (signal.SIGINT, signal.SIGTERM):
        signal.signal(number, lambda *_: stop.set())
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        while not stop.is_set() and rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def _first_line(error: Exception) -> str:
    text = str(error).strip().splitlines()
    return text[0] if text else error.__class__.__name__
