"""
Wall time of ``ssl_omni montecarlo --samples 1000`` over two controllers and two scenarios.

The command as a user runs it (a fresh process: imports, sampling, designs, the batches,
the summary): LQR and SISO on ``random`` and ``spin_drive``, mass and inertia sampled, in
this process (``--jobs 1``) and on two local worker processes (``--jobs 2``). The figure
of merit is robot-runs per second, a robot-run being one sampled robot on one scenario
under one controller.
"""

import json
import os
import subprocess
import sys
import time
from typing import List

from bench.common import Figure, REPORT_CONFIG, ROOT

#: Sampled robots of the runs (full and ``--quick``).
SAMPLES, QUICK_SAMPLES = 1000, 100
MODES = ('lqr', 'siso')
SCENARIOS = ('random', 'spin_drive')


def _run(samples: int, jobs: int) -> dict:
    command = [sys.executable, '-m', 'ssl_omni_sim.cli.main', 'montecarlo', '--config',
               REPORT_CONFIG, '--samples', str(samples), '--vary', 'robot.mass=normal:0.1',
               'robot.inertia=uniform:0.8:1.2', '--modes', ','.join(MODES), '--scenarios',
               ','.join(SCENARIOS), '--seed', '1', '--jobs', str(jobs), '--json']
    environment = dict(os.environ, OPENBLAS_NUM_THREADS='1', OMP_NUM_THREADS='1',
                       MKL_NUM_THREADS='1')
    started = time.perf_counter()
    output = subprocess.run(command, cwd=ROOT, env=environment, check=True,
                            capture_output=True, text=True).stdout
    wall = time.perf_counter() - started
    document = json.loads(output)
    return {'wall_s': wall, 'study_s': document['wall_time_s']}


def run(quick: bool = False) -> List[Figure]:
    """Return the wall time of the command, and its robot-runs per second, at 1 and 2 jobs."""
    samples = QUICK_SAMPLES if quick else SAMPLES
    runs = samples * len(MODES) * len(SCENARIOS)
    figures = []
    single = None
    for jobs in (1, 2):
        case = _run(samples, jobs)
        figures.append(Figure(f'montecarlo --samples {samples}, 2 controllers x 2 scenarios, '
                              f'--jobs {jobs}', case['wall_s'], 's',
                              baseline=single, baseline_name='--jobs 1' if single else ''))
        figures.append(Figure(f'  robot-runs per second (batches only, --jobs {jobs})',
                              runs / case['study_s'], 'runs/s'))
        single = single or case['wall_s']
    return figures
