"""
Parameter fuzzing through the nodes' real SetParameters services, in-process.

An ``OmniControllerNode`` (LQR, SISO, and SISO with hand-set gains) and an ``OmniPlantNode``
run in a private context each (in a namespace of their own), with a client node in the same
context that calls ``<node>/set_parameters`` (rcl_interfaces/srv/SetParameters) and spins
until the future completes. Every run-time parameter of each node's schema
(``CONTROLLER_SCHEMA``, ``PLANT_SCHEMA``: each node declares only its own sections and the
robot's) is set to NaN, +-Inf, 1e308, 1.797e308, subnormals, -1, 0, wrong types (a string for
a double, a double for a string, a list for a scalar, an unset value), values out
of range and values that make a design fail, and to a valid retune. Properties, per call:

- it is answered within :data:`ANSWER_TIMEOUT` seconds and the node survives (no exception
  escapes a callback into the executor);
- a value that breaks a documented rule is refused, with a non-empty reason; a valid retune
  is accepted; other values (allowed by the rules, extreme) may go either way;
- after a refusal the parameter read back (GetParameters) and the core's parameters are
  unchanged; after an acceptance the value reads back and the core takes it;
- either way the node keeps working: the controller's published currents stay finite, within
  the ``motor.max_current`` in force and without law faults; the plant keeps stepping and
  publishing finite states.
"""

import os
import time

from conftest import REPORT_CONFIG as CONFIG
from geometry_msgs.msg import Twist
from hypothesis import given, HealthCheck, Phase, settings, strategies as st
import numpy as np
import pytest
from rcl_interfaces.msg import Parameter as ParameterMsg, ParameterType, ParameterValue
from rcl_interfaces.srv import GetParameters, SetParameters, SetParametersAtomically
import rclpy
from rclpy.context import Context
from rclpy.exceptions import ParameterUninitializedException
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import JointState
from ssl_omni_control.control.schema import CONTROLLER_SCHEMA
from ssl_omni_control.model.schema import EFFICIENCY, NON_NEGATIVE, POSITIVE
from ssl_omni_control.ros.controller_node import OmniControllerNode
from ssl_omni_sim.plant.schema import ENCODER_NOISE, PLANT_SCHEMA
from ssl_omni_sim.ros.plant_node import OmniPlantNode
from ssl_omni_sim.studies.config import STUDY_SCHEMA
from std_msgs.msg import Float64MultiArray

pytestmark = pytest.mark.ros

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), '..')
#: Seconds a SetParameters call may take to be answered (generous: the machine is shared).
ANSWER_TIMEOUT = 10.0
#: Seconds the node may take to show it still works after a call.
WORK_TIMEOUT = 20.0
NAN = float('nan')
INF = float('inf')
HUGE = 1.797e308
N = 4
SLACK = 1e-9

SPECS_BY_NAME = STUDY_SCHEMA.by_name
#: Each rig's node and the schema it declares.
SCHEMAS = {'lqr': CONTROLLER_SCHEMA, 'siso': CONTROLLER_SCHEMA, 'siso_hand': CONTROLLER_SCHEMA,
           'plant': PLANT_SCHEMA}
CONTROLLER_WRITABLE = list(CONTROLLER_SCHEMA.runtime)
PLANT_WRITABLE = list(PLANT_SCHEMA.runtime)
WRITABLE = sorted(set(CONTROLLER_WRITABLE) | set(PLANT_WRITABLE))
READ_ONLY = [spec.name for spec in CONTROLLER_SCHEMA.specs
             if spec.name not in CONTROLLER_SCHEMA.runtime]

#: A valid retune of each writable double parameter (accepted by every rig).
GOOD = {
    'motor.max_current': 4.0, 'motor.supply_voltage': 22.0, 'plant.encoder_noise_std': 0.01,
    'plant.command_timeout': 0.2, 'controller.max_linear_velocity': 2.0,
    'controller.max_angular_velocity': 8.0, 'controller.max_linear_acceleration': 3.0,
    'controller.max_angular_acceleration': 30.0, 'controller.voltage_margin': 0.8,
    'controller.siso.bandwidth_hz': 20.0, 'controller.siso.damping': 0.9,
    'controller.lqr.q_speed': 0.02, 'controller.lqr.q_integral': 400.0,
    'controller.lqr.r_current': 0.1, 'controller.cmd_vel_timeout': 0.3,
    'controller.feedback_timeout': 0.1, 'controller.traction_margin': 0.8,
}
#: The hand-set gains of the ``siso_hand`` rig (one value for every wheel).
HAND_KP, HAND_KI = 1.2, 56.0

REFUSE, ACCEPT, EITHER = 'refuse', 'accept', 'either'
#: What :meth:`Rig.get` returns for a parameter GetParameters gives no value for.
UNINITIALIZED = ('uninitialized', None)


# --- values and what must become of them --------------------------------------------------

def unset():
    """Return a ParameterValue of type NOT_SET (no value: a request to undeclare)."""
    return ParameterValue(type=ParameterType.PARAMETER_NOT_SET)


def double_cases(name):
    """Return ``[(value, expectation)]`` for a writable double parameter."""
    rule = SPECS_BY_NAME[name].rule
    assert rule in (POSITIVE, NON_NEGATIVE, EFFICIENCY, ENCODER_NOISE), name
    # 0 breaks "> 0"; where ">= 0" allows it, it is the default (noise) or documented
    # (cmd_vel_timeout 0 disables), except for an LQR weight, which may make the design fail.
    zero = REFUSE if rule not in (NON_NEGATIVE, ENCODER_NOISE) else (
        EITHER if name == 'controller.lqr.q_speed' else ACCEPT)
    beyond_one = REFUSE if rule in (EFFICIENCY, ENCODER_NOISE) else EITHER
    good = GOOD[name]
    cases = [
        (NAN, REFUSE), (INF, REFUSE), (-INF, REFUSE), (-1.0, REFUSE), (0.0, zero),
        (5e-324, EITHER), (1e308, beyond_one), (HUGE, beyond_one), ('abc', REFUSE),
        ([good], REFUSE), (True, REFUSE), (unset(), REFUSE), (good, ACCEPT),
    ]
    if rule is EFFICIENCY:
        cases += [(1.5, REFUSE), (1, ACCEPT)]
    elif float(good) == int(good):
        cases.append((int(good), ACCEPT))
    else:
        cases.append((2**62, EITHER))
    return cases


def gain_cases(name, hand_set):
    """Return ``[(value, expectation)]`` for controller.siso.kp or .ki."""
    hand = HAND_KP if name.endswith('kp') else HAND_KI
    if not hand_set:
        # Designed gains: kp and ki are empty, and one alone may not be given.
        return [([1.0], REFUSE), ([1e308], REFUSE), ([NAN], REFUSE), ([], ACCEPT),
                (unset(), EITHER), ('abc', REFUSE), (1.0, REFUSE), ([1.0] * N, REFUSE)]
    return [
        ([NAN], REFUSE), ([INF], REFUSE), ([-1.0], REFUSE), ([-INF], REFUSE),
        ([], REFUSE), (unset(), REFUSE), ([1e308], EITHER), ([HUGE], EITHER),
        ([5e-324], EITHER), ([0.0], EITHER), ([1.0, 2.0], REFUSE), ([1.0] * (N + 1), REFUSE),
        ('abc', REFUSE), (hand, REFUSE), ([True], REFUSE), (['a'], REFUSE),
        ([hand * 1.1], ACCEPT), ([hand * 0.9] * N, ACCEPT), ([int(hand) + 1], ACCEPT),
    ]


def cases_for(name, hand_set=False):
    """Return ``[(value, expectation)]`` for the writable parameter ``name``."""
    spec = SPECS_BY_NAME[name]
    if spec.kind == 'double':
        return double_cases(name)
    if spec.kind == 'double_array':
        return gain_cases(name, hand_set)
    if spec.kind == 'string':
        wrong = [('', REFUSE), ('pid', REFUSE), (spec.choices[0].upper(), REFUSE),
                 (spec.choices[0] + ' ', REFUSE), ('x' * 10_000, REFUSE), (1.0, REFUSE),
                 ([spec.choices[0]], REFUSE), (unset(), REFUSE)]
        return wrong + [(choice, ACCEPT) for choice in spec.choices]
    if spec.kind == 'bool':
        return [('true', REFUSE), (1, REFUSE), (1.0, REFUSE), ([True], REFUSE),
                (unset(), REFUSE), (False, ACCEPT), (True, ACCEPT)]
    assert spec.kind == 'integer', name
    return [(-1, REFUSE), (21, REFUSE), (2**63 - 1, REFUSE), (-2**63, REFUSE), (1.5, REFUSE),
            (2.0, REFUSE), ('2', REFUSE), ([2], REFUSE), (unset(), REFUSE), (20, EITHER),
            (0, ACCEPT), (4, ACCEPT), (2, ACCEPT)]


def parameter_value(value) -> ParameterValue:
    """Return the rcl_interfaces ParameterValue of a Python value (typed as ROS sees it)."""
    if isinstance(value, ParameterValue):
        return value
    if isinstance(value, bool):
        return ParameterValue(type=ParameterType.PARAMETER_BOOL, bool_value=value)
    if isinstance(value, int):
        return ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=value)
    if isinstance(value, float):
        return ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=value)
    if isinstance(value, str):
        return ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=value)
    assert isinstance(value, list), value
    if value and all(isinstance(v, bool) for v in value):
        return ParameterValue(type=ParameterType.PARAMETER_BOOL_ARRAY, bool_array_value=value)
    if value and all(isinstance(v, int) for v in value):
        return ParameterValue(type=ParameterType.PARAMETER_INTEGER_ARRAY,
                              integer_array_value=value)
    if value and all(isinstance(v, str) for v in value):
        return ParameterValue(type=ParameterType.PARAMETER_STRING_ARRAY,
                              string_array_value=value)
    return ParameterValue(type=ParameterType.PARAMETER_DOUBLE_ARRAY,
                          double_array_value=[float(v) for v in value])


def plain(msg: ParameterValue):
    """Return ``(type, value)`` of a ParameterValue, arrays as lists: comparable."""
    field = {
        ParameterType.PARAMETER_NOT_SET: None,
        ParameterType.PARAMETER_BOOL: 'bool_value',
        ParameterType.PARAMETER_INTEGER: 'integer_value',
        ParameterType.PARAMETER_DOUBLE: 'double_value',
        ParameterType.PARAMETER_STRING: 'string_value',
        ParameterType.PARAMETER_BYTE_ARRAY: 'byte_array_value',
        ParameterType.PARAMETER_BOOL_ARRAY: 'bool_array_value',
        ParameterType.PARAMETER_INTEGER_ARRAY: 'integer_array_value',
        ParameterType.PARAMETER_DOUBLE_ARRAY: 'double_array_value',
        ParameterType.PARAMETER_STRING_ARRAY: 'string_array_value',
    }[msg.type]
    value = None if field is None else getattr(msg, field)
    return msg.type, (list(value) if not isinstance(value, (bool, int, float, str, type(None)))
                      else value)


def as_declared(name, value: ParameterValue):
    """Return ``plain`` of ``value`` as the node stores it: integers become doubles."""
    kind, plain_value = plain(value)
    spec = SPECS_BY_NAME[name]
    if spec.kind == 'double' and kind == ParameterType.PARAMETER_INTEGER:
        return ParameterType.PARAMETER_DOUBLE, float(plain_value)
    if spec.kind == 'double_array' and kind == ParameterType.PARAMETER_INTEGER_ARRAY:
        return ParameterType.PARAMETER_DOUBLE_ARRAY, [float(v) for v in plain_value]
    if spec.kind == 'double_array' and kind == ParameterType.PARAMETER_NOT_SET:
        return ParameterType.PARAMETER_DOUBLE_ARRAY, []
    return kind, plain_value


# --- the rigs -----------------------------------------------------------------------------

class Peer(Node):
    """The client: parameter services, and the other side of the node's topics."""

    def __init__(self, target: str, kind: str, **kwargs):
        super().__init__('param_fuzz_peer', **kwargs)
        service = f'{target}/'
        self.set_client = self.create_client(SetParameters, service + 'set_parameters')
        self.atomic_client = self.create_client(SetParametersAtomically,
                                                service + 'set_parameters_atomically')
        self.get_client = self.create_client(GetParameters, service + 'get_parameters')
        self.currents = []
        self.states = 0
        self._fed = 0.0
        if kind == 'plant':
            self.create_subscription(JointState, 'wheel_states', self._on_state,
                                     qos_profile_sensor_data)
            self.commands = self.create_publisher(Float64MultiArray,
                                                  'wheel_current_commands', 10)
        else:
            self.create_subscription(Float64MultiArray, 'wheel_current_commands',
                                     lambda msg: self.currents.append(list(msg.data)), 100)
            self.twist = self.create_publisher(Twist, 'cmd_vel', 10)
            self.wheel_states = self.create_publisher(JointState, 'wheel_states', 10)

    def _on_state(self, msg):
        self.states += 1

    def feed(self):
        """Publish one round of inputs to the node under test (at most every 2 ms)."""
        now = time.monotonic()
        if now - self._fed < 0.002:
            return
        self._fed = now
        if hasattr(self, 'commands'):
            self.commands.publish(Float64MultiArray(data=[2.0, 2.0, -2.0, -2.0]))
            return
        twist = Twist()
        twist.linear.x, twist.linear.y, twist.angular.z = 0.5, -0.2, 1.0
        self.twist.publish(twist)
        self.wheel_states.publish(JointState(name=[f'wheel_{i}' for i in range(1, N + 1)],
                                             position=[0.0] * N, velocity=[1.0, -2.0, 3.0, 0.5]))


class NodeDied(Exception):
    """An exception escaped a callback of the node under test into the executor."""


class Rig:
    """One node under test, its peer and an executor, in a context and namespace of its own."""

    COUNT = 0

    def __init__(self, kind: str):
        Rig.COUNT += 1
        self.kind = kind
        namespace = f'/param_fuzz_{kind}_{Rig.COUNT}'
        arguments = ['--ros-args', '--params-file', CONFIG, '-r', f'__ns:={namespace}']
        if kind in ('siso', 'siso_hand'):
            arguments += ['-p', 'controller.mode:=siso']
        if kind == 'siso_hand':
            arguments += ['-p', f'controller.siso.kp:=[{HAND_KP}]',
                          '-p', f'controller.siso.ki:=[{HAND_KI}]']
        self.context = Context()
        rclpy.init(context=self.context)
        node_class = OmniPlantNode if kind == 'plant' else OmniControllerNode
        self.node = node_class(context=self.context, cli_args=arguments)
        self.peer = Peer(f'{namespace}/{self.node.get_name()}', kind, context=self.context,
                         namespace=namespace)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.executor.add_node(self.peer)
        self.dead = None
        for client in (self.peer.set_client, self.peer.atomic_client, self.peer.get_client):
            assert client.wait_for_service(timeout_sec=10.0), 'parameter services not found'

    def close(self):
        """Destroy the nodes and shut the context down."""
        self.executor.shutdown()
        self.peer.destroy_node()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)

    @property
    def core(self):
        """Return the core of the node under test (OmniController or OmniPlant)."""
        return self.node.plant if self.kind == 'plant' else self.node.controller

    def spin_until(self, condition, timeout):
        """Spin until ``condition()``; raise NodeDied if a callback raised into the executor."""
        deadline = time.monotonic() + timeout
        while not condition():
            if time.monotonic() > deadline:
                return False
            self.peer.feed()
            try:
                self.executor.spin_once(timeout_sec=0.005)
            except Exception as error:  # noqa: B902 -- the node died: report, never hide
                self.dead = error
                raise NodeDied(f'{error.__class__.__name__}: {error}') from error
        return True

    def call(self, client, request):
        """Call a service and return the response, or None after ANSWER_TIMEOUT."""
        future = client.call_async(request)
        if not self.spin_until(future.done, ANSWER_TIMEOUT):
            if hasattr(client, 'remove_pending_request'):
                client.remove_pending_request(future)
            return None
        return future.result()

    def set(self, name, value):
        """Set one parameter through SetParameters; return its SetParametersResult or None."""
        request = SetParameters.Request(
            parameters=[ParameterMsg(name=name, value=parameter_value(value))])
        response = self.call(self.peer.set_client, request)
        return None if response is None else response.results[0]

    def set_atomically(self, values):
        """Set several parameters through SetParametersAtomically; return the result."""
        request = SetParametersAtomically.Request(parameters=[
            ParameterMsg(name=name, value=parameter_value(value))
            for name, value in values.items()])
        response = self.call(self.peer.atomic_client, request)
        return None if response is None else response.result

    def get(self, name):
        """
        Return ``plain`` of the parameter read back through GetParameters.

        :data:`UNINITIALIZED` when the response holds no value for it (rclpy answers so for a
        parameter declared with a type and no value).
        """
        response = self.call(self.peer.get_client, GetParameters.Request(names=[name]))
        assert response is not None, f'GetParameters {name} not answered'
        return plain(response.values[0]) if response.values else UNINITIALIZED

    def local(self, name):
        """Return ``plain`` of the parameter as the node holds it (in-process, no service)."""
        try:
            return plain(self.node.get_parameter(name).get_parameter_value())
        except ParameterUninitializedException:
            return UNINITIALIZED

    def check_working(self):
        """
        Assert the node still works; return a description of the problem, or ''.

        Controller: at least five more control steps, then ten published current vectors,
        the last five finite and within the motor.max_current in force, and no law fault.
        Plant: at least ten more steps and three wheel_states messages (best effort), every
        sample seen finite.
        """
        core = self.core
        if self.kind == 'plant':
            start_time, start_states = self.node.last_sample.time, self.peer.states
            bad = set()

            def stepped():
                sample = self.node.last_sample
                bad.update(field for field, value in zip(sample._fields, sample)
                           if not np.isfinite(np.asarray(value, dtype=float)).all())
                return (sample.time >= start_time + 0.01
                        and self.peer.states >= start_states + 3)

            if not self.spin_until(stepped, WORK_TIMEOUT):
                return (f'the plant stopped: t {start_time} -> {self.node.last_sample.time}, '
                        f'{self.peer.states - start_states} wheel_states published'
                        + (f'; non-finite sample fields {sorted(bad)}' if bad else ''))
            return f'non-finite plant sample fields {sorted(bad)}' if bad else ''
        steps, faults = core.steps, getattr(core, 'faults', 0)
        if not self.spin_until(lambda: core.steps >= steps + 5, WORK_TIMEOUT):
            return 'the control loop stopped'
        del self.peer.currents[:]
        # The last five of ten: none of them can be from before a change was applied.
        if not self.spin_until(lambda: len(self.peer.currents) >= 10, WORK_TIMEOUT):
            return 'no wheel_current_commands published'
        limit = core.params.motor.max_current
        for currents in self.peer.currents[-5:]:
            if not (np.isfinite(currents).all() and np.abs(currents).max() <= limit + SLACK):
                return f'currents {currents} (limit {limit})'
        if getattr(core, 'faults', 0) != faults:
            return f'{core.faults - faults} law faults (zero current sent)'
        return ''

    def settle(self):
        """Spin two steps of the node (a change in flight is then applied); False if none."""
        if self.kind == 'plant':
            start = self.node.last_sample.time
            return self.spin_until(lambda: self.node.last_sample.time >= start + 0.002,
                                   WORK_TIMEOUT)
        steps = self.core.steps
        return self.spin_until(lambda: self.core.steps >= steps + 2, WORK_TIMEOUT)


@pytest.fixture(scope='module')
def rigs():
    """Yield a function returning a live rig of a kind; one rig is alive at a time."""
    live = {}

    def get(kind, fresh=False):
        rig = live.get(kind)
        if rig is not None and rig.dead is None and not fresh:
            return rig
        for other in list(live):
            live.pop(other).close()
        live[kind] = Rig(kind)
        return live[kind]

    yield get
    for rig in live.values():
        rig.close()


def effective(name, value):
    """Return a ``plain`` value as it acts: an uninitialized gain list is the empty list."""
    if value == UNINITIALIZED and SPECS_BY_NAME[name].kind == 'double_array':
        return ParameterType.PARAMETER_DOUBLE_ARRAY, []
    return value


def set_and_check(get_rig, kind, name, value, expectation):
    """
    Set ``name`` to ``value`` on the rig ``kind`` and check every property; return problems.

    The value before is read in-process, the value after through GetParameters. After an
    call the node must work (:meth:`Rig.check_working`); after a refusal the core's
    parameters must be the old ones; an accepted value is set back (that must be accepted
    too).
    """
    rig = get_rig(kind)
    label = f'{name} = {value!r}'
    try:
        rig.settle()
        before = rig.local(name)
        core_before = rig.core.params
        result = rig.set(name, value)
        if result is None:
            rig.dead = 'timeout'
            return [f'{label}: no answer within {ANSWER_TIMEOUT} s']
        problems = []
        if expectation == REFUSE and result.successful:
            problems.append(f'{label}: accepted, but it breaks a rule')
        if expectation == ACCEPT and not result.successful:
            problems.append(f'{label}: refused ({result.reason}), but it is a valid retune')
        if not result.successful:
            if not result.reason:
                problems.append(f'{label}: refused without a reason')
            if rig.get(name) != before:
                problems.append(f'{label}: refused, yet it reads back {rig.get(name)}')
        else:
            expected = as_declared(name, parameter_value(value))
            if rig.get(name) != expected:
                problems.append(f'{label}: accepted, but it reads back {rig.get(name)}')
        working = rig.check_working()
        if working:
            problems.append(f'{label} ({"accepted" if result.successful else "refused"}): '
                            f'{working}')
        if not result.successful:
            if rig.core.params != core_before:
                problems.append(f'{label}: refused, yet the core took other parameters')
        if (result.successful and expected != effective(name, before)
                and rig.core.params == core_before):
            problems.append(f'{label}: accepted, but the core kept its old parameters')
        if result.successful:
            old = ([] if before == UNINITIALIZED else
                   ParameterValue(type=before[0], **_field(before)))
            restore = rig.set(name, old)
            if restore is None or not restore.successful:
                rig.dead = 'restore'
                problems.append(f'{label}: setting the old value back was refused '
                                f'({None if restore is None else restore.reason})')
        return problems
    except NodeDied as died:
        return [f'{label}: the node died: {died}']


def _field(plain_value):
    """Return the ParameterValue keyword of a ``plain`` (type, value) pair."""
    kind, value = plain_value
    field = {ParameterType.PARAMETER_BOOL: 'bool_value',
             ParameterType.PARAMETER_INTEGER: 'integer_value',
             ParameterType.PARAMETER_DOUBLE: 'double_value',
             ParameterType.PARAMETER_STRING: 'string_value',
             ParameterType.PARAMETER_DOUBLE_ARRAY: 'double_array_value'}[kind]
    return {field: value}


SISO_PARAMETERS = [name for name in CONTROLLER_WRITABLE if name.startswith('controller.siso.')
                   and not name.endswith(('kp', 'ki'))]
CASES = ([('lqr', name) for name in CONTROLLER_WRITABLE]
         + [('siso', name) for name in SISO_PARAMETERS]
         + [('siso_hand', name) for name in ('controller.siso.kp', 'controller.siso.ki')]
         + [('plant', name) for name in PLANT_WRITABLE])


@pytest.mark.parametrize('kind,name', CASES, ids=[f'{k}:{n}' for k, n in CASES])
def test_every_value_is_answered_and_the_node_keeps_working(rigs, kind, name):
    """Every fuzzed value of a writable parameter, through SetParameters: see the module."""
    problems = []
    for value, expectation in cases_for(name, hand_set=kind == 'siso_hand'):
        problems += set_and_check(rigs, kind, name, value, expectation)
    assert not problems, '\n'.join(problems)


@pytest.mark.parametrize('kind', ['lqr', 'plant'])
def test_every_declared_parameter_reads_back(rigs, kind):
    """The GetParameters service gives a value for every parameter of the schema asked."""
    rig = rigs(kind, fresh=True)
    names = [spec.name for spec in SCHEMAS[kind].specs]
    response = rig.call(rig.peer.get_client, GetParameters.Request(names=names))
    assert response is not None, 'GetParameters not answered'
    if len(response.values) != len(names):
        unread = [name for name in names if rig.get(name) == UNINITIALIZED]
        pytest.fail(f'{len(names)} names asked, {len(response.values)} values given; no '
                    f'value for {unread}')


@pytest.mark.parametrize('kind', ['lqr', 'plant'])
def test_each_node_declares_its_own_sections_only(rigs, kind):
    """The controller has no plant.* parameter and the plant no controller.* (issue 9)."""
    rig = rigs(kind)
    declared = set(rig.node.get_parameters_by_prefix(''))
    assert declared - {'use_sim_time', 'start_type_description_service'} == set(
        SCHEMAS[kind].by_name)


def test_read_only_and_unknown_parameters_are_refused(rigs):
    """The layout and the other read-only parameters, and unknown names, are refused."""
    rig = rigs('lqr')
    problems = []
    for name in READ_ONLY + ['controller.lqr.q_integra', 'robot.mas']:
        value = 1.0 if name not in SPECS_BY_NAME else {
            'double': 3.0, 'double_array': [1.0, 2.0], 'string': 'x', 'bool': True,
            'integer': 3}[SPECS_BY_NAME[name].kind]
        before = rig.get(name) if name in SPECS_BY_NAME else None
        result = rig.set(name, value)
        if result is None or result.successful or not result.reason:
            problems.append(f'{name}: {result}')
        elif before is not None and rig.get(name) != before:
            problems.append(f'{name}: refused, yet it reads back {rig.get(name)}')
    assert not rig.check_working()
    assert not problems, '\n'.join(problems)


def test_extreme_value_of_the_other_mode_then_the_switch(rigs):
    """A SISO value the LQR does not use (damping 1e308), then a switch to siso: no death."""
    rig = rigs('lqr')
    problems = []
    try:
        for name, value in (('controller.siso.damping', 1e308), ('controller.mode', 'siso')):
            result = rig.set(name, value)
            if result is None:
                problems.append(f'{name} = {value!r}: not answered')
                break
            if not result.successful and not result.reason:
                problems.append(f'{name} = {value!r}: refused without a reason')
            working = rig.check_working()
            if working:
                problems.append(f'{name} = {value!r} ({result.successful}): {working}')
        mode = rig.core.params.controller
        if mode.mode == 'siso' and mode.siso.damping == 1e308:
            problems.append('siso runs with damping 1e308; its design should fail')
    except NodeDied as died:
        problems.append(f'the node died: {died}')
    finally:
        if rig.dead is None:
            rig.set('controller.mode', 'lqr')
            rig.set('controller.siso.damping', 1.0)
    assert not problems, '\n'.join(problems)


@pytest.mark.parametrize('kp,expectation', [([HAND_KP], ACCEPT), ([1e308], EITHER),
                                            ([HUGE] * N, EITHER)])
def test_hand_set_gains_atomically(rigs, kp, expectation):
    """Hand-set kp and ki, set together through SetParametersAtomically, in siso mode."""
    rig = rigs('siso')
    try:
        result = rig.set_atomically({'controller.siso.kp': kp,
                                     'controller.siso.ki': [HAND_KI]})
        assert result is not None, 'not answered'
        assert result.successful or result.reason, 'refused without a reason'
        if expectation == ACCEPT:
            assert result.successful, result.reason
        working = rig.check_working()
        assert not working, f'kp = {kp} ({result.successful}): {working}'
    except NodeDied as died:
        pytest.fail(f'kp = {kp}: the node died: {died}')
    finally:
        if rig.dead is None:
            rig.set_atomically({'controller.siso.kp': [], 'controller.siso.ki': []})


def pool_values(name):
    """Return the strategy of fuzz values for ``name``: its cases and random numbers."""
    cases = [value for value, _ in cases_for(name)]
    extra = st.floats() if SPECS_BY_NAME[name].kind == 'double' else st.nothing()
    return st.one_of(st.sampled_from(cases), extra)


@st.composite
def parameter_sequences(draw):
    """Draw 1-4 (name, value) sets of writable parameters."""
    names = draw(st.lists(st.sampled_from(CONTROLLER_WRITABLE), min_size=1, max_size=4))
    return [(name, draw(pool_values(name))) for name in names]


@settings(max_examples=12, deadline=None, derandomize=True, database=None,
          phases=[Phase.explicit, Phase.generate],
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(sets=parameter_sequences())
def test_random_sequences_of_sets(rigs, sets):
    """
    Sequences of sets (without restoring in between) keep every property, on the LQR rig.

    No shrinking (each example costs a node's work): the failing sequence is shown as drawn.
    """
    rig = rigs('lqr')
    originals = {}
    problems = []
    try:
        for name, value in sets:
            originals.setdefault(name, rig.get(name))
            before = rig.get(name)
            result = rig.set(name, value)
            if result is None:
                problems.append(f'{name} = {value!r}: not answered')
                rig.dead = 'timeout'
                break
            if not result.successful and (not result.reason or rig.get(name) != before):
                problems.append(f'{name} = {value!r}: refused badly ({result.reason!r})')
            working = rig.check_working()
            if working:
                problems.append(f'{name} = {value!r}: {working}')
    except NodeDied as died:
        problems.append(f'the node died: {died}')
    if rig.dead is None:
        # Back to the file's values, at once (kp and ki must change together).
        request = {name: [] if value == UNINITIALIZED else
                   ParameterValue(type=value[0], **_field(value))
                   for name, value in originals.items()}
        restored = rig.set_atomically(request)
        if restored is None or not restored.successful:
            rig.dead = 'restore'
    assert not problems, '\n'.join(problems)


def test_the_rules_make_the_expectations():
    """Every writable parameter has cases, and a valid retune among them (sanity)."""
    for name in WRITABLE:
        expectations = {expectation for _, expectation in cases_for(name)}
        assert ACCEPT in expectations and REFUSE in expectations, name
