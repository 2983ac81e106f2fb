"""
Cost of the batch controller's step per robot-step, with and without the floor's traction limit.

:class:`~ssl_omni_sim.batch.controller.BatchController` of N = 10 000 equal robots (grSim's
four-wheel layout, CM 12 mm forward and 7 mm right of centre, LQR with two delay states, the
single's :class:`~ssl_omni_control.control.controller.OmniController` as the baseline), its
``step`` timed alone (the wheel feedback is the reference, so no saturation) in three
phases of 150 control steps each:

- ``ramp``: a 2 m/s forward step from rest: the floor limits every robot every step (step 5
  of the shaper, the worst case);
- ``arc``: from 2 m/s forward, a 5 rad/s arc: the arc's centripetal limit and step 5 (the
  floor limits the deceleration);
- ``cruise``: 2 m/s forward held: the floor carries the reference, one check per robot.

Run ``.venv/bin/python -m bench.bench_batch_controller [robots]`` with one BLAS thread (the
products are small). On a shared machine the figures vary by a factor of about 1.5.
"""

import os
import sys
import time
from typing import List

from bench.common import Figure, REPORT_CONFIG

#: Control steps per phase, and the phases: (name, start twist, command).
STEPS = 150
PHASES = (('ramp', (0.0, 0.0, 0.0), (2.0, 0.0, 0.0)),
          ('arc', (2.0, 0.0, 0.0), (2.0, 0.0, 5.0)),
          ('cruise', (2.0, 0.0, 0.0), (2.0, 0.0, 0.0)))
CASES = (('no traction limit', {'controller.traction_limit': False}),
         ('traction limit', {}),
         ('traction limit, vectoring', {'controller.traction_allocation': True}),
         ('traction limit, vectoring, velocity product',
          {'controller.traction_allocation': True,
           'controller.feedforward_velocity_product': True}))


def _params(overrides):
    from ssl_omni_sim.studies.config import load_config
    return load_config(REPORT_CONFIG, {
        'robot.wheel_angles_deg': [60.0, 135.0, 225.0, 300.0],
        'robot.com_offset': [0.012, -0.007], 'controller.max_linear_acceleration': 8.0,
        'controller.max_linear_velocity': 3.0, **overrides})[1]


def _timed(controller, speeds, command, feedback_of) -> float:
    """Return the seconds ``controller.step`` took over STEPS steps toward ``command``."""
    elapsed = 0.0
    for step in range(STEPS):
        now = step * controller.period
        controller.set_command(command, now)
        controller.set_feedback(speeds, now)
        started = time.perf_counter()
        output = controller.step(now)
        elapsed += time.perf_counter() - started
        speeds = feedback_of(output)
    return elapsed


def _time_batch(params, count: int, start, command) -> float:
    """Return the seconds per robot-step of BatchController.step in one phase."""
    import numpy as np
    from ssl_omni_sim.batch.controller import BatchController
    batch = BatchController([params] * count)
    rows = batch._wheel_rows[0]
    speeds = np.broadcast_to(rows @ np.array(start), (count, batch.wheel_count))
    return _timed(batch, speeds, command,
                  lambda output: output.reference @ rows.T) / (STEPS * count)


def _time_single(params, start, command) -> float:
    """Return the seconds per step of OmniController.step in one phase."""
    import numpy as np
    from ssl_omni_control.control.controller import OmniController
    single = OmniController(params)
    rows = np.asarray(single.model.M) / single.model.wheel_radius
    return _timed(single, rows @ np.array(start), command,
                  lambda output: output.reference.wheel_speeds.copy()) / STEPS


def run(quick: bool = False, count: int = 10000) -> List[Figure]:
    """Return the figures: ns per robot-step per case and phase, the single's beside them."""
    count = 1000 if quick else count
    figures = []
    for case, overrides in CASES:
        params = _params(overrides)
        for phase, start, command in PHASES:
            figures.append(Figure(
                f'batch controller, {case}, {phase} (N = {count})',
                1e9 * _time_batch(params, count, start, command), 'ns/robot-step',
                baseline=1e9 * _time_single(params, start, command),
                baseline_name='OmniController.step'))
    return figures


def main() -> int:
    """Print the figures (see the module)."""
    os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')
    count = int(sys.argv[1]) if len(sys.argv) > 1 else 10000
    for figure in run(count=count):
        print(f'{figure.name:75s} {figure.value:9.0f} {figure.unit}   single '
              f'{figure.baseline:9.0f} ns/step')
    return 0


if __name__ == '__main__':
    sys.exit(main())
