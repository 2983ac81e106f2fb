"""
Fixed-point scaling of a :class:`~ssl_omni_control.control.firmware.law.FirmwareLaw`.

Representation. A signal x of full scale X [SI] and F fraction bits is the integer
``x_raw = round(x 2^F / X)``, held in a word of F + 1 bits and saturated to
``±(2^F - 1)``. ``q31`` has F = 31 (``int32_t``), ``q15`` F = 15 (``int16_t``). Whatever the
format, the integrators are ``int32_t`` with 31 fraction bits (see
:data:`INTEGRATOR_BITS`). A table y = A x stores ``q = round(c 2^r)`` in words of the format,
c the gain in raw units, ``c = A (X_x / 2^F_x) / (X_y / 2^F_y)``, and computes
``y_raw = (sum_k q_k x_k + 2^(r-1)) >> r`` in a 64-bit accumulator (round to nearest).

Scales, each derived from the design (``X_`` full scales, SI; n wheels, m integrators):

=================  ======================================================================
signal             full scale
=================  ======================================================================
wheel speed        X_w = the no-load speed the supply allows (references are limited to
                   ``voltage_margin`` of it; a faster measurement saturates)
its rate           X_a = 2 max_i (a |M_i,xy| + alpha |M_i3|) / r, the most the reference
                   shaper can give (:meth:`FirmwareLaw.wheel_rate_bound`)
current            X_j = I_max 2^F / (2^F - 1): the limit I_max is the largest word
speed error e      X_e = 2^p_e X_w, the least power of two with X_e >= |Uᵀ|_inf 2 X_w (or
                   2 X_w when the integrators are the wheels' own: e = d / 2)
deviation u        X_u = 2^p_u X_j >= I_max + max |j_ff| (u = j - j_ff, |j| <= I_max)
integrators        X_z = 2^p_z T X_e >= z_max, so that a <- a + T e is a shift
=================  ======================================================================

z_max. An integrating step has |j|_inf <= I_max, and j = j_ff + K_p e + K_i a - K_d h
exactly in the integers (up to the shifts' rounding), so
``|a|_inf <= |K_i⁺|_inf (I_max + |K_p|_inf X_e + |K_d|_inf X_u + max|j_ff| + rounding)``
with the tables as stored (K_i has full column rank, else no bound exists and the design is
refused); the step then adds at most T X_e, and a non-integrating step adds nothing, so by
induction every integrator stays within z_max. Neither a nor u can saturate.

Each table's shift r is the largest with ``max |q| <= 2^F - 1`` and ``sum_k |q_k| x_max``
``<= 2^62`` (the accumulator cannot overflow for any input); a table with r < 0 would have
a gain of one input step moving the output by its whole range, and is refused
(:class:`FixedPointError`), as is a law whose largest pre-limit current does not fit the
accumulator's 2^62.

The current limit: with L = max_i |j_i| > I_max (raw), ``k = round(I_max_raw 2^G / L)``,
G = 62 - F, and ``j_i <- (j_i k + 2^(G-1)) >> G``: |j_i k| <= I_max_raw 2^G < 2^62.
"""

from dataclasses import dataclass, field
import math
from typing import Dict, Mapping, Optional, Tuple

import numpy as np

from ssl_omni_control.control.firmware.law import FirmwareLaw

#: Fraction bits of the integrators in every fixed-point format (int32_t). A 16-bit
#: integrator would have a dead band: an error below X_z 2^-16 / T per wheel (0.7 rad/s for
#: the report's robot) would never move it.
INTEGRATOR_BITS = 31
#: No partial sum of the 64-bit accumulator may exceed this in magnitude.
ACCUMULATOR_LIMIT = 2 ** 62
#: Largest shift of a table (the accumulator is 64 bits).
MAX_SHIFT = 62


class FixedPointError(ValueError):
    """A design that does not fit a fixed-point format: names the table and the range."""


@dataclass(frozen=True)
class NumericFormat:
    """One number format of the generated code."""

    name: str
    fraction_bits: Optional[int]
    c_type: str
    word_bytes: int

    @property
    def fixed(self) -> bool:
        """Return True for the integer formats."""
        return self.fraction_bits is not None

    @property
    def word_limit(self) -> int:
        """Return the largest word, 2^F - 1 (words saturate to +-this)."""
        return 2 ** self.fraction_bits - 1


FORMATS: Dict[str, NumericFormat] = {
    'float32': NumericFormat('float32', None, 'float', 4),
    'q31': NumericFormat('q31', 31, 'int32_t', 4),
    'q15': NumericFormat('q15', 15, 'int16_t', 2),
}
NUMERICS = tuple(FORMATS)


@dataclass(frozen=True)
class Signal:
    """A fixed-point signal: full scale [SI] (per component where it differs) and bits."""

    name: str
    unit: str
    full_scale: np.ndarray
    fraction_bits: int

    @property
    def lsb(self) -> np.ndarray:
        """Return the value of one raw step [SI], per component."""
        return self.full_scale / 2.0 ** self.fraction_bits


@dataclass(frozen=True)
class FixedTable:
    """
    One stored table of y = A x.

    ``value`` is A [SI, ``unit``], ``words`` the stored integers q and ``shift`` r, with
    ``q 2^-r`` the gain in raw units (output steps per input step).
    """

    name: str
    unit: str
    value: np.ndarray
    words: np.ndarray
    shift: int
    input_signal: Signal
    output_signal: Signal
    input_max: np.ndarray = field(repr=False)

    @property
    def stored_value(self) -> np.ndarray:
        """Return the gain the words represent [SI]."""
        return self.words * 2.0 ** -self.shift * self._ratio()

    @property
    def step(self) -> float:
        """Return the largest rounding error of one stored gain [SI] (half a step, per column)."""
        return float(np.max(0.5 * 2.0 ** -self.shift * self._ratio()))

    def _ratio(self) -> np.ndarray:
        return self.output_signal.lsb / self.input_signal.lsb

    def partial_bound(self) -> np.ndarray:
        """Return the largest |sum_k q_k x_k| >> r per row, in output steps."""
        return np.abs(self.words) @ self.input_max * 2.0 ** -self.shift


def quantise_table(name: str, unit: str, value, input_signal: Signal, output_signal: Signal,
                   numeric: NumericFormat, input_max=None) -> FixedTable:
    """
    Return ``value`` (shape (rows, cols), SI) stored in ``numeric`` between two signals.

    ``input_max`` is the largest |x_raw| per column (default the word limit of the input).

    Raises
    ------
    FixedPointError
        If no shift r >= 0 fits: a gain that overflows the format.

    """
    value = np.atleast_2d(np.asarray(value, dtype=float))
    columns = value.shape[1]
    if input_max is None:
        input_max = np.full(columns, 2.0 ** input_signal.fraction_bits - 1.0)
    input_max = np.broadcast_to(np.asarray(input_max, dtype=float), (columns,)).copy()
    ratio = input_signal.lsb / output_signal.lsb
    gain = value * np.broadcast_to(ratio, (columns,))
    largest = float(np.max(np.abs(gain))) if gain.size else 0.0
    if largest == 0.0:
        return FixedTable(name, unit, value, np.zeros(value.shape, dtype=np.int64), 0,
                          input_signal, output_signal, input_max)
    limit = numeric.word_limit
    word_shift = math.floor(math.log2(limit / largest))
    row_sum = float(np.max(np.abs(gain) @ input_max))
    accumulator_shift = math.floor(math.log2(ACCUMULATOR_LIMIT / row_sum))
    shift = min(word_shift, accumulator_shift, MAX_SHIFT)
    if shift >= 0 and np.max(np.abs(np.round(gain * 2.0 ** shift))) > limit:
        # log2 rounded up at a power of two: one bit less.
        shift -= 1
        word_shift = min(word_shift, shift)
    if shift < 0:
        # What the format holds, in the table's own units.
        in_si = float(np.max(input_signal.full_scale))
        out_si = float(np.max(output_signal.full_scale))
        if word_shift < 0:
            holds = limit / float(np.max(np.broadcast_to(ratio, (columns,))))
            rule = f'|gain| up to {holds:.4g} {unit}'
        else:
            holds = float(np.max(np.abs(value))) * ACCUMULATOR_LIMIT / row_sum
            rule = f'|gain| up to {holds:.4g} {unit} in this table (64-bit accumulator)'
        raise FixedPointError(
            f'{numeric.name}: table {name} does not fit: its largest gain '
            f"{float(np.max(np.abs(value))):.4g} {unit} exceeds the format's {rule} at "
            f'these scales ({input_signal.name} to {in_si:.4g} {input_signal.unit}, '
            f'{output_signal.name} to {out_si:.4g} {output_signal.unit})')
    words = np.round(gain * 2.0 ** shift).astype(np.int64)
    return FixedTable(name, unit, value, words, shift, input_signal, output_signal, input_max)


def _power_of_two_above(ratio: float) -> int:
    """Return the least p >= 0 with 2^p >= ratio."""
    return max(0, math.ceil(math.log2(ratio))) if ratio > 0.0 else 0


def _inf_norm(matrix: np.ndarray) -> float:
    return float(np.max(np.abs(matrix).sum(axis=1))) if matrix.size else 0.0


@dataclass(frozen=True)
class FixedPointScaling:
    """
    Every signal scale and stored table of one law in one fixed-point format.

    Signals: ``speed``, ``acceleration``, ``error``, ``integrator``, ``deviation``,
    ``current``, ``twist``, ``twist_rate``. Tables: ``U^T`` (None when the integrators are
    the wheels'), ``B_eq/k_j``, ``H_j/k_j`` (None without feedforward), ``K_p``, ``K_i``,
    ``K_delay`` (None without delay states), ``M/r`` and ``M/r rate`` (twist to wheels).
    """

    numeric: NumericFormat
    signals: Dict[str, Signal]
    tables: Dict[str, Optional[FixedTable]]
    error_exponent: int
    deviation_exponent: int
    integrator_exponent: int
    integrator_bound: float
    feedforward_bound: float
    law_bound: float

    @property
    def fraction_bits(self) -> int:
        """Return F."""
        return self.numeric.fraction_bits

    @property
    def limit_shift(self) -> int:
        """Return G = 62 - F, the fraction bits of the limiter's factor."""
        return limiter_shift(self.numeric)

    @property
    def integrator_increment_exponent(self) -> int:
        """Return s of a_raw += e_raw 2^s (a shift right with rounding when s < 0)."""
        return INTEGRATOR_BITS - self.fraction_bits - self.integrator_exponent


def limiter_shift(numeric: NumericFormat) -> int:
    """Return G = 62 - F: |j_i k| <= I_max,raw 2^G < 2^62 for the limiter's factor k."""
    return 62 - numeric.fraction_bits


def _signal(name: str, unit: str, full_scale, bits: int) -> Signal:
    scale = np.atleast_1d(np.asarray(full_scale, dtype=float))
    scale.setflags(write=False)
    return Signal(name, unit, scale, bits)


def scale_law(law: FirmwareLaw, numeric_name: str) -> FixedPointScaling:
    """
    Return the scales and stored tables of ``law`` in ``numeric_name`` (``'q31'``, ``'q15'``).

    Raises
    ------
    FixedPointError
        If a table does not fit, K_i has no bound on the integrators (not of full column
        rank), or the largest pre-limit current overflows the accumulator.

    """
    numeric = FORMATS[numeric_name]
    if not numeric.fixed:
        raise ValueError(f'{numeric_name} is not a fixed-point format')
    bits = numeric.fraction_bits
    word = float(numeric.word_limit)
    speed = _signal('wheel speed', 'rad/s', law.top_speed, bits)
    acceleration = _signal('wheel acceleration', 'rad/s^2', law.wheel_rate_bound(), bits)
    current = _signal('current', 'A', law.max_current * 2.0 ** bits / word, bits)
    difference_max = 2.0 * word                       # |omega_ref - omega| in speed steps
    if law.reduced:
        needed = _inf_norm(law.error_basis) * difference_max / 2.0 ** bits
    else:
        needed = difference_max / 2.0 ** bits
    error_exponent = _power_of_two_above(needed)
    error = _signal('speed error', 'rad/s', law.top_speed * 2.0 ** error_exponent, bits)
    tables: Dict[str, Optional[FixedTable]] = {}
    tables['U^T'] = (quantise_table('U^T', '1', law.error_basis, speed, error, numeric,
                                    input_max=difference_max) if law.reduced else None)
    if law.feedforward:
        tables['B_eq/k_j'] = quantise_table('B_eq/k_j', 'A*s/rad', [[law.speed_feedforward]],
                                            speed, current, numeric)
        tables['H_j/k_j'] = quantise_table('H_j/k_j', 'A*s^2/rad',
                                           law.acceleration_feedforward, acceleration,
                                           current, numeric)
    else:
        tables['B_eq/k_j'] = tables['H_j/k_j'] = None
    # Named as stored: K_p U and K_i U when the integrators live in range(M).
    suffix = ' U' if law.reduced else ''
    tables['K_p'] = quantise_table('K_p' + suffix, 'A*s/rad', law.proportional, error, current,
                                   numeric)
    half = 0.5 * float(current.lsb[0])
    feedforward_bound = 0.0
    if law.feedforward:
        feedforward_bound = float(np.max(
            abs(tables['B_eq/k_j'].stored_value[0, 0]) * law.top_speed
            + np.abs(tables['H_j/k_j'].stored_value).sum(axis=1)
            * float(acceleration.full_scale[0]))) + 2.0 * half
    # u_raw = j_raw - j_ff,raw exactly, then rounded by 2^p_u: the least p_u that fits.
    deviation_raw = word + feedforward_bound / float(current.lsb[0])
    deviation_exponent = 0
    while deviation_raw / 2.0 ** deviation_exponent + 0.5 > word:
        deviation_exponent += 1
    deviation = _signal('deviation u = j - j_ff', 'A',
                        float(current.full_scale[0]) * 2.0 ** deviation_exponent, bits)
    tables['K_delay'] = (quantise_table('K_delay', '1', law.delay, deviation, current, numeric)
                         if law.delay_steps else None)
    integral, integrator, exponent, bound = _integrator_table(
        law, numeric, error, current, deviation, tables, feedforward_bound)
    tables['K_i'] = integral
    linear, angular = law.twist_rate_bounds()
    twist = _signal('reference twist', 'm/s, m/s, rad/s',
                    [law.max_linear_velocity, law.max_linear_velocity,
                     law.max_angular_velocity], bits)
    twist_rate = _signal('reference twist rate', 'm/s^2, m/s^2, rad/s^2',
                         [linear, linear, angular], bits)
    tables['M/r'] = quantise_table('M/r', '1/m, 1/m, 1', law.wheel_map, twist, speed, numeric)
    tables['M/r rate'] = quantise_table('M/r rate', '1/m, 1/m, 1', law.wheel_map, twist_rate,
                                        acceleration, numeric)
    law_bound = _check_law(tables, current, numeric)
    signals = {'speed': speed, 'acceleration': acceleration, 'error': error,
               'integrator': integrator, 'deviation': deviation, 'current': current,
               'twist': twist, 'twist_rate': twist_rate}
    return FixedPointScaling(numeric, signals, tables, error_exponent, deviation_exponent,
                             exponent, bound, feedforward_bound, law_bound)


def _integrator_table(law: FirmwareLaw, numeric: NumericFormat, error: Signal,
                      current: Signal, deviation: Signal, tables, feedforward_bound: float):
    """Return (K_i table, integrator signal, p_z, z_max): the least X_z = 2^p_z T X_e."""
    if np.linalg.matrix_rank(law.integral) < law.integrator_count:
        raise FixedPointError(
            f'{numeric.name}: table {"K_i U" if law.reduced else "K_i"} does not fit: it is '
            f'singular on the '
            f'{law.integrator_count} integrators (rank {np.linalg.matrix_rank(law.integral)}), '
            'so nothing bounds them; a fixed-point integrator needs a bound')
    step = law.period * float(error.full_scale[0])      # the largest T |e| of one step
    half = 0.5 * float(current.lsb[0])
    others = law.max_current + feedforward_bound + 4.0 * half
    others += _inf_norm(tables['K_p'].stored_value) * float(error.full_scale[0])
    if tables['K_delay'] is not None:
        others += _inf_norm(tables['K_delay'].stored_value) * float(deviation.full_scale[0])
    exponent = 0
    while True:
        integrator = _signal('integrator', 'rad', step * 2.0 ** exponent, INTEGRATOR_BITS)
        table = quantise_table('K_i U' if law.reduced else 'K_i', 'A/rad', law.integral,
                               integrator, current, numeric)
        inverse = np.linalg.pinv(table.stored_value)
        bound = _inf_norm(inverse) * others + step + float(integrator.lsb[0])
        if bound <= float(integrator.full_scale[0]) * (1.0 - 2.0 ** -INTEGRATOR_BITS):
            return table, integrator, exponent, bound
        exponent = max(exponent + 1, _power_of_two_above(bound / step))


def _check_law(tables, current: Signal, numeric: NumericFormat) -> float:
    """Return the largest pre-limit current [A] for inputs within their scales; check it fits."""
    total = None
    for name in ('B_eq/k_j', 'H_j/k_j', 'K_p', 'K_i', 'K_delay'):
        table = tables[name]
        if table is None:
            continue
        partial = table.partial_bound()
        if name == 'B_eq/k_j':
            partial = np.full(tables['K_p'].words.shape[0], partial[0])
        total = partial + 1.0 if total is None else total + partial + 1.0
    largest = float(np.max(total))
    if largest > ACCUMULATOR_LIMIT:
        lsb = float(current.lsb[0])
        raise FixedPointError(
            f'{numeric.name}: the law does not fit: for inputs within their scales it could '
            f'command {largest * lsb:.4g} A before the limit, beyond the '
            f'{ACCUMULATOR_LIMIT * lsb:.4g} A the 64-bit accumulator holds')
    return largest * float(current.lsb[0])


@dataclass(frozen=True)
class QuantisationBound:
    """
    How far one fixed-point step can be from the float64 law, from the same state [A].

    ``unsaturated``: |j_C - j_P|_inf when the limit does not act; ``saturated`` when it acts
    (the limiter x -> I_max x / |x|_inf is 2-Lipschitz in the inf-norm, plus the rounding of
    its factor); ``integrator`` [rad] and ``deviation`` [A]: the error of the state the step
    leaves, per component; ``terms``: each table's share of ``unsaturated``.
    """

    unsaturated: float
    saturated: float
    integrator: float
    deviation: float
    error: float
    terms: Tuple[Tuple[str, float], ...]


#: The signals whose largest magnitude a bound may be given (:func:`quantisation_bound`).
PEAK_SIGNALS = ('speed', 'acceleration', 'difference', 'error', 'integrator', 'deviation')


def full_scale_peaks(law: FirmwareLaw, scaling: FixedPointScaling) -> Dict[str, float]:
    """Return the largest magnitude each signal of :data:`PEAK_SIGNALS` can have [SI]."""
    signals = scaling.signals
    return {'speed': law.top_speed,
            'acceleration': float(signals['acceleration'].full_scale[0]),
            'difference': 2.0 * law.top_speed,
            'error': float(signals['error'].full_scale[0]),
            'integrator': scaling.integrator_bound,
            'deviation': float(signals['deviation'].full_scale[0])}


def quantisation_bound(law: FirmwareLaw, scaling: FixedPointScaling,
                       peaks: Optional[Mapping[str, float]] = None) -> QuantisationBound:
    """
    Return the bound of one step from the same state, derived from the scaling.

    The inputs are rounded to the nearest step (half a step of error each), the state is
    the float64 state rounded (half a step), and each table y = A x adds
    ``|A|_inf dx + dA sum_k |x_k| + 1/2 step of y``: the error of its input through the
    exact gain, the rounding of the stored gains (dA, half a step) on the inputs, and the
    rounding of the shift. ``peaks`` bounds |x_k| per signal (:data:`PEAK_SIGNALS`, SI;
    e.g. the largest values of a run), by default :func:`full_scale_peaks`: any input.
    """
    signals, tables = scaling.signals, scaling.tables
    peak = full_scale_peaks(law, scaling)
    peak.update(peaks or {})
    half_speed = 0.5 * float(signals['speed'].lsb[0])
    half_current = 0.5 * float(signals['current'].lsb[0])
    difference = 2.0 * half_speed
    error_table = tables['U^T']
    if error_table is not None:
        error_error = (_inf_norm(law.error_basis) * difference
                       + error_table.step * law.wheel_count * (peak['difference'] + difference)
                       + 0.5 * float(signals['error'].lsb[0]))
    else:
        error_error = difference + 0.5 * float(signals['error'].lsb[0])
    inputs = {
        'B_eq/k_j': (half_speed, peak['speed'] + half_speed),
        'H_j/k_j': (0.5 * float(signals['acceleration'].lsb[0]), peak['acceleration']),
        'K_p': (error_error, peak['error'] + error_error),
        'K_i': (0.5 * float(signals['integrator'].lsb[0]), peak['integrator']),
        'K_delay': (0.5 * float(signals['deviation'].lsb[0]), peak['deviation']),
    }
    terms = []
    feedforward = 0.0
    for name, (input_error, largest) in inputs.items():
        table = tables[name]
        if table is None:
            continue
        columns = table.value.shape[1]
        term = (_inf_norm(table.value) * input_error
                + table.step * columns * (largest + input_error) + half_current)
        terms.append((name, term))
        if name in ('B_eq/k_j', 'H_j/k_j'):
            feedforward += term
    unsaturated = sum(term for _, term in terms)
    factor_error = scaling.law_bound * 2.0 ** -(scaling.limit_shift + 1)
    saturated = 2.0 * unsaturated + factor_error + half_current
    integrator_lsb = float(signals['integrator'].lsb[0])
    increment_rounding = 0.5 * integrator_lsb if scaling.integrator_increment_exponent < 0 \
        else 0.0
    integrator = 0.5 * integrator_lsb + law.period * error_error + increment_rounding
    deviation = saturated + feedforward + 0.5 * float(signals['deviation'].lsb[0])
    return QuantisationBound(unsaturated, saturated, integrator, deviation, error_error,
                             tuple(terms))
