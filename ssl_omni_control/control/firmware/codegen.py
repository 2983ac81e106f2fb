"""
C99 code of one control step of :class:`~ssl_omni_control.control.controller.OmniController`.

:func:`generate_firmware` writes a header and a source for a design, in ``float32``, ``q31``
or ``q15`` (:mod:`ssl_omni_control.control.firmware.fixed_point`). The code has no dynamic
memory, no global variable (the caller owns the state struct; the gains are ``const``), no
libm, and loops over ``const`` tables: what a Cortex-M4F runs from a timer interrupt. The
interface, for prefix ``omni_`` and n = ``OMNI_WHEELS``::

    omni_state_t                       the loop's memory, allocated by the caller
    void omni_init(omni_state_t *s)    the generated gains in, state zero
    void omni_init_gains(omni_state_t *s, const omni_gains_t *gains)
    void omni_reset(omni_state_t *s)   state zero (integrators, delay states)
    void omni_step(omni_state_t *s, const omni_value_t wheel_ref[n],
                   const omni_value_t wheel_ref_rate[n], const omni_value_t wheel_speed[n],
                   omni_value_t current[n])
    void omni_wheel_reference(const omni_value_t twist[3], const omni_value_t twist_rate[3],
                              omni_value_t wheel_ref[n], omni_value_t wheel_ref_rate[n])

``omni_value_t`` is ``float``, ``int32_t`` or ``int16_t``; the fixed-point header gives each
signal's full scale as a macro (``OMNI_SPEED_SCALE`` ...: value = raw * SCALE / 2^OMNI_Q).
Every operation written is counted (:mod:`ssl_omni_control.control.firmware.cost`).
"""

from dataclasses import dataclass
import datetime
import os
import re
from typing import List, Optional, Sequence, Tuple

import numpy as np

from ssl_omni_control.control.controller import ControllerSetup
from ssl_omni_control.control.firmware.cost import StepCost, struct_bytes
from ssl_omni_control.control.firmware.fixed_point import (FixedPointScaling, FORMATS,
                                                           INTEGRATOR_BITS, limiter_shift,
                                                           NumericFormat, scale_law)
from ssl_omni_control.control.firmware.law import describe_design, firmware_law, FirmwareLaw
from ssl_omni_control.model.dynamics import OmniModel

#: What a prefix may be: the start of a C identifier.
PREFIX_PATTERN = re.compile(r'^[A-Za-z_][A-Za-z0-9_]{0,23}$')
DEFAULT_PREFIX = 'omni_'


def check_prefix(prefix: str) -> str:
    """Return ``prefix`` if it can start C identifiers, else raise ValueError."""
    if not PREFIX_PATTERN.match(prefix):
        raise ValueError(f'prefix must be a letter or _, then letters, digits or _ (at most 24), '
                         f'got {prefix!r}')
    return prefix


@dataclass(frozen=True)
class GeneratedCode:
    """The header and source of one design, with the cost of a step and the layout."""

    prefix: str
    numeric: NumericFormat
    law: FirmwareLaw
    scaling: Optional[FixedPointScaling]
    header_name: str
    source_name: str
    header: str
    source: str
    cost: StepCost
    reference_cost: StepCost
    #: The members of the state struct, in order: (name, C type, element count).
    state_layout: Tuple[Tuple[str, str, int], ...]
    #: The members of the gains struct, in order: (name, C type, element count).
    gains_layout: Tuple[Tuple[str, str, int], ...]

    def write(self, folder: str) -> Tuple[str, str]:
        """Write both files into ``folder``; return their paths."""
        paths = (os.path.join(folder, self.header_name), os.path.join(folder, self.source_name))
        for path, text in zip(paths, (self.header, self.source)):
            with open(path, 'w', encoding='utf-8') as stream:
                stream.write(text)
        return paths


class _Writer:
    """Lines of C, and the tally of the operations they perform."""

    def __init__(self):
        self.lines: List[str] = []
        self.cost = StepCost()

    def line(self, text: str = '') -> None:
        self.lines.append(text)

    def count(self, category: str, number: int, path: str = 'common') -> None:
        self.cost.add(category, number, path)

    def text(self) -> str:
        return '\n'.join(self.lines)


def _diagonal(matrix: np.ndarray) -> bool:
    return matrix.shape[0] == matrix.shape[1] and not np.any(matrix - np.diag(np.diag(matrix)))


def _float_literal(value: float) -> str:
    text = f'{float(value):.9g}'
    if 'e' not in text and '.' not in text and 'n' not in text:
        text += '.0'
    return text + 'f'


def _c_double(value: float) -> str:
    """Return a C double literal that reads back as ``value`` (17 significant digits)."""
    return repr(float(value))


def _initialiser(values: np.ndarray, literal) -> str:
    values = np.asarray(values)
    if values.ndim == 0:
        return literal(values)
    if values.ndim == 1:
        return '{' + ', '.join(literal(x) for x in values) + '}'
    return '{\n        ' + ',\n        '.join(_initialiser(row, literal) for row in values) \
        + '\n    }'


class _Names:
    """The identifiers of one prefix: ``omni_step``, ``OMNI_WHEELS`` ..."""

    def __init__(self, prefix: str):
        self.p = prefix
        self.u = prefix.upper()

    def __getattr__(self, name: str) -> str:
        if name.isupper():
            return self.u + name
        return self.p + name


def _gains_members(law: FirmwareLaw, numeric: NumericFormat,
                   scaling: Optional[FixedPointScaling]):
    """Return [(name, C type, dims, value, comment)] of the gains struct, in order."""
    value_type = numeric.c_type
    members = []
    shifts = []

    def table(name, matrix, comment, fixed_name=None, diagonal=False):
        matrix = np.asarray(matrix, dtype=float)
        if diagonal:
            matrix = np.diag(matrix)
            comment += ', diagonal'
        if not numeric.fixed:
            members.append((name, value_type, matrix.shape, matrix, comment))
            return
        # Without a scaling (a cost-only layout), zeros of the right shape.
        stored = scaling.tables[fixed_name] if scaling is not None else None
        if stored is None:
            words = np.zeros(matrix.shape, dtype=int)
        else:
            words = np.diag(stored.words) if diagonal else stored.words.reshape(matrix.shape)
        members.append((name, value_type, matrix.shape, words, comment))
        shifts.append((f'{name}_shift', 'uint8_t', (), stored.shift if stored else 0,
                       f'rounding shift of {name}'))

    if law.reduced:
        table('error_basis', law.error_basis, 'U^T: e = U^T (omega_ref - omega) [1]', 'U^T')
    if law.feedforward:
        table('speed_feedforward', law.speed_feedforward,
              'C_j / k_j = B_eq / k_j [A*s/rad] (eq. 21)', 'B_eq/k_j')
        table('acceleration_feedforward', law.acceleration_feedforward,
              'H_j / k_j [A*s^2/rad] (eq. 21)', 'H_j/k_j')
    for name, matrix, comment, fixed_name in (
            ('proportional', law.proportional,
             'K_p U [A*s/rad]' if law.reduced else 'K_p [A*s/rad]', 'K_p'),
            ('integral', law.integral, 'K_i U [A/rad]' if law.reduced else 'K_i [A/rad]',
             'K_i')):
        table(name, matrix, comment, fixed_name, diagonal=_diagonal(matrix))
    if law.delay_steps:
        table('delay', law.delay, 'K_delay on [u_{k-1}; ...; u_{k-d}] [1]', 'K_delay')
    if not numeric.fixed:
        table('wheel_map', law.wheel_map, '(1/r) M [1/m, 1/m, 1] (eq. 6)')
        members.append(('period', 'float', (), np.float64(law.period), 'T [s]'))
        members.append(('max_current', 'float', (), np.float64(law.max_current),
                        'I_max [A]'))
    else:
        table('wheel_map', law.wheel_map, '(1/r) M, twist to wheel speed (eq. 6)', 'M/r')
        table('wheel_map_rate', law.wheel_map, '(1/r) M, twist rate to wheel rate (eq. 6)',
              'M/r rate')
        members.append(('current_limit', value_type, (), np.int64(numeric.word_limit),
                        'I_max, raw'))
        exponents = ((scaling.error_exponent, scaling.deviation_exponent,
                      scaling.integrator_increment_exponent) if scaling is not None
                     else (0, 0, 0))
        if not law.reduced:
            shifts.append(('error_shift', 'uint8_t', (), exponents[0],
                           'e = (omega_ref - omega) >> error_shift'))
        shifts.append(('deviation_shift', 'uint8_t', (), exponents[1],
                       'u = (j - j_ff) >> deviation_shift'))
        shifts.append(('integrator_shift', 'int8_t', (), exponents[2],
                       'a += e * 2^integrator_shift (a rounding shift when < 0)'))
    return members + shifts


def _layout(members) -> Tuple[Tuple[str, str, int], ...]:
    return tuple((name, c_type, int(np.prod(dims)) if dims else 1)
                 for name, c_type, dims, _, _ in members)


def generate_firmware(setup: ControllerSetup, model: OmniModel, *, numeric: str = 'float32',
                      prefix: str = DEFAULT_PREFIX, date: Optional[datetime.date] = None,
                      source: str = '') -> GeneratedCode:
    """
    Return the C code of the law of ``setup``, a design of ``model``.

    Parameters
    ----------
    setup : ControllerSetup
        From :func:`~ssl_omni_control.control.controller.prepare_setup`.
    model : OmniModel
        The model the setup was designed for.
    numeric : str
        ``'float32'``, ``'q31'`` or ``'q15'``.
    prefix : str
        Start of every identifier (``omni_`` gives ``omni_step`` and ``OMNI_WHEELS``).
    date : datetime.date, optional
        The date written in the comment (default: today).
    source : str
        Where the design came from (a config file), for the comment.

    Raises
    ------
    FixedPointError
        If the design does not fit the fixed-point format (a ValueError).
    ValueError
        For an unknown format or prefix.

    """
    if numeric not in FORMATS:
        raise ValueError(f"numeric must be one of {', '.join(FORMATS)}, got {numeric!r}")
    check_prefix(prefix)
    number = FORMATS[numeric]
    law = firmware_law(setup, model)
    scaling = scale_law(law, numeric) if number.fixed else None
    names = _Names(prefix)
    members, state, step, reference = _write(law, number, scaling, names)
    cost = step.cost
    when = (date or datetime.date.today()).isoformat()
    comment = _comment(setup, model, law, number, scaling, cost, reference.cost, when, source,
                       names)
    header = _header(law, number, scaling, members, state, comment, names)
    body = _source(law, number, scaling, members, step.text(), reference.text(), names)
    return GeneratedCode(prefix, number, law, scaling, f'{prefix}controller.h',
                         f'{prefix}controller.c', header, body, cost, reference.cost,
                         tuple((name, c_type, count) for name, c_type, count in state),
                         _layout(members))


def law_cost(law: FirmwareLaw, numeric: str) -> Tuple[StepCost, StepCost]:
    """
    Return the cost of ``law``'s step and of its twist-to-wheels function in ``numeric``.

    The counts of the code :func:`generate_firmware` writes, without scaling the tables:
    the cost of a design that does not fit a fixed-point format is known too.
    """
    _, _, step, reference = _write(law, FORMATS[numeric], None, _Names(DEFAULT_PREFIX))
    return step.cost, reference.cost


def _write(law, numeric, scaling, names):
    """Return the gains and state members and the writers of the step and the reference."""
    members = _gains_members(law, numeric, scaling)
    state = _state_members(law, numeric)
    step = _Writer()
    if numeric.fixed:
        _fixed_step(step, law, numeric, names)
    else:
        _float_step(step, law, names)
    reference = _Writer()
    _reference_function(reference, law, numeric.fixed, names)
    step.cost.state_bytes = struct_bytes([
        (c_type if c_type != 'const_gains_pointer' else 'pointer', count)
        for _, c_type, count in state])
    step.cost.table_bytes = struct_bytes([(c_type, count)
                                          for _, c_type, count in _layout(members)])
    return members, state, step, reference


def _state_members(law: FirmwareLaw, numeric: NumericFormat):
    integrator = 'float' if not numeric.fixed else 'int32_t'
    members = [('gains', 'const_gains_pointer', 1), ('saturated_steps', 'uint32_t', 1),
               ('faults', 'uint32_t', 1), ('integral', integrator, law.integrator_count)]
    if law.delay_steps:
        members.append(('history', numeric.c_type, law.delay_steps * law.wheel_count))
    members.append(('saturated', 'uint8_t', 1))
    return members


def _comment(setup, model, law, numeric, scaling, cost, reference_cost, when, source,
             names) -> List[str]:
    lines = [f'Generated by ssl_omni firmware on {when}'
             + (f' from {source}' if source else '') + '.',
             'The wheel-speed loop of ssl_omni_control.control.controller.OmniController:',
             f'{law.mode}, {law.wheel_count} wheels, {law.delay_steps} delay steps, '
             f'{1.0 / law.period:g} Hz, {numeric.name}.',
             '', 'Design:']
    lines += ['  ' + text for text in describe_design(setup, model)]
    lines += ['', f'Cost of one {names.step} ({names.step} does not call '
                  f'{names.wheel_reference}):',
              f'  {"":28s}{"limit acting":>14s}{"limit not acting":>18s}']
    acting, idle = cost.path_total('limit acting'), cost.path_total('limit not acting')
    for category in acting:
        if category == 'shifts' and not numeric.fixed:
            continue
        lines.append(f'  {category:28s}{acting[category]:>14d}{idle[category]:>18d}')
    lines += [f'  state: {cost.state_bytes} bytes ({names.state_t} on a 32-bit target); '
              f'constant tables: {cost.table_bytes} bytes',
              f'  {names.wheel_reference}: '
              f'{reference_cost.path_total("limit acting")["multiply-accumulates"]} '
              'multiply-accumulates']
    if scaling is not None:
        lines += ['', f'Fixed point: value = raw * SCALE / 2^{scaling.fraction_bits} '
                      f'(integrators: / 2^{INTEGRATOR_BITS}); words saturate to '
                      f'+-(2^{scaling.fraction_bits} - 1).']
    return lines


def _macro_lines(law: FirmwareLaw, numeric: NumericFormat,
                 scaling: Optional[FixedPointScaling], names) -> List[str]:
    lines = [f'#define {names.WHEELS} {law.wheel_count}',
             f'#define {names.INTEGRATORS} {law.integrator_count}'
             + ('  /* the coordinates of range(M): a = U^T z */' if law.reduced else ''),
             f'#define {names.DELAY_STEPS} {law.delay_steps}',
             f'#define {names.RATE_HZ} {_c_double(1.0 / law.period)}',
             f'#define {names.MAX_CURRENT} {_c_double(law.max_current)}  /* A */']
    if scaling is None:
        return lines
    signals = scaling.signals
    twist, rate = signals['twist'].full_scale, signals['twist_rate'].full_scale
    scales = (
        ('SPEED_SCALE', signals['speed'], 'rad/s: wheel_ref, wheel_speed'),
        ('ACCELERATION_SCALE', signals['acceleration'], 'rad/s^2: wheel_ref_rate'),
        ('CURRENT_SCALE', signals['current'], 'A: current (the limit is the largest word)'),
        ('ERROR_SCALE', signals['error'], 'rad/s: the speed error e, inside'),
        ('DEVIATION_SCALE', signals['deviation'], 'A: the delay states u = j - j_ff'),
    )
    lines += [f'#define {names.Q} {scaling.fraction_bits}  /* value = raw * SCALE / 2^Q */']
    for macro, signal, comment in scales:
        lines.append(f'#define {names.u}{macro} {_c_double(signal.full_scale[0])}  '
                     f'/* {comment} */')
    lines += [
        f'#define {names.INTEGRATOR_SCALE} {_c_double(signals["integrator"].full_scale[0])}'
        f'  /* rad: integral[], raw / 2^{INTEGRATOR_BITS} */',
        f'#define {names.TWIST_SCALE_LINEAR} {_c_double(twist[0])}  /* m/s: twist[0], [1] */',
        f'#define {names.TWIST_SCALE_ANGULAR} {_c_double(twist[2])}  /* rad/s: twist[2] */',
        f'#define {names.TWIST_RATE_SCALE_LINEAR} {_c_double(rate[0])}  /* m/s^2 */',
        f'#define {names.TWIST_RATE_SCALE_ANGULAR} {_c_double(rate[2])}  /* rad/s^2 */',
    ]
    return lines


def _c_declaration(name: str, c_type: str, dims: Sequence[int], indent: str = '    ') -> str:
    suffix = ''.join(f'[{d}]' for d in dims)
    return f'{indent}{c_type} {name}{suffix};'


def _header(law, numeric, scaling, members, state, comment, names) -> str:
    value_type = numeric.c_type
    guard = f'{names.u}CONTROLLER_H'
    lines = ['/*'] + [(' * ' + text).rstrip() for text in comment]
    lines += [' */', f'#ifndef {guard}', f'#define {guard}', '', '#include <stdint.h>', '']
    lines += _macro_lines(law, numeric, scaling, names)
    lines += ['', f'typedef {value_type} {names.value_t};', '',
              '/* The gains, from the design (const: they live in flash). */',
              f'typedef struct {names.gains_t} {{']
    for name, c_type, dims, _, text in members:
        lines.append(_c_declaration(name, c_type, dims) + f'  /* {text} */')
    lines += [f'}} {names.gains_t};', '',
              "/* The loop's memory: allocate it (static or on a stack), then init it. */",
              f'typedef struct {names.state_t} {{']
    comments = {
        'gains': 'the tables in use',
        'saturated_steps': 'steps in which the current limit acted',
        'faults': 'steps whose law gave a non-finite current (float only)',
        'integral': ('a = U^T z, the integrators in range(M)' if law.reduced
                     else 'z, one integrator per wheel') + ' [rad]',
        'history': 'u_{k-1} .. u_{k-d}, newest first [A]',
        'saturated': '1 if the limit acted in the last step',
    }
    for name, c_type, count in state:
        c_type = f'const {names.gains_t} *' if c_type == 'const_gains_pointer' else c_type
        dims = () if name in ('gains', 'saturated_steps', 'faults', 'saturated') else (count,)
        declaration = _c_declaration(name, c_type, dims).replace('* ', '*')
        lines.append(declaration + f'  /* {comments[name]} */')
    lines += [f'}} {names.state_t};', '',
              f'extern const {names.gains_t} {names.gains};', '',
              '/* The generated gains in, state zero. */',
              f'void {names.init}({names.state_t} *s);',
              '/* Other tables of the same structure in, state zero. */',
              f'void {names.init_gains}({names.state_t} *s, const {names.gains_t} *gains);',
              '/* State zero (integrators, delay states): after a loss of feedback. */',
              f'void {names.reset}({names.state_t} *s);',
              '/* One control step: call it every 1 / RATE_HZ. */',
              f'void {names.step}({names.state_t} *s, const {names.value_t} '
              f'wheel_ref[{names.WHEELS}],',
              f'    const {names.value_t} wheel_ref_rate[{names.WHEELS}], '
              f'const {names.value_t} wheel_speed[{names.WHEELS}],',
              f'    {names.value_t} current[{names.WHEELS}]);',
              '/* The wheel terms of a body twist [v, v_n, omega] and its rate (eq. 6). */',
              f'void {names.wheel_reference}(const {names.value_t} twist[3], '
              f'const {names.value_t} twist_rate[3],',
              f'    {names.value_t} wheel_ref[{names.WHEELS}], '
              f'{names.value_t} wheel_ref_rate[{names.WHEELS}]);',
              '', f'#endif /* {guard} */', '']
    return '\n'.join(lines)


def _source(law, numeric, scaling, members, step_text, reference_text, names) -> str:
    if scaling is None:
        literal = _float_literal
    else:
        def literal(value):
            return str(int(value))
    lines = [f'/* {names.p}controller.c: generated by ssl_omni firmware; see '
             f'{names.p}controller.h. */', '']
    if scaling is None:
        lines += ['#include <float.h>', '']
    lines += [f'#include "{names.p}controller.h"', '']
    if scaling is not None:
        lines += ['/* A right shift of a negative number must be arithmetic (GCC, Clang, armcc, '
                  'IAR). */',
                  f'typedef char {names.p}arithmetic_shift_check[((-1) >> 1) == -1 ? 1 : -1];',
                  '']
    lines += [f'const {names.gains_t} {names.gains} = {{']
    initialisers = []
    for name, c_type, dims, value, text in members:
        if c_type == 'float':
            initialisers.append(f'    /* {name}: {text} */\n    '
                                + _initialiser(np.asarray(value, dtype=float), _float_literal))
        else:
            initialisers.append(f'    /* {name}: {text} */\n    '
                                + _initialiser(np.asarray(value), literal))
    lines += [',\n'.join(initialisers), '};', '']
    if scaling is not None:
        lines += _fixed_helpers(law, scaling, names)
    lines += [f'void {names.init}({names.state_t} *s)', '{',
              f'    {names.init_gains}(s, &{names.gains});', '}', '',
              f'void {names.init_gains}({names.state_t} *s, const {names.gains_t} *gains)',
              '{', '    s->gains = gains;', '    s->saturated_steps = 0;', '    s->faults = 0;',
              f'    {names.reset}(s);', '}', '',
              f'void {names.reset}({names.state_t} *s)', '{', '    int i;',
              f'    for (i = 0; i < {names.INTEGRATORS}; ++i) {{',
              '        s->integral[i] = 0;', '    }']
    if law.delay_steps:
        lines += [f'    for (i = 0; i < {names.DELAY_STEPS} * {names.WHEELS}; ++i) {{',
                  '        s->history[i] = 0;', '    }']
    lines += ['    s->saturated = 0;', '}', '', step_text, '', reference_text, '']
    return '\n'.join(lines)


def _fixed_helpers(law, scaling, names) -> List[str]:
    value_type = names.value_t
    return [
        '/* x / 2^shift, rounded to nearest (shift >= 0). */',
        f'static int64_t {names.p}round_shift(int64_t x, unsigned shift)', '{',
        '    return shift ? (x + ((int64_t)1 << (shift - 1))) >> shift : x;', '}', '',
        f'/* x saturated to a word, +-(2^{scaling.fraction_bits} - 1). */',
        f'static {value_type} {names.p}saturate(int64_t x)', '{',
        f'    const int64_t limit = {scaling.numeric.word_limit};',
        f'    return ({value_type})(x > limit ? limit : (x < -limit ? -limit : x));', '}', '',
        '/* x saturated to an integrator, +-(2^31 - 1). */',
        f'static int32_t {names.p}saturate_integrator(int64_t x)', '{',
        '    const int64_t limit = 2147483647;',
        '    return (int32_t)(x > limit ? limit : (x < -limit ? -limit : x));', '}', '',
    ]


def _step_signature(names) -> List[str]:
    return [f'void {names.step}({names.state_t} *s, const {names.value_t} '
            f'wheel_ref[{names.WHEELS}],',
            f'    const {names.value_t} wheel_ref_rate[{names.WHEELS}], '
            f'const {names.value_t} wheel_speed[{names.WHEELS}],',
            f'    {names.value_t} current[{names.WHEELS}])', '{']


def _float_step(w: _Writer, law: FirmwareLaw, names) -> None:
    n, m = law.wheel_count, law.integrator_count
    delay = law.delay_steps * n
    diagonal_p, diagonal_i = _diagonal(law.proportional), _diagonal(law.integral)
    for text in _step_signature(names):
        w.line(text)
    w.line(f'    const {names.gains_t} *g = s->gains;')
    w.line(f'    float difference[{names.WHEELS}];')
    if law.reduced:
        w.line(f'    float error[{names.INTEGRATORS}];')
    else:
        w.line('    const float *error = difference;')
    if law.feedforward and delay:
        w.line(f'    float feedforward[{names.WHEELS}];')
    w.line(f'    float total[{names.WHEELS}];')
    w.line('    float largest = 0.0f;')
    w.line('    int i, k;' if _uses_k(law) else '    int i;')
    w.line('')
    if not law.feedforward:
        w.line('    (void)wheel_ref_rate;  /* no feedforward in this design */')
    w.line('    /* The speed error, omega_ref - omega. */')
    w.line(f'    for (i = 0; i < {names.WHEELS}; ++i) {{')
    w.line('        difference[i] = wheel_ref[i] - wheel_speed[i];')
    w.line('    }')
    w.count('additions', n)
    if law.reduced:
        w.line('    /* Its coordinates in range(M): e = U^T (omega_ref - omega). */')
        w.line(f'    for (i = 0; i < {names.INTEGRATORS}; ++i) {{')
        w.line('        float sum = 0.0f;')
        w.line(f'        for (k = 0; k < {names.WHEELS}; ++k) {{')
        w.line('            sum += g->error_basis[i][k] * difference[k];')
        w.line('        }')
        w.line('        error[i] = sum;')
        w.line('    }')
        w.count('multiply-accumulates', m * n)
    w.line('    /* j = j_ff + K_p e + K_i z - K_delay u, and the largest |j_i|. */')
    w.line(f'    for (i = 0; i < {names.WHEELS}; ++i) {{')
    if law.feedforward:
        w.line('        float sum = g->speed_feedforward * wheel_ref[i];')
        w.line('        float magnitude;')
        w.line(f'        for (k = 0; k < {names.WHEELS}; ++k) {{')
        w.line('            sum += g->acceleration_feedforward[i][k] * wheel_ref_rate[k];')
        w.line('        }')
        if delay:
            w.line('        feedforward[i] = sum;')
        w.count('multiply-accumulates', n + n * n)
    else:
        w.line('        float sum = 0.0f;')
        w.line('        float magnitude;')
    _float_product(w, 'proportional', 'error', diagonal_p, names, n, m)
    _float_product(w, 'integral', 's->integral', diagonal_i, names, n, m)
    if delay:
        w.line(f'        for (k = 0; k < {names.DELAY_STEPS} * {names.WHEELS}; ++k) {{')
        w.line('            sum -= g->delay[i][k] * s->history[k];')
        w.line('        }')
        w.count('multiply-accumulates', n * delay)
    w.line('        total[i] = sum;')
    w.line('        magnitude = sum < 0.0f ? -sum : sum;')
    w.line('        if (magnitude > largest) {')
    w.line('            largest = magnitude;')
    w.line('        } else if (magnitude != magnitude) {')
    w.line('            largest = magnitude;  /* NaN: kept, and the step faults below */')
    w.line('        }')
    w.line('    }')
    w.count('comparisons', 3 * n)
    w.line('    if (!(largest <= FLT_MAX)) {')
    w.line('        /* A non-finite current: none goes out, and the loop forgets (as the')
    w.line('           Python controller does). */')
    w.line(f'        for (i = 0; i < {names.WHEELS}; ++i) {{')
    w.line('            current[i] = 0.0f;')
    w.line('        }')
    w.line(f'        {names.reset}(s);')
    w.line('        s->faults++;')
    w.line('        return;')
    w.line('    }')
    w.line('    if (largest > g->max_current) {')
    w.count('comparisons', 2)
    w.line('        /* The limit scales the whole vector (its direction kept); no integration')
    w.line('           while it acts (anti-windup). */')
    w.line('        const float factor = g->max_current / largest;')
    w.count('divisions or square roots', 1, 'limit acting')
    w.line(f'        for (i = 0; i < {names.WHEELS}; ++i) {{')
    w.line('            const float value = total[i] * factor;')
    w.line('            current[i] = value > g->max_current ? g->max_current')
    w.line('                : (value < -g->max_current ? -g->max_current : value);')
    w.line('        }')
    w.count('multiply-accumulates', n, 'limit acting')
    w.count('comparisons', 2 * n, 'limit acting')
    w.line('        s->saturated = 1;')
    w.line('        s->saturated_steps++;')
    w.count('additions', 1, 'limit acting')
    w.line('    } else {')
    w.line(f'        for (i = 0; i < {names.WHEELS}; ++i) {{')
    w.line('            current[i] = total[i];')
    w.line('        }')
    w.line(f'        for (i = 0; i < {names.INTEGRATORS}; ++i) {{')
    w.line('            s->integral[i] += g->period * error[i];')
    w.line('        }')
    w.count('multiply-accumulates', m, 'limit not acting')
    w.line('        s->saturated = 0;')
    w.line('    }')
    if delay:
        w.line('    /* The delay states: shift, the newest is the deviation u = j - j_ff. */')
        w.line(f'    for (k = {names.DELAY_STEPS} * {names.WHEELS} - 1; k >= {names.WHEELS}; '
               '--k) {')
        w.line(f'        s->history[k] = s->history[k - {names.WHEELS}];')
        w.line('    }')
        w.line(f'    for (i = 0; i < {names.WHEELS}; ++i) {{')
        if law.feedforward:
            w.line('        s->history[i] = current[i] - feedforward[i];')
            w.count('additions', n)
        else:
            w.line('        s->history[i] = current[i];')
        w.line('    }')
    w.line('}')


def _uses_k(law: FirmwareLaw) -> bool:
    """Return True if the step has a loop over k (any table other than a diagonal one)."""
    return bool(law.reduced or law.feedforward or law.delay_steps
                or not _diagonal(law.proportional) or not _diagonal(law.integral))


def _float_product(w, table, vector, diagonal, names, n, m) -> None:
    if diagonal:
        w.line(f'        sum += g->{table}[i] * {vector}[i];')
        w.count('multiply-accumulates', n)
        return
    w.line(f'        for (k = 0; k < {names.INTEGRATORS}; ++k) {{')
    w.line(f'            sum += g->{table}[i][k] * {vector}[k];')
    w.line('        }')
    w.count('multiply-accumulates', n * m)


def _fixed_step(w: _Writer, law: FirmwareLaw, numeric: NumericFormat, names) -> None:
    n, m = law.wheel_count, law.integrator_count
    limit_shift = limiter_shift(numeric)
    delay = law.delay_steps * n
    diagonal_p, diagonal_i = _diagonal(law.proportional), _diagonal(law.integral)
    p = names.p
    for text in _step_signature(names):
        w.line(text)
    w.line(f'    const {names.gains_t} *g = s->gains;')
    w.line(f'    int64_t difference[{names.WHEELS}];')
    w.line(f'    {names.value_t} error[{names.INTEGRATORS}];')
    if law.feedforward and delay:
        w.line(f'    int64_t feedforward[{names.WHEELS}];')
    w.line(f'    int64_t total[{names.WHEELS}];')
    w.line('    int64_t largest = 0;')
    w.line('    int i, k;' if _uses_k(law) else '    int i;')
    w.line('')
    if not law.feedforward:
        w.line('    (void)wheel_ref_rate;  /* no feedforward in this design */')
    w.line('    /* The speed error, omega_ref - omega, in steps of SPEED_SCALE / 2^Q. */')
    w.line(f'    for (i = 0; i < {names.WHEELS}; ++i) {{')
    w.line('        difference[i] = (int64_t)wheel_ref[i] - wheel_speed[i];')
    w.line('    }')
    w.count('additions', n)
    if law.reduced:
        w.line('    /* Its coordinates in range(M), e = U^T (omega_ref - omega), at '
               'ERROR_SCALE. */')
        w.line(f'    for (i = 0; i < {names.INTEGRATORS}; ++i) {{')
        w.line('        int64_t sum = 0;')
        w.line(f'        for (k = 0; k < {names.WHEELS}; ++k) {{')
        w.line('            sum += (int64_t)g->error_basis[i][k] * difference[k];')
        w.line('        }')
        w.line(f'        error[i] = {p}saturate({p}round_shift(sum, g->error_basis_shift));')
        w.line('    }')
        w.count('multiply-accumulates', m * n)
        w.count('shifts', m)
        w.count('comparisons', 2 * m)
    else:
        w.line('    /* e at ERROR_SCALE. */')
        w.line(f'    for (i = 0; i < {names.WHEELS}; ++i) {{')
        w.line(f'        error[i] = {p}saturate({p}round_shift(difference[i], g->error_shift));')
        w.line('    }')
        w.count('shifts', n)
        w.count('comparisons', 2 * n)
    w.line('    /* j = j_ff + K_p e + K_i a - K_delay u in steps of CURRENT_SCALE / 2^Q, each')
    w.line("       table's sum in 64 bits, then rounded by its shift; and the largest |j_i|. */")
    w.line(f'    for (i = 0; i < {names.WHEELS}; ++i) {{')
    if law.feedforward or not diagonal_p or not diagonal_i or delay:
        w.line('        int64_t sum;')
    if law.feedforward:
        w.line('        int64_t part;')
    w.line('        int64_t magnitude;')
    if law.feedforward:
        w.line(f'        part = {p}round_shift((int64_t)g->speed_feedforward * wheel_ref[i],')
        w.line('            g->speed_feedforward_shift);')
        w.line('        sum = 0;')
        w.line(f'        for (k = 0; k < {names.WHEELS}; ++k) {{')
        w.line('            sum += (int64_t)g->acceleration_feedforward[i][k] '
               '* wheel_ref_rate[k];')
        w.line('        }')
        if delay:
            w.line(f'        feedforward[i] = part + {p}round_shift(sum, '
                   'g->acceleration_feedforward_shift);')
            w.line('        total[i] = feedforward[i];')
        else:
            w.line(f'        total[i] = part + {p}round_shift(sum, '
                   'g->acceleration_feedforward_shift);')
        w.count('multiply-accumulates', n + n * n)
        w.count('shifts', 2 * n)
        w.count('additions', n)
    else:
        w.line('        total[i] = 0;')
    _fixed_product(w, 'proportional', 'error', diagonal_p, names, n, m, '+')
    _fixed_product(w, 'integral', 's->integral', diagonal_i, names, n, m, '+')
    if delay:
        w.line('        sum = 0;')
        w.line(f'        for (k = 0; k < {names.DELAY_STEPS} * {names.WHEELS}; ++k) {{')
        w.line('            sum += (int64_t)g->delay[i][k] * s->history[k];')
        w.line('        }')
        w.line(f'        total[i] -= {p}round_shift(sum, g->delay_shift);')
        w.count('multiply-accumulates', n * delay)
        w.count('shifts', n)
        w.count('additions', n)
    w.line('        magnitude = total[i] < 0 ? -total[i] : total[i];')
    w.line('        if (magnitude > largest) {')
    w.line('            largest = magnitude;')
    w.line('        }')
    w.line('    }')
    w.count('comparisons', 2 * n)
    w.line('    if (largest > g->current_limit) {')
    w.count('comparisons', 1)
    w.line('        /* The limit scales the whole vector (its direction kept); no integration')
    w.line(f'           while it acts (anti-windup). factor = I_max / largest, '
           f'{limit_shift} fraction bits. */')
    w.line(f'        const int64_t factor = (((int64_t)g->current_limit << '
           f'{limit_shift}) + largest / 2) / largest;')
    w.count('divisions or square roots', 1, 'limit acting')
    w.count('shifts', 2, 'limit acting')
    w.count('additions', 1, 'limit acting')
    w.line(f'        for (i = 0; i < {names.WHEELS}; ++i) {{')
    w.line(f'            current[i] = {p}saturate({p}round_shift(total[i] * factor, '
           f'{limit_shift}));')
    w.line('        }')
    w.count('multiply-accumulates', n, 'limit acting')
    w.count('shifts', n, 'limit acting')
    w.count('comparisons', 2 * n, 'limit acting')
    w.line('        s->saturated = 1;')
    w.line('        s->saturated_steps++;')
    w.count('additions', 1, 'limit acting')
    w.line('    } else {')
    w.line(f'        for (i = 0; i < {names.WHEELS}; ++i) {{')
    w.line(f'            current[i] = ({names.value_t})total[i];')
    w.line('        }')
    w.line('        /* a <- a + T e: T ERROR_SCALE / INTEGRATOR_SCALE is a power of two. */')
    w.line(f'        for (i = 0; i < {names.INTEGRATORS}; ++i) {{')
    w.line('            const int64_t increment = g->integrator_shift >= 0')
    w.line('                ? (int64_t)error[i] * ((int64_t)1 << g->integrator_shift)')
    w.line(f'                : {p}round_shift(error[i], (unsigned)-g->integrator_shift);')
    w.line(f'            s->integral[i] = {p}saturate_integrator((int64_t)s->integral[i] '
           '+ increment);')
    w.line('        }')
    w.count('shifts', m, 'limit not acting')
    w.count('additions', m, 'limit not acting')
    w.count('comparisons', 2 * m, 'limit not acting')
    w.line('        s->saturated = 0;')
    w.line('    }')
    if delay:
        w.line('    /* The delay states: shift, the newest is the deviation u = j - j_ff. */')
        w.line(f'    for (k = {names.DELAY_STEPS} * {names.WHEELS} - 1; k >= {names.WHEELS}; '
               '--k) {')
        w.line(f'        s->history[k] = s->history[k - {names.WHEELS}];')
        w.line('    }')
        w.line(f'    for (i = 0; i < {names.WHEELS}; ++i) {{')
        deviation = 'current[i] - feedforward[i]' if law.feedforward else 'current[i]'
        w.line(f'        s->history[i] = {p}saturate({p}round_shift(')
        w.line(f'            (int64_t){deviation}, g->deviation_shift));')
        w.line('    }')
        if law.feedforward:
            w.count('additions', n)
        w.count('shifts', n)
        w.count('comparisons', 2 * n)
    w.line('}')


def _fixed_product(w, table, vector, diagonal, names, n, m, sign) -> None:
    p = names.p
    if diagonal:
        w.line(f'        total[i] {sign}= {p}round_shift((int64_t)g->{table}[i] * {vector}[i], '
               f'g->{table}_shift);')
        w.count('multiply-accumulates', n)
    else:
        w.line('        sum = 0;')
        w.line(f'        for (k = 0; k < {names.INTEGRATORS}; ++k) {{')
        w.line(f'            sum += (int64_t)g->{table}[i][k] * {vector}[k];')
        w.line('        }')
        w.line(f'        total[i] {sign}= {p}round_shift(sum, g->{table}_shift);')
        w.count('multiply-accumulates', n * m)
    w.count('shifts', n)
    w.count('additions', n)


def _reference_function(w: _Writer, law: FirmwareLaw, fixed: bool, names) -> None:
    n = law.wheel_count
    w.line(f'void {names.wheel_reference}(const {names.value_t} twist[3], '
           f'const {names.value_t} twist_rate[3],')
    w.line(f'    {names.value_t} wheel_ref[{names.WHEELS}], '
           f'{names.value_t} wheel_ref_rate[{names.WHEELS}])')
    w.line('{')
    w.line(f'    const {names.gains_t} *g = &{names.gains};')
    w.line('    int i, k;')
    w.line(f'    for (i = 0; i < {names.WHEELS}; ++i) {{')
    if not fixed:
        w.line('        float speed = 0.0f;')
        w.line('        float rate = 0.0f;')
        w.line('        for (k = 0; k < 3; ++k) {')
        w.line('            speed += g->wheel_map[i][k] * twist[k];')
        w.line('            rate += g->wheel_map[i][k] * twist_rate[k];')
        w.line('        }')
        w.line('        wheel_ref[i] = speed;')
        w.line('        wheel_ref_rate[i] = rate;')
    else:
        p = names.p
        w.line('        int64_t speed = 0;')
        w.line('        int64_t rate = 0;')
        w.line('        for (k = 0; k < 3; ++k) {')
        w.line('            speed += (int64_t)g->wheel_map[i][k] * twist[k];')
        w.line('            rate += (int64_t)g->wheel_map_rate[i][k] * twist_rate[k];')
        w.line('        }')
        w.line(f'        wheel_ref[i] = {p}saturate({p}round_shift(speed, g->wheel_map_shift));')
        w.line(f'        wheel_ref_rate[i] = {p}saturate({p}round_shift(rate, '
               'g->wheel_map_rate_shift));')
        w.count('shifts', 2 * n)
        w.count('comparisons', 4 * n)
    w.count('multiply-accumulates', 6 * n)
    w.line('    }')
    w.line('}')
