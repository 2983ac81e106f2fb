"""Speed of the pure cores: one controller step, one model build, one LQR design."""

from typing import List

from bench.common import calls_per_second, Figure, REPORT_CONFIG
import numpy as np
from ssl_omni_control.control.controller import design_loop, OmniController, prepare_setup
from ssl_omni_control.model.dynamics import OmniModel
from ssl_omni_sim.studies.config import load_params


def run(quick: bool = False) -> List[Figure]:
    """Return the figures of the controller core."""
    seconds = 0.3 if quick else 1.5
    params = load_params(REPORT_CONFIG)
    model = OmniModel(params)
    controller = OmniController(params, model=model)
    speeds = np.zeros(model.wheel_count)
    clock = [0.0]

    def control_step():
        clock[0] += 1e-3
        controller.set_command((1.0, 0.2, 1.0), clock[0])
        controller.set_feedback(speeds, clock[0])
        controller.step(clock[0])

    steps = calls_per_second(control_step, seconds=seconds)
    designs = calls_per_second(lambda: design_loop(params, model), seconds=seconds, batch=5)
    retunes = calls_per_second(lambda: prepare_setup(params, model), seconds=seconds, batch=5)
    states = len(design_loop(params, model).details['A'])
    models = calls_per_second(lambda: OmniModel(params), seconds=seconds, batch=5)
    return [
        Figure('controller core step (command, feedback, step)', 1e6 / steps, 'us'),
        Figure(f'LQR design ({states}-state DARE, delay_steps '
               f'{params.controller.lqr.delay_steps}, feedback '
               f'{params.controller.lqr.feedback})', 1e3 / designs, 'ms'),
        Figure('retune (prepare_setup: both designs, the bound check)', 1e3 / retunes, 'ms'),
        Figure('model build (all matrices of eqs. 1-26)', 1e3 / models, 'ms'),
    ]
