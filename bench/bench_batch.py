"""
Speed and memory of the batched core against the single-robot lockstep, in the same run.

Robot-steps per second (1 kHz, ``seed`` plant, LQR designed for the nominal robot, plants
with their mass drawn at ±10 %) for N = 1, 100 and 10 000 robots, and the single-robot
:func:`~ssl_omni_sim.studies.lockstep.run_lockstep` on the same scenario as the baseline;
the set-up (designs and ZOHs) apart from the stepping; the peak resident memory of the
10 000-robot run. Each case runs in a fresh child process with one BLAS thread (the
batch's matrices are small; more threads only fight for the two cores), so its peak memory
is its own.
"""

import json
import os
import resource
import subprocess
import sys
import time
from typing import List

from bench.common import Figure, REPORT_CONFIG, ROOT

#: Simulated seconds of the runs (full and ``--quick``).
DURATION, QUICK_DURATION = 2.0, 0.2
SIZES = (1, 100, 10000)


def _scenario(duration: float):
    from ssl_omni_sim.studies.scenarios import random_scenario, Scenario
    random = random_scenario(1)
    times = tuple(t for t in random.times if t < duration)
    return Scenario(f'random(seed=1) for {duration:g} s', times, random.twists[:len(times)],
                    duration)


def child(size: int, duration: float) -> dict:
    """Run one case in this process; return its figures (see the module)."""
    from dataclasses import replace

    import numpy as np
    from ssl_omni_sim.batch.controller import BatchController
    from ssl_omni_sim.batch.lockstep import run_batch
    from ssl_omni_sim.batch.plant import BatchPlant
    from ssl_omni_sim.studies.config import load_config
    from ssl_omni_sim.studies.lockstep import run_lockstep
    base = load_config(REPORT_CONFIG, {'controller.traction_limit': False})[1]
    scenario = _scenario(duration)
    if size == 0:   # the single-robot baseline, set up apart as the batch is
        from ssl_omni_control.control.controller import OmniController
        from ssl_omni_sim.plant.omni_plant import OmniPlant
        started = time.perf_counter()
        controller, plant = OmniController(base), OmniPlant(base)
        setup = time.perf_counter() - started
        started = time.perf_counter()
        record = run_lockstep(base, scenario, controller=controller, plant=plant)
        elapsed = time.perf_counter() - started
        return {'robot_steps': record.time.size, 'run_s': elapsed, 'setup_s': setup}
    masses = 2.5 * (1.0 + 0.1 * np.random.default_rng(0).standard_normal(size))
    plants = [base.replace(robot=replace(base.robot, mass=float(m))) for m in masses]
    started = time.perf_counter()
    controller, plant = BatchController([base] * size), BatchPlant(plants)
    setup = time.perf_counter() - started
    started = time.perf_counter()
    record = run_batch([base] * size, scenario, plant_params=plants, controller=controller,
                       plant=plant)
    elapsed = time.perf_counter() - started
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0   # kB on Linux
    return {'robot_steps': size * record.steps, 'run_s': elapsed, 'setup_s': setup,
            'peak_MB': peak}


def _in_child(size: int, duration: float) -> dict:
    environment = dict(os.environ, OPENBLAS_NUM_THREADS='1', OMP_NUM_THREADS='1',
                       MKL_NUM_THREADS='1')
    output = subprocess.run([sys.executable, '-m', 'bench.bench_batch', str(size),
                             str(duration)], cwd=ROOT, env=environment, check=True,
                            capture_output=True, text=True).stdout
    return json.loads(output.splitlines()[-1])


def run(quick: bool = False) -> List[Figure]:
    """Return robot-steps per second of the batch and of the single lockstep, and memory."""
    duration = QUICK_DURATION if quick else DURATION
    single = _in_child(0, duration)
    single_rate = single['robot_steps'] / single['run_s']
    figures = [Figure('single-robot lockstep, lqr, seed plant', single_rate,
                      'robot-steps/s')]
    for size in SIZES:
        case = _in_child(size, duration)
        rate = case['robot_steps'] / case['run_s']
        target = '20 M in < 60 s (>= 3.3e5)' if size == SIZES[-1] else ''
        figures.append(Figure(f'batch of {size}, lqr, seed plant', rate, 'robot-steps/s',
                              baseline=single_rate, baseline_name='single-robot lockstep',
                              target=target))
        figures.append(Figure(f'  ratio to the single lockstep (N = {size})',
                              rate / single_rate, 'x'))
        figures.append(Figure(f'  set-up of the batch of {size} (designs, ZOHs)',
                              case['setup_s'], 's'))
        if size == SIZES[-1]:
            figures.append(Figure(f'  peak memory, {size} robots x {duration:g} s at 1 kHz',
                                  case['peak_MB'], 'MB', target='< 2048'))
    return figures


if __name__ == '__main__':
    print(json.dumps(child(int(sys.argv[1]), float(sys.argv[2]))))
