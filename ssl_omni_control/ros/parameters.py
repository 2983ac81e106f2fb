"""
The ROS edge of a configuration schema: parameters declared on a node, and the node's main.

:class:`NodeParameters` declares every parameter of a node's
:class:`~ssl_omni_control.model.schema.Schema` (its own sections and the robot's), typed and
described, read-only unless the schema names it a run-time parameter; validates them all at
once through :meth:`Schema.build`, and every later change the same way: a change that breaks a
rule is rejected with the rule as the reason and the old value stays. Integers are accepted
where a double is meant, from a params file and at run time. :func:`run_node` is the nodes'
``main``.
"""

import os
import signal
import sys
from typing import Any, Callable, Dict, List, Optional

from rcl_interfaces.msg import (FloatingPointRange, ParameterDescriptor, ParameterType,
                                SetParametersResult)
import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.signals import SignalHandlerOptions
from rclpy.task import Future
from ssl_omni_control.model.schema import (BOOL, ConfigError, DOUBLE, DOUBLE_ARRAY, INTEGER,
                                           OmniParams, ParamSpec, Schema, STRING)

EXIT_CONFIG = 2

#: Where Fast DDS looks for a profile file (its older name first, as Jazzy's Fast DDS 2.14).
DDS_PROFILE_VARIABLES = ('FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE')
_HERE = os.path.dirname(os.path.abspath(__file__))
#: The profile our nodes start with when none is set: UDP sends that never block, and SHM.
DDS_PROFILE = os.path.join(_HERE, 'fastdds_profile.xml')
#: The same on the loopback interface alone: what the nodes make of LOCALHOST discovery.
DDS_LOOPBACK_PROFILE = os.path.join(_HERE, 'fastdds_loopback.xml')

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


def _descriptor(spec: ParamSpec, read_only: bool) -> ParameterDescriptor:
    unit = f' [{spec.unit}]' if spec.unit else ''
    constraints = spec.rule.text if spec.kind in (DOUBLE, DOUBLE_ARRAY, INTEGER) else ''
    if spec.choices:
        constraints = 'one of ' + ', '.join(spec.choices)
    descriptor = ParameterDescriptor(name=spec.name, type=_ROS_TYPES[spec.kind],
                                     description=spec.description + unit,
                                     additional_constraints=constraints,
                                     read_only=read_only)
    if spec.kind == DOUBLE and spec.rule.display_range is not None:
        low, high = spec.rule.display_range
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


def _given_names(node: Node) -> List[str]:
    """Return the names of the parameter overrides the node was started with."""
    # rclpy (Jazzy) has no public accessor for them; the names are only read here, to report
    # a misspelt parameter of one of our sections, and nothing of rclpy's is written.
    return list(getattr(node, '_parameter_overrides', {}))


class NodeParameters:
    """
    A schema's parameters on one node: declared, validated, and kept valid at run time.

    Parameters
    ----------
    node : rclpy.node.Node
        The node to declare on.
    schema : Schema
        The sections the node uses (only those are declared); its ``runtime`` names are the
        parameters that may change while the node runs, the others are read-only.
    on_change : callable, optional
        Called with the new :class:`OmniParams` before a run-time change is accepted; raising
        ``ValueError`` rejects the change with the exception's text as the reason. It runs in
        the parameter service's callback, never inside a control step.

    Raises
    ------
    ConfigError
        At construction, for the first invalid parameter, or an unknown one in a section of
        the schema (a typo).

    """

    def __init__(self, node: Node, schema: Schema, *,
                 on_change: Optional[Callable[[OmniParams], None]] = None):
        self._node = node
        self._schema = schema
        self._on_change = on_change
        schema.check_names(_given_names(node))
        # Declared dynamically typed first, so rclpy takes what the file or the command line
        # gives as it is; our rules then judge it (one line naming the rule, not a
        # declaration exception) before the parameter gets its type and description.
        given = {}
        for spec in schema.specs:
            declared = node.declare_parameter(spec.name, None,
                                              ParameterDescriptor(dynamic_typing=True))
            given[spec.name] = _plain(declared.value)
        self.params = schema.build(given)
        self._flat: Dict[str, Any] = schema.resolve(given)
        runtime = set(schema.runtime)
        for spec in schema.specs:
            typed = Parameter(spec.name, _PARAMETER_TYPES[spec.kind], self._flat[spec.name])
            node.set_descriptor(spec.name, _descriptor(spec, spec.name not in runtime),
                                alternative_value=typed.get_parameter_value())
        node.add_pre_set_parameters_callback(self._coerce_changes)
        node.add_on_set_parameters_callback(self._validate_changes)

    def _coerce_changes(self, parameters: List[Parameter]) -> List[Parameter]:
        specs = self._schema.by_name
        return [_as_declared_type(specs[p.name], p) if p.name in specs else p
                for p in parameters]

    def _validate_changes(self, parameters: List[Parameter]) -> SetParametersResult:
        changed = dict(self._flat)
        for parameter in parameters:
            if parameter.name in self._schema.by_name:
                changed[parameter.name] = _plain(parameter.value)
        try:
            params = self._schema.build(changed)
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

    ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` (and no ``ROS_STATIC_PEERS``) is served by
    :data:`DDS_LOOPBACK_PROFILE`, UDP on 127.0.0.1 with unicast discovery there, and the range
    handed to rmw_fastrtps becomes ``SYSTEM_DEFAULT``: for LOCALHOST, rmw_fastrtps_cpp of
    Jazzy replaces the profile's transports with its own, shared memory among them, and a
    SIGKILLed peer then stalls this node's publishing for 1-3 s (README "Reliability").
    With static peers LOCALHOST is left as it is (their addresses are rmw's to add), shared
    memory included.
    """
    rmw = environ.get('RMW_IMPLEMENTATION') or 'rmw_fastrtps_cpp'
    if not rmw.startswith('rmw_fastrtps') or any(environ.get(name)
                                                 for name in DDS_PROFILE_VARIABLES):
        return None
    localhost = environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE', '').strip().upper() == 'LOCALHOST'
    if localhost and not environ.get('ROS_STATIC_PEERS', '').strip(' ;'):
        environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'SYSTEM_DEFAULT'
        environ[DDS_PROFILE_VARIABLES[0]] = DDS_LOOPBACK_PROFILE
        return DDS_LOOPBACK_PROFILE
    environ[DDS_PROFILE_VARIABLES[0]] = DDS_PROFILE
    return DDS_PROFILE


def run_node(node_factory: Callable[[], Node], name: str,
             args: Optional[List[str]] = None) -> int:
    """
    Run a node as ros2/examples' ``jazzy`` branch does; a configuration error exits 2.

    ``rclpy.init(args=...)``, the node, spin inside ``try/except (KeyboardInterrupt,
    ExternalShutdownException)``, and in ``finally`` the node destroyed and
    ``rclpy.try_shutdown()``. One documented difference: rclpy's own SIGINT/SIGTERM handler
    shuts the context down at once, so a callback running at that moment would publish on a
    dead context and end the node with a traceback. Here the signal only triggers a guard
    condition, whose callback (run by the executor like any other) completes the future the
    spin loop checks: the loop ends after the running callback, and the context is shut down
    only after that. One thread spins every callback (on two cores a thread pool
    costs more than it gives), with ``spin_once``: Jazzy's ``spin_until_future_complete``
    leaks a callback a pass. Fast DDS gets the packaged profile first
    (:func:`choose_dds_profile`), so that no publish blocks the loop when a link goes down
    or a peer dies.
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
        what = ('UDP on loopback only, no shared memory, for '
                'ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST' if profile == DDS_LOOPBACK_PROFILE
                else 'shared memory and UDP')
        node.get_logger().info(f'Fast DDS profile {profile} ({what}, non-blocking UDP sends); '
                               f'set {DDS_PROFILE_VARIABLES[0]} to use your own')
    stop = Future()
    wake = node.create_guard_condition(lambda: stop.done() or stop.set_result(True))
    for number in (signal.SIGINT, signal.SIGTERM):
        signal.signal(number, lambda *_: wake.trigger())
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        # Not rclpy.spin_until_future_complete: Jazzy's executor adds a done callback to the
        # future at every pass (spin_once_until_future_complete), and a node spins for hours
        # on this one: its memory grew about 30 MiB a minute at 1 kHz. spin_once adds nothing.
        while not stop.done():
            executor.spin_once()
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
