"""
Wheel vectors: ``std_msgs/Float64MultiArray`` and ``sensor_msgs/JointState``.

A wheel vector is a numpy array of shape (n,), one value per wheel in wheel order (wheel
speeds in rad/s, currents in A, voltages in V, ...). The wheel joints are named
``wheel_1`` ... ``wheel_n`` (:func:`wheel_joint_names`).
"""

import array
from typing import List, Optional, Sequence, Tuple

from msg_adapters._checks import expect_message, integer, read_sequence, vector
from msg_adapters.errors import MessageError
from msg_adapters.stamps import Stamp, write_stamp
import numpy as np
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

#: The label of the one dimension of a wheel Float64MultiArray.
WHEEL_DIMENSION = 'wheel'


def wheel_joint_names(count: int) -> List[str]:
    """
    Return the joint names of ``count`` wheels: ``['wheel_1', ..., 'wheel_<count>']``.

    Raises
    ------
    MessageError
        If ``count`` is not a positive integer.

    """
    n = integer(count, 'wheel_joint_names.count', minimum=1)
    return [f'wheel_{i}' for i in range(1, n + 1)]


def float64_multi_array_to_array(msg: Float64MultiArray, expected_length: int) -> np.ndarray:
    """
    Return the data of a ``std_msgs/Float64MultiArray`` as a checked wheel vector.

    ``layout.dim`` is not interpreted (publishers often leave it empty), but
    ``layout.data_offset`` must be 0.

    Parameters
    ----------
    msg : std_msgs.msg.Float64MultiArray
        The message to read.
    expected_length : int
        The required number of values, e.g. the number of wheels.

    Returns
    -------
    numpy.ndarray, shape (expected_length,)
        A copy of ``msg.data``.

    Raises
    ------
    MessageError
        If ``msg`` is not a Float64MultiArray, has a data offset, or its data is not
        ``expected_length`` finite numbers.

    """
    expect_message(msg, Float64MultiArray, 'Float64MultiArray')
    length = integer(expected_length, 'Float64MultiArray.data (expected_length)')
    offset = msg.layout.data_offset
    if offset != 0:
        raise MessageError('Float64MultiArray.layout.data_offset', f'expected 0, got {offset!r}')
    return read_sequence(msg.data, length, 'Float64MultiArray.data')


def array_to_float64_multi_array(values: Sequence[float]) -> Float64MultiArray:
    """
    Return the ``std_msgs/Float64MultiArray`` of a wheel vector.

    ``layout.dim`` holds one dimension labelled ``'wheel'``, of size and stride n.

    Parameters
    ----------
    values : array_like, shape (n,)
        Finite numbers.

    Raises
    ------
    MessageError
        If ``values`` is not a finite 1-D array of numbers.

    """
    items = vector(values, None, 'Float64MultiArray.data')
    n = len(items)
    msg = Float64MultiArray()
    msg.layout.dim = [MultiArrayDimension(label=WHEEL_DIMENSION, size=n, stride=n)]
    msg.data = array.array('d', items)
    return msg


def joint_state_to_arrays(
        msg: JointState, expected_names: Sequence[str],
) -> Tuple[np.ndarray, np.ndarray, Optional[np.ndarray]]:
    """
    Return the positions, velocities and efforts of a ``sensor_msgs/JointState``.

    Parameters
    ----------
    msg : sensor_msgs.msg.JointState
        ``name`` must equal ``expected_names``, in the same order; ``position`` and
        ``velocity`` must hold one finite value per name; ``effort`` may be empty.
    expected_names : sequence of str, length n
        E.g. ``wheel_joint_names(4)``.

    Returns
    -------
    positions : numpy.ndarray, shape (n,)
        rad for revolute joints.
    velocities : numpy.ndarray, shape (n,)
        rad/s.
    efforts : numpy.ndarray, shape (n,), or None
        N*m; None when ``effort`` is empty.

    Raises
    ------
    MessageError
        If ``msg`` is not a JointState or breaks one of the rules above.

    """
    expect_message(msg, JointState, 'JointState')
    expected = _names(expected_names, 'JointState.name (expected_names)')
    names = msg.name
    if names != expected:
        names = list(names)
        if names != expected:
            if sorted(names) == sorted(expected):
                raise MessageError('JointState.name',
                                   f'wrong order: expected {expected}, got {names}')
            raise MessageError('JointState.name', f'expected {expected}, got {names}')
    n = len(expected)
    positions = read_sequence(msg.position, n, 'JointState.position')
    velocities = read_sequence(msg.velocity, n, 'JointState.velocity')
    effort = msg.effort
    if len(effort) == 0:
        return positions, velocities, None
    if len(effort) != n:
        raise MessageError('JointState.effort', f'expected 0 or {n} values, got {len(effort)}')
    return positions, velocities, read_sequence(effort, n, 'JointState.effort')


def arrays_to_joint_state(names: Sequence[str], positions: Sequence[float],
                          velocities: Sequence[float], efforts: Optional[Sequence[float]],
                          stamp: Stamp) -> JointState:
    """
    Return the ``sensor_msgs/JointState`` of n joints.

    Parameters
    ----------
    names : sequence of str, length n
        Distinct, non-empty joint names, e.g. ``wheel_joint_names(4)``.
    positions : array_like, shape (n,)
        rad for revolute joints, finite.
    velocities : array_like, shape (n,)
        rad/s, finite.
    efforts : array_like, shape (n,), or None
        N*m, finite; None leaves ``effort`` empty.
    stamp : builtin_interfaces.msg.Time or float
        The time, as a ``Time`` (copied) or seconds.

    Raises
    ------
    MessageError
        If any argument is invalid.

    """
    name_list = _names(names, 'JointState.name')
    n = len(name_list)
    msg = JointState()
    write_stamp(msg.header.stamp, stamp, 'JointState.header.stamp')
    msg.name = name_list
    msg.position = array.array('d', vector(positions, n, 'JointState.position'))
    msg.velocity = array.array('d', vector(velocities, n, 'JointState.velocity'))
    if efforts is not None:
        msg.effort = array.array('d', vector(efforts, n, 'JointState.effort'))
    return msg


def update_joint_state(msg: JointState, positions: Sequence[float],
                       velocities: Sequence[float], efforts: Optional[Sequence[float]],
                       stamp: Stamp) -> JointState:
    """
    Refill a ``JointState`` made by :func:`arrays_to_joint_state` for its names; return it.

    For a publisher at the control rate: the names stay, the stamp and the arrays are checked
    and replaced as :func:`arrays_to_joint_state` does. Nothing changes if a check fails.

    Raises
    ------
    MessageError
        If any argument is invalid.

    """
    expect_message(msg, JointState, 'JointState')
    n = len(msg.name)
    position = array.array('d', vector(positions, n, 'JointState.position'))
    velocity = array.array('d', vector(velocities, n, 'JointState.velocity'))
    effort = (array.array('d', vector(efforts, n, 'JointState.effort'))
              if efforts is not None else array.array('d'))
    write_stamp(msg.header.stamp, stamp, 'JointState.header.stamp')
    msg.position, msg.velocity, msg.effort = position, velocity, effort
    return msg


def _names(names: object, where: str) -> List[str]:
    """Return joint names as a new list after checking they are distinct non-empty strings."""
    if isinstance(names, str) or not isinstance(names, Sequence):
        raise MessageError(where, f'expected a sequence of strings, got {names!r}')
    name_list = list(names)
    for name in name_list:
        if not isinstance(name, str) or not name:
            raise MessageError(where, f'expected non-empty strings, got {name!r}')
    if len(set(name_list)) != len(name_list):
        raise MessageError(where, f'duplicate names in {name_list}')
    return name_list
