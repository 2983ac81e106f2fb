"""
Speed of the generated C step (``ssl_omni firmware``) on this machine, beside the Python step.

The report's robot (the file's LQR design) in float32, q31 and q15: the generated source is
compiled with ``cc -std=c99 -O2`` into a small driver that runs the step over the inputs of a
closed-loop run (the ``random`` scenario, recorded from the Python controller) and times the
steps with ``clock_gettime``. The baseline is the Python controller's feedback and step on
the same robot. No compiler: no figures (a note on stderr).
"""

import os
import shutil
import subprocess
import sys
import tempfile
from typing import List

from bench.common import calls_per_second, Figure, REPORT_CONFIG
import numpy as np
from ssl_omni_control.control.controller import OmniController, prepare_setup
from ssl_omni_control.control.firmware import generate_firmware
from ssl_omni_control.model.dynamics import OmniModel
from ssl_omni_sim.studies.config import load_params
from ssl_omni_sim.studies.lockstep import run_lockstep
from ssl_omni_sim.studies.scenarios import get_scenario

NUMERICS = ('float32', 'q31', 'q15')
_DRIVER = r"""
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "omni_controller.h"

/* Usage: driver INPUTS STEPS REPEATS: INPUTS holds STEPS x (ref, rate, speed) rows. */
int main(int argc, char **argv)
{
    FILE *file;
    long steps, repeats, k, r, size;
    omni_value_t *inputs;
    omni_value_t current[OMNI_WHEELS];
    omni_state_t state;
    struct timespec start, end;
    volatile double sink = 0.0;
    int i;
    if (argc != 4) {
        return 2;
    }
    steps = atol(argv[2]);
    repeats = atol(argv[3]);
    size = steps * 3 * OMNI_WHEELS;
    inputs = malloc(sizeof(omni_value_t) * (size_t)size);
    file = fopen(argv[1], "rb");
    if (!inputs || !file || fread(inputs, sizeof(omni_value_t), (size_t)size, file)
            != (size_t)size) {
        return 1;
    }
    fclose(file);
    omni_init(&state);
    clock_gettime(CLOCK_MONOTONIC, &start);
    for (r = 0; r < repeats; ++r) {
        omni_reset(&state);
        for (k = 0; k < steps; ++k) {
            const omni_value_t *row = inputs + k * 3 * OMNI_WHEELS;
            omni_step(&state, row, row + OMNI_WHEELS, row + 2 * OMNI_WHEELS, current);
            for (i = 0; i < OMNI_WHEELS; ++i) {
                sink += current[i];
            }
        }
    }
    clock_gettime(CLOCK_MONOTONIC, &end);
    printf("%.6f\n", ((double)(end.tv_sec - start.tv_sec) * 1e9
                      + (double)(end.tv_nsec - start.tv_nsec)) / ((double)steps * repeats));
    free(inputs);
    return sink == 12345.6789 ? 3 : 0;
}
"""


class _Recorder:
    """The controller of a closed-loop run, keeping the inputs of each step."""

    def __init__(self, controller: OmniController):
        self.controller = controller
        self.rows = []
        self._speeds = None

    def __getattr__(self, name):
        return getattr(self.controller, name)

    def set_feedback(self, speeds, time):
        self.controller.set_feedback(speeds, time)
        self._speeds = np.array(speeds, dtype=float)

    def step(self, time):
        output = self.controller.step(time)
        reference = output.reference
        self.rows.append(np.concatenate((reference.wheel_speeds,
                                         reference.wheel_accelerations, self._speeds)))
        return output


def _raw_inputs(code, rows: np.ndarray) -> np.ndarray:
    """Return the rows as the format's words (float32, or rounded and saturated integers)."""
    if code.scaling is None:
        return rows.astype(np.float32)
    count = code.law.wheel_count
    signals = code.scaling.signals
    scales = np.concatenate((np.full(count, signals['speed'].full_scale[0]),
                             np.full(count, signals['acceleration'].full_scale[0]),
                             np.full(count, signals['speed'].full_scale[0])))
    bits = code.scaling.fraction_bits
    raw = np.clip(np.round(rows / scales * 2.0 ** bits), -(2 ** bits - 1), 2 ** bits - 1)
    return raw.astype(np.int32 if bits == 31 else np.int16)


def _c_step_time(code, rows: np.ndarray, folder: str, repeats: int) -> float:
    """Return the mean time of one generated step [ns], compiled with -O2."""
    header, source = code.write(folder)
    driver = os.path.join(folder, 'driver.c')
    with open(driver, 'w', encoding='utf-8') as stream:
        stream.write(_DRIVER)
    program = os.path.join(folder, 'driver')
    subprocess.run(['cc', '-std=c99', '-O2', '-Wall', '-Wextra', '-Werror', '-pedantic',
                    source, driver, '-o', program], check=True, capture_output=True)
    inputs = os.path.join(folder, 'inputs.bin')
    _raw_inputs(code, rows).tofile(inputs)
    result = subprocess.run([program, inputs, str(rows.shape[0]), str(repeats)], check=True,
                            capture_output=True, text=True)
    return float(result.stdout)


def run(quick: bool = False) -> List[Figure]:
    """Return the C step time of each format, with the Python step as the baseline."""
    if shutil.which('cc') is None:
        print('bench_firmware: no C compiler (cc): no figures', file=sys.stderr)
        return []
    params = load_params(REPORT_CONFIG)
    model = OmniModel(params)
    recorder = _Recorder(OmniController(params, model=model))
    run_lockstep(params, get_scenario('random'), controller=recorder)
    rows = np.array(recorder.rows)
    controller = OmniController(params, model=model)
    speeds = rows[:, 2 * model.wheel_count:]
    clock = [0, 0.0]

    def python_step():
        index = clock[0] % rows.shape[0]
        clock[0] += 1
        clock[1] += 1e-3
        controller.set_feedback(speeds[index], clock[1])
        controller.step(clock[1])

    python = 1e6 / calls_per_second(python_step, seconds=0.3 if quick else 1.5)
    setup = prepare_setup(params, model)
    gains = setup.gains
    figures = []
    with tempfile.TemporaryDirectory(prefix='bench_firmware_') as folder:
        for numeric in NUMERICS:
            code = generate_firmware(setup, model, numeric=numeric)
            nanoseconds = _c_step_time(code, rows, folder, repeats=20 if quick else 200)
            figures.append(Figure(
                f'generated C step, {numeric} ({gains.mode}, {model.wheel_count} wheels, '
                f'{gains.delay_steps} delay steps, cc -O2)', nanoseconds / 1e3, 'us',
                baseline=python, baseline_name='Python controller step (feedback, step)',
                target='well under the 1 ms period'))
    return figures
