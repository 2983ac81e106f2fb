"""
Speed and memory of the batched core against the single-robot lockstep, in the same run.

Robot-steps per second (1 kHz, LQR designed for the nominal robot, plants with their mass
drawn at ±10 %) of each plant model: ``seed`` for N = 1, 100 and 10 000 robots,
``rigid_body`` and ``traction`` for N = 100 and 10 000, and the single-robot
:func:`~ssl_omni_sim.studies.lockstep.run_lockstep` of the same plant on the same scenario
as each one's baseline; the set-up (designs, ZOHs, the contact's constants) apart from the
stepping; the peak resident memory of the 10 000-robot runs. ``traction`` runs a shorter
scenario (:data:`DURATIONS`): its ROS2 sub-steps make it the slowest. Each case runs in a
fresh child process with one BLAS thread (the batch's matrices are small; more threads only
fight for the two cores), so its peak memory is its own.
"""

import json
import os
import resource
import subprocess
import sys
import time
from typing import List

from bench.common import Figure, REPORT_CONFIG, ROOT

#: Simulated seconds of each model's runs (full, ``--quick``).
DURATIONS = {'seed': (2.0, 0.2), 'rigid_body': (2.0, 0.2), 'traction': (0.5, 0.05)}
#: The batch sizes of each model.
SIZES = {'seed': (1, 100, 10000), 'rigid_body': (100, 10000), 'traction': (100, 10000)}


def _scenario(duration: float):
    from ssl_omni_sim.studies.scenarios import random_scenario, Scenario
    random = random_scenario(1)
    times = tuple(t for t in random.times if t < duration)
    return Scenario(f'random(seed=1) for {duration:g} s', times, random.twists[:len(times)],
                    duration)


def child(size: int, duration: float, model: str = 'seed') -> dict:
    """Run one case of plant ``model`` in this process; return its figures (see the module)."""
    from dataclasses import replace

    import numpy as np
    from ssl_omni_sim.batch.controller import BatchController
    from ssl_omni_sim.batch.lockstep import run_batch
    from ssl_omni_sim.batch.plant import BatchPlant
    from ssl_omni_sim.studies.config import load_config
    from ssl_omni_sim.studies.lockstep import run_lockstep
    base = load_config(REPORT_CONFIG, {'controller.traction_limit': False,
                                       'plant.model': model})[1]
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


def _in_child(size: int, duration: float, model: str) -> dict:
    environment = dict(os.environ, OPENBLAS_NUM_THREADS='1', OMP_NUM_THREADS='1',
                       MKL_NUM_THREADS='1')
    output = subprocess.run([sys.executable, '-m', 'bench.bench_batch', str(size),
                             str(duration), model], cwd=ROOT, env=environment, check=True,
                            capture_output=True, text=True).stdout
    return json.loads(output.splitlines()[-1])


def run(quick: bool = False) -> List[Figure]:
    """Return robot-steps per second of each model's batch and single lockstep, and memory."""
    figures = []
    for model, sizes in SIZES.items():
        duration = DURATIONS[model][1 if quick else 0]
        single = _in_child(0, duration, model)
        single_rate = single['robot_steps'] / single['run_s']
        figures.append(Figure(f'single-robot lockstep, lqr, {model} plant', single_rate,
                              'robot-steps/s'))
        for size in sizes:
            case = _in_child(size, duration, model)
            rate = case['robot_steps'] / case['run_s']
            target = ('20 M in < 60 s (>= 3.3e5)' if model == 'seed' and size == sizes[-1]
                      else '')
            figures.append(Figure(f'batch of {size}, lqr, {model} plant', rate,
                                  'robot-steps/s', baseline=single_rate,
                                  baseline_name=f'single-robot lockstep ({model})',
                                  target=target))
            figures.append(Figure(f'  ratio to the single lockstep ({model}, N = {size})',
                                  rate / single_rate, 'x'))
            figures.append(Figure(f'  set-up of the batch of {size} ({model})',
                                  case['setup_s'], 's'))
            if size == sizes[-1]:
                figures.append(Figure(f'  peak memory, {size} robots x {duration:g} s at 1 kHz '
                                      f'({model})', case['peak_MB'], 'MB', target='< 2048'))
    return figures


if __name__ == '__main__':
    print(json.dumps(child(int(sys.argv[1]), float(sys.argv[2]), sys.argv[3])))
