"""
Speed of the headless lockstep runner: one robot, controller and plant at 1 kHz.

Wall-clock time of the stepping (best of the repeats) and, beside it for ``traction``, the
process CPU time, which other work on the machine disturbs less.
"""

import time
from typing import List

from bench.common import Figure, REPORT_CONFIG
from ssl_omni_control.control.controller import OmniController
from ssl_omni_control.model.schema import read_params_file
from ssl_omni_sim.plant.omni_plant import OmniPlant
from ssl_omni_sim.studies.config import params_from_flat
from ssl_omni_sim.studies.lockstep import run_lockstep
from ssl_omni_sim.studies.scenarios import get_scenario


def _speed(params, scenario, repeats: int):
    """Return (x real time, x real time in CPU time, setup time [s]): best of the repeats."""
    started = time.perf_counter()
    controller, plant = OmniController(params), OmniPlant(params)
    setup = time.perf_counter() - started
    best = best_cpu = float('inf')
    for _ in range(repeats):
        started, cpu = time.perf_counter(), time.process_time()
        run_lockstep(params, scenario, controller=controller, plant=plant)
        best = min(best, time.perf_counter() - started)
        best_cpu = min(best_cpu, time.process_time() - cpu)
    return scenario.duration / best, scenario.duration / best_cpu, setup


def run(quick: bool = False) -> List[Figure]:
    """Return how many times faster than real time the lockstep steps, and its set-up cost."""
    repeats = 2 if quick else 5
    scenario = get_scenario('random', seed=1)
    figures = []
    for mode, model in (('lqr', 'seed'), ('siso', 'seed'), ('lqr', 'rigid_body'),
                        ('lqr', 'traction')):
        flat = read_params_file(REPORT_CONFIG)
        flat['controller.mode'] = mode
        flat['plant.model'] = model
        factor, cpu_factor, setup = _speed(params_from_flat(flat), scenario, repeats)
        target = {'seed': '>= 50', 'traction': '>= 10'}.get(model, '')
        figures.append(Figure(f'headless lockstep, {mode}, {model} plant, 1 kHz', factor,
                              'x real time', target=target))
        if model == 'traction':
            figures.append(Figure(f'  the same in CPU time ({mode}, {model})', cpu_factor,
                                  'x real time', target=target))
        if model == 'seed':
            figures.append(Figure(f'  set-up of controller and plant ({mode})', setup * 1e3,
                                  'ms'))
    return figures
