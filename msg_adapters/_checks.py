"""
Checks shared by the adapters; internal to :mod:`msg_adapters`.

Every helper takes the message type and field it is checking (``where`` and ``field``) and
formats them into a :class:`~msg_adapters.errors.MessageError` only when a check fails, so the
happy path costs no string formatting.
"""

import array
from math import isfinite
from numbers import Real
from typing import List, Optional, Sequence

from msg_adapters.errors import MessageError
import numpy as np

#: numpy dtype kinds accepted as numbers: signed and unsigned integers, floats (not bool).
_NUMBER_KINDS = 'iuf'


def label(where: str, field: str = '') -> str:
    """Return ``'where.field'``, or ``where`` alone when ``field`` is empty."""
    return f'{where}.{field}' if field else where


def type_name(cls: type) -> str:
    """Return the ROS name of a message class, e.g. ``'geometry_msgs/msg/Twist'``."""
    return f"{cls.__module__.split('.')[0]}/msg/{cls.__name__}"


def expect_message(msg: object, cls: type, where: str) -> None:
    """Raise unless ``msg`` is an instance of the message class ``cls``."""
    if not isinstance(msg, cls):
        raise MessageError(where, f'expected a {type_name(cls)}, got {type(msg).__name__}')


def real(value: object, where: str, field: str = '') -> float:
    """Return a finite real number (not a bool) as a Python float."""
    if type(value) is not float:
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, Real):
            raise MessageError(label(where, field),
                               f'expected a real number, got {type(value).__name__}')
        try:
            value = float(value)
        except OverflowError:  # an int beyond the doubles
            raise MessageError(label(where, field), f'not finite ({value!r:.40})') from None
    if not isfinite(value):
        raise MessageError(label(where, field), f'not finite ({value!r})')
    return value


def text(value: object, where: str) -> str:
    """Return a non-empty string, such as a frame id."""
    if not isinstance(value, str) or not value:
        raise MessageError(where, f'expected a non-empty string, got {value!r}')
    return value


def integer(value: object, where: str, minimum: int = 0) -> int:
    """Return ``value`` as an int, checking it is an integer, not a bool, and >= ``minimum``."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise MessageError(where, f'expected an integer, got {type(value).__name__}')
    if value < minimum:
        raise MessageError(where, f'expected an integer >= {minimum}, got {value}')
    return int(value)


def vector(values: object, length: Optional[int], where: str,
           fields: Optional[Sequence[str]] = None) -> List[float]:
    """
    Check a 1-D array of finite numbers and return its values as Python floats.

    Parameters
    ----------
    values : array_like, shape (length,)
        Integers or floats; bools, strings and objects are refused.
    length : int or None
        The required length, or None for any.
    where : str
        The message type (and field) the values go to, e.g. ``'Float64MultiArray.data'``.
    fields : sequence of str, optional
        One field name per value, e.g. ``('linear.x', 'linear.y', 'angular.z')``: a
        non-finite value is then reported as ``where.field`` instead of ``where[i]``.

    Returns
    -------
    list of float, length ``length``

    """
    try:
        arr = np.asarray(values)
    except (TypeError, ValueError) as exc:
        raise MessageError(where, f'expected a 1-D array of numbers ({exc})') from None
    if arr.ndim != 1:
        raise MessageError(where, f'expected a 1-D array, got shape {arr.shape}')
    if arr.dtype.kind not in _NUMBER_KINDS:
        raise MessageError(where, f'expected numbers, got an array of dtype {arr.dtype}')
    if length is not None and arr.shape[0] != length:
        raise MessageError(where, f'expected {length} values, got {arr.shape[0]}')
    if arr.dtype == np.float64:
        items = arr.tolist()
    elif arr.dtype.kind == 'f':
        # float16/32 widen exactly; a long double beyond the doubles becomes inf (refused).
        with np.errstate(over='ignore'):
            items = arr.astype(np.float64).tolist()
    else:
        items = [float(v) for v in arr.tolist()]
    if not all(map(isfinite, items)):
        raise_non_finite(items, where, fields)
    return items


def read_sequence(values: object, length: Optional[int], where: str) -> np.ndarray:
    """
    Return a message's float64 sequence field as a new, checked numpy array.

    Parameters
    ----------
    values : array.array or sequence of float
        The field, e.g. ``msg.position``; an ``array.array('d')`` (what rclpy fills in) takes
        the fast path.
    length : int or None
        The required length, or None for any.
    where : str
        The message type and field, e.g. ``'JointState.position'``.

    Returns
    -------
    numpy.ndarray, shape (length,), float64
        A copy: it does not share memory with the message.

    """
    if not (isinstance(values, array.array) and values.typecode == 'd'):
        return np.array(vector(values, length, where), dtype=np.float64)
    if length is not None and len(values) != length:
        raise MessageError(where, f'expected {length} values, got {len(values)}')
    if not all(map(isfinite, values)):
        raise_non_finite(values, where)
    return np.array(values, dtype=np.float64)


def raise_non_finite(items: Sequence[float], where: str,
                     fields: Optional[Sequence[str]] = None) -> None:
    """Raise a :class:`MessageError` naming the first non-finite value of ``items``."""
    for index, value in enumerate(items):
        if not isfinite(value):
            field = label(where, fields[index]) if fields else f'{where}[{index}]'
            raise MessageError(field, f'not finite ({float(value)!r})')


def covariance(values: object, where: str) -> np.ndarray:
    """
    Return a 6x6 covariance as a new, finite, row-major float64 array of shape (36,).

    Parameters
    ----------
    values : array_like, shape (6, 6) or (36,)
        Row-major, in the order (x, y, z, rotation about x, about y, about z).
    where : str
        The message type and field, e.g. ``'Odometry.pose.covariance'``.

    """
    try:
        arr = np.asarray(values)
    except (TypeError, ValueError) as exc:
        raise MessageError(where, f'expected a 6x6 array of numbers ({exc})') from None
    if arr.shape not in ((6, 6), (36,)):
        raise MessageError(where, f'expected shape (6, 6) or (36,), got {arr.shape}')
    if arr.dtype.kind not in _NUMBER_KINDS:
        raise MessageError(where, f'expected numbers, got an array of dtype {arr.dtype}')
    flat = np.array(arr, dtype=np.float64).reshape(36)
    if not np.isfinite(flat).all():
        raise_non_finite(flat.tolist(), where)
    return flat
