"""Speed of the headless lockstep runner: one robot, controller and plant at 1 kHz."""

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
    """Return (x real time of the stepping, setup time [s]): best of ``repeats`` runs."""
    started = time.perf_counter()
    controller, plant = OmniController(params), OmniPlant(params)
    setup = time.perf_counter() - started
    best = float('inf')
    for _ in range(repeats):
        started = time.perf_counter()
        run_lockstep(params, scenario, controller=controller, plant=plant)
        best = min(best, time.perf_counter() - started)
    return scenario.duration / best, setup


def run(quick: bool = False) -> List[Figure]:
    """Return how many times faster than real time the lockstep steps, and its set-up cost."""
    repeats = 2 if quick else 5
    scenario = get_scenario('random', seed=1)
    figures = []
    for mode, model in (('lqr', 'seed'), ('siso', 'seed'), ('lqr', 'rigid_body')):
        flat = read_params_file(REPORT_CONFIG)
        flat['controller.mode'] = mode
        flat['plant.model'] = model
        factor, setup = _speed(params_from_flat(flat), scenario, repeats)
        figures.append(Figure(f'headless lockstep, {mode}, {model} plant, 1 kHz', factor,
                              'x real time', target='>= 50' if model == 'seed' else ''))
        if model == 'seed':
            figures.append(Figure(f'  set-up of controller and plant ({mode})', setup * 1e3,
                                  'ms'))
    return figures
