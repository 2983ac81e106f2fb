"""
Test helpers of the firmware export: compile the generated C, load it, run it beside Python.

- :func:`compiler` finds ``cc`` (tests skip with the reason when there is none);
- :class:`CompiledFirmware` compiles a :class:`GeneratedCode` with the issue's flags into a
  shared library (with a small shim for whole runs in C), loads it with ctypes and converts
  between SI values and the format's raw words;
- :func:`record_run` runs the Python controller in closed loop (the lockstep runner) and
  records, step by step, what it was given, what it held and what it answered;
- :class:`FirmwareController` is the C step in place of the Python law, for the lockstep
  runner: the Python controller still shapes the reference, the C code computes the currents.
"""

import ctypes
import os
import shutil
import subprocess
from typing import NamedTuple, Optional

import numpy as np
from ssl_omni_control.control.controller import OmniController
from ssl_omni_control.control.firmware import GeneratedCode
from ssl_omni_control.control.firmware.fixed_point import INTEGRATOR_BITS
from ssl_omni_sim.studies.lockstep import run_lockstep

#: The flags of the issue, plus what a shared library needs.
COMPILE_FLAGS = ('-std=c99', '-Wall', '-Wextra', '-Werror', '-pedantic', '-O2', '-fPIC',
                 '-shared')
CTYPES = {'float': ctypes.c_float, 'int32_t': ctypes.c_int32, 'int16_t': ctypes.c_int16,
          'int8_t': ctypes.c_int8, 'uint8_t': ctypes.c_uint8, 'uint32_t': ctypes.c_uint32,
          'const_gains_pointer': ctypes.c_void_p}

_SHIM = """
#include <stddef.h>
#include "{p}controller.h"

size_t {p}shim_state_size(void) {{ return sizeof({p}state_t); }}
size_t {p}shim_gains_size(void) {{ return sizeof({p}gains_t); }}

/* From given states: each step starts from the state of the arrays, records the next. */
void {p}shim_run_from({p}state_t *s, int steps, const {p}value_t *ref,
    const {p}value_t *rate, const {p}value_t *speed, const {z} *integral_before,
    const {p}value_t *history_before, {p}value_t *current, unsigned char *saturated,
    {z} *integral_after, {p}value_t *history_after)
{{
    const int history = {u}DELAY_STEPS * {u}WHEELS;
    int k, i;
    for (k = 0; k < steps; ++k) {{
        const int at = k * {u}WHEELS;
        for (i = 0; i < {u}INTEGRATORS; ++i) {{
            s->integral[i] = integral_before[k * {u}INTEGRATORS + i];
        }}
        {set_history}
        {p}step(s, ref + at, rate + at, speed + at, current + at);
        saturated[k] = s->saturated;
        for (i = 0; i < {u}INTEGRATORS; ++i) {{
            integral_after[k * {u}INTEGRATORS + i] = s->integral[i];
        }}
        {get_history}
    }}
    (void)history;
    (void)history_before;
    (void)history_after;
}}

/* Free running: steps of the controller on recorded inputs, its own state throughout. */
void {p}shim_run({p}state_t *s, int steps, const {p}value_t *ref, const {p}value_t *rate,
    const {p}value_t *speed, {p}value_t *current, unsigned char *saturated)
{{
    int k;
    for (k = 0; k < steps; ++k) {{
        const int at = k * {u}WHEELS;
        {p}step(s, ref + at, rate + at, speed + at, current + at);
        saturated[k] = s->saturated;
    }}
}}
"""


def compiler() -> Optional[str]:
    """Return the path of ``cc``, or None."""
    return shutil.which('cc')


class CompileError(RuntimeError):
    """The generated code did not compile with the issue's flags."""


def compile_library(code: GeneratedCode, folder: str) -> str:
    """Write and compile ``code`` (and the shim) in ``folder``; return the library's path."""
    header, source = code.write(folder)
    shim = os.path.join(folder, f'{code.prefix}shim.c')
    with open(shim, 'w', encoding='utf-8') as stream:
        delay = code.law.delay_steps
        stream.write(_SHIM.format(
            p=code.prefix, u=code.prefix.upper(),
            z='int32_t' if code.numeric.fixed else 'float',
            set_history=('for (i = 0; i < history; ++i) { s->history[i] = '
                         'history_before[k * history + i]; }' if delay else ''),
            get_history=('for (i = 0; i < history; ++i) { history_after[k * history + i] = '
                         's->history[i]; }' if delay else '')))
    library = os.path.join(folder, f'lib{code.prefix}controller.so')
    result = subprocess.run([compiler(), *COMPILE_FLAGS, source, shim, '-o', library],
                            capture_output=True, text=True, check=False)
    if result.returncode:
        raise CompileError(f'cc failed on {source}:\n{result.stderr}')
    return library


class StepResult(NamedTuple):
    """One C step: currents [A] and whether the limit acted."""

    currents: np.ndarray
    saturated: bool


class CompiledFirmware:
    """The generated code, compiled and loaded, with SI conversions."""

    def __init__(self, code: GeneratedCode, folder: str):
        self.code = code
        self.library = ctypes.CDLL(compile_library(code, folder))
        prefix = code.prefix
        self.value = CTYPES[code.numeric.c_type]
        self.count = code.law.wheel_count
        fields = []
        for name, c_type, count in code.state_layout:
            kind = CTYPES[c_type]
            plain = name in ('gains', 'saturated_steps', 'faults', 'saturated')
            fields.append((name, kind if plain else kind * count))
        self.state_type = type('State', (ctypes.Structure,), {'_fields_': fields})
        self.state = self.state_type()
        self.library[f'{prefix}shim_state_size'].restype = ctypes.c_size_t
        self.library[f'{prefix}shim_gains_size'].restype = ctypes.c_size_t
        self._init = self.library[f'{prefix}init']
        self._reset = self.library[f'{prefix}reset']
        self._step = self.library[f'{prefix}step']
        self._run = self.library[f'{prefix}shim_run']
        self._run_from = self.library[f'{prefix}shim_run_from']
        self._reference = self.library[f'{prefix}wheel_reference']
        self.vector = self.value * self.count
        self._outputs = self.vector()
        self.init()

    # Sizes, for the layout checks.
    def state_size(self) -> int:
        """Return sizeof the state struct as compiled on this machine."""
        return int(self.library[f'{self.code.prefix}shim_state_size']())

    def gains_size(self) -> int:
        """Return sizeof the gains struct as compiled on this machine."""
        return int(self.library[f'{self.code.prefix}shim_gains_size']())

    # Conversions between SI and raw words.
    def _scale(self, signal: str) -> np.ndarray:
        return self.code.scaling.signals[signal].full_scale

    def to_raw(self, values, signal: str) -> np.ndarray:
        """Return ``values`` [SI] as words: rounded to nearest, saturated."""
        values = np.asarray(values, dtype=float)
        if self.code.scaling is None:
            return values.astype(np.float32)
        bits = self.code.scaling.fraction_bits
        limit = 2 ** bits - 1
        raw = np.clip(np.round(values / self._scale(signal) * 2.0 ** bits), -limit, limit)
        return raw.astype(np.int64)

    def from_raw(self, raw, signal: str) -> np.ndarray:
        """Return words as SI values."""
        raw = np.asarray(raw, dtype=float)
        if self.code.scaling is None:
            return raw
        return raw * self._scale(signal) / 2.0 ** self.code.scaling.fraction_bits

    def integral_to_raw(self, values) -> np.ndarray:
        """Return integrators [rad] as the state's numbers."""
        values = np.asarray(values, dtype=float)
        if self.code.scaling is None:
            return values.astype(np.float32)
        scale = float(self.code.scaling.signals['integrator'].full_scale[0])
        limit = 2 ** INTEGRATOR_BITS - 1
        return np.clip(np.round(values / scale * 2.0 ** INTEGRATOR_BITS), -limit,
                       limit).astype(np.int64)

    def integral_from_raw(self, raw) -> np.ndarray:
        """Return the state's integrators in rad."""
        raw = np.asarray(raw, dtype=float)
        if self.code.scaling is None:
            return raw
        scale = float(self.code.scaling.signals['integrator'].full_scale[0])
        return raw * scale / 2.0 ** INTEGRATOR_BITS

    # The C functions.
    def init(self) -> None:
        """Call init: the generated gains, state zero."""
        self._init(ctypes.byref(self.state))

    def reset(self) -> None:
        """Call reset."""
        self._reset(ctypes.byref(self.state))

    def step(self, reference, rate, speed) -> StepResult:
        """Run one step on SI inputs; return the currents [A] and the limit flag."""
        self._step(ctypes.byref(self.state), self.vector(*self.to_raw(reference, 'speed')),
                   self.vector(*self.to_raw(rate, 'acceleration')),
                   self.vector(*self.to_raw(speed, 'speed')), self._outputs)
        currents = self.from_raw(np.array(self._outputs[:]), 'current')
        return StepResult(currents, bool(self.state.saturated))

    def run(self, references, rates, speeds):
        """Run a whole recorded input sequence in C; return (currents [A], saturated)."""
        steps = references.shape[0]
        buffers = [np.ascontiguousarray(self.to_raw(values, signal),
                                        dtype=np.dtype(self.value))
                   for values, signal in ((references, 'speed'), (rates, 'acceleration'),
                                          (speeds, 'speed'))]
        outputs = np.zeros((steps, self.count), dtype=np.dtype(self.value))
        flags = np.zeros(steps, dtype=np.uint8)
        pointer = ctypes.POINTER(self.value)
        self._run(ctypes.byref(self.state), ctypes.c_int(steps),
                  *(buffer.ctypes.data_as(pointer) for buffer in buffers),
                  outputs.ctypes.data_as(pointer),
                  flags.ctypes.data_as(ctypes.POINTER(ctypes.c_ubyte)))
        return self.from_raw(outputs, 'current'), flags.astype(bool)

    def run_from(self, references, rates, speeds, integrals, histories):
        """
        Run each recorded step from the recorded state before it (rounded to the format).

        ``integrals`` are in the firmware's coordinates [rad], ``histories`` [A]. Return
        (currents [A], saturated, integrators after [rad], delay states after [A]).
        """
        steps = references.shape[0]
        value = np.dtype(self.value)
        integral_type = np.float32 if self.code.scaling is None else np.int32
        inputs = [np.ascontiguousarray(self.to_raw(values, signal), dtype=value)
                  for values, signal in ((references, 'speed'), (rates, 'acceleration'),
                                         (speeds, 'speed'))]
        before = np.ascontiguousarray(self.integral_to_raw(integrals), dtype=integral_type)
        history_before = np.ascontiguousarray(
            self.to_raw(histories, 'deviation') if histories.size
            else np.zeros((steps, 1)), dtype=value)
        outputs = np.zeros((steps, self.count), dtype=value)
        flags = np.zeros(steps, dtype=np.uint8)
        after = np.zeros_like(before)
        history_after = np.zeros_like(history_before)
        pointer = ctypes.POINTER(self.value)
        integral_pointer = ctypes.POINTER(ctypes.c_float if integral_type is np.float32
                                          else ctypes.c_int32)
        self._run_from(ctypes.byref(self.state), ctypes.c_int(steps),
                       *(buffer.ctypes.data_as(pointer) for buffer in inputs),
                       before.ctypes.data_as(integral_pointer),
                       history_before.ctypes.data_as(pointer), outputs.ctypes.data_as(pointer),
                       flags.ctypes.data_as(ctypes.POINTER(ctypes.c_ubyte)),
                       after.ctypes.data_as(integral_pointer),
                       history_after.ctypes.data_as(pointer))
        history = (self.from_raw(history_after, 'deviation') if histories.size
                   else np.zeros((steps, 0)))
        return (self.from_raw(outputs, 'current'), flags.astype(bool),
                self.integral_from_raw(after), history)

    def wheel_reference(self, twist, rate):
        """Return the C mapping of a twist and its rate to wheel terms [rad/s, rad/s²]."""
        three = self.value * 3
        speeds, rates = self.vector(), self.vector()
        self._reference(three(*self.to_raw(twist, 'twist')),
                        three(*self.to_raw(rate, 'twist_rate')), speeds, rates)
        return (self.from_raw(np.array(speeds[:]), 'speed'),
                self.from_raw(np.array(rates[:]), 'acceleration'))

    # The state, for running one step from a given state.
    def set_state(self, integral_coordinates, history) -> None:
        """Set the integrators [rad] (the firmware's coordinates) and the delay states [A]."""
        self.state.integral[:] = [x.item() for x in self.integral_to_raw(integral_coordinates)]
        if len(history):
            self.state.history[:] = [x.item() for x in self.to_raw(history, 'deviation')]

    def get_state(self):
        """Return (integrators [rad], delay states [A]) as SI values."""
        integral = self.integral_from_raw(np.array(self.state.integral[:]))
        if not self.code.law.delay_steps:
            return integral, np.zeros(0)
        return integral, self.from_raw(np.array(self.state.history[:]), 'deviation')


class Recording(NamedTuple):
    """A Python closed-loop run, step by step (k steps, n wheels, d delay steps)."""

    record: object
    references: np.ndarray
    rates: np.ndarray
    speeds: np.ndarray
    currents: np.ndarray
    saturated: np.ndarray
    integral_before: np.ndarray
    history_before: np.ndarray
    integral_after: np.ndarray
    history_after: np.ndarray


class _RecordingController:
    """An OmniController that records its inputs, state and outputs at every step."""

    def __init__(self, controller: OmniController):
        self.controller = controller
        self.rows = []
        self._speeds = None

    def __getattr__(self, name):
        return getattr(self.controller, name)

    def reset(self):
        self.controller.reset()

    def set_feedback(self, speeds, time):
        self.controller.set_feedback(speeds, time)
        self._speeds = np.array(speeds, dtype=float)

    def step(self, time):
        controller = self.controller
        before = (controller.integral, controller.history)
        output = controller.step(time)
        assert output.feedback_ok and not output.fault
        self.rows.append((output.reference.wheel_speeds.copy(),
                          output.reference.wheel_accelerations.copy(), self._speeds,
                          output.currents.copy(), output.saturated, *before,
                          controller.integral, controller.history))
        return output


def record_run(params, scenario) -> Recording:
    """Run ``scenario`` with the Python controller on the plant; return the recording."""
    recorder = _RecordingController(OmniController(params))
    record = run_lockstep(params, scenario, controller=recorder)
    columns = [np.array(column) for column in zip(*recorder.rows)]
    return Recording(record, *columns)


class FirmwareController:
    """
    The C step in the lockstep runner: the Python controller shapes the reference.

    Everything but the law is the Python controller's (command timeout, feedback timeout,
    reference shaping, eq. 6): each step takes its reference sample and the measured wheel
    speeds into the C step, whose currents go to the plant. When the Python controller
    reports a loss of feedback the C state is reset, as the firmware must do.
    """

    def __init__(self, params, firmware: CompiledFirmware):
        self.controller = OmniController(params)
        self.firmware = firmware
        self._speeds = None

    @property
    def params(self):
        """Return the parameters in force."""
        return self.controller.params

    @property
    def setup(self):
        """Return the setup in force."""
        return self.controller.setup

    def reset(self):
        """Reset both the Python controller and the C state."""
        self.controller.reset()
        self.firmware.init()

    def set_command(self, twist, time):
        """Take a command (the Python controller's reference shaper uses it)."""
        self.controller.set_command(twist, time)

    def set_feedback(self, speeds, time):
        """Take the measured wheel speeds."""
        self.controller.set_feedback(speeds, time)
        self._speeds = np.array(speeds, dtype=float)

    def step(self, time):
        """Return the Python controller's output with the C step's currents."""
        output = self.controller.step(time)
        if not output.feedback_ok:
            self.firmware.reset()
            return output
        reference = output.reference
        result = self.firmware.step(reference.wheel_speeds, reference.wheel_accelerations,
                                    self._speeds)
        return output._replace(currents=result.currents, saturated=result.saturated)
