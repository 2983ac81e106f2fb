"""
Speed of ``ssl_omni sweep``: 1000 variants of a 2-second scenario at 1 kHz, end to end.

The command as a user runs it (config parsing, validation of every variant, the worker pool,
the CSV) on a 40 x 25 grid of motor.gear_ratio and robot.inertia of the report's
configuration (LQR, seed plant, 1 kHz), with ``--jobs`` every core, on the single-robot
engine (``--engine single``, so the figure stays comparable with the sessions before the
batch). The baseline is ``--jobs 1`` on the first 50 gear ratios of one
inertia, scaled to the grid. The target: under a minute on 2 cores.

Then the batched core (issue 13): a 20 x 10 grid (200 variants) of the same robot with
``controller.traction_limit`` false, ``--engine batch`` against ``--engine single`` in the
same run, both ``--jobs`` every core, their CSVs checked to agree within 1e-9.
"""

import contextlib
import csv
import io
import math
import os
import tempfile
import time
from typing import List, Sequence

from bench.common import Figure, REPORT_CONFIG
from ssl_omni_sim.cli.main import main as ssl_omni

#: Two seconds: a forward step, a lateral one, then a spin (each axis moves).
SCENARIO_YAML = """duration: 2.0
segments:
  - {t: 0.0, twist: [1.0, 0.0, 0.0]}
  - {t: 0.7, twist: [0.0, 1.0, 0.0]}
  - {t: 1.4, twist: [0.0, 0.0, 4.0]}
"""
STEPS = 2000


#: Agreement of the batched sweep's figures with the single engine's (test_engine_batch).
RELATIVE = 1e-9


def _timed_sweep(folder: str, params: Sequence[str], jobs: int, variants: int, *,
                 engine: str = 'single', config: str = REPORT_CONFIG) -> float:
    """Run ``ssl_omni sweep`` with ``params``; return its wall time [s], checking the CSV."""
    scenario = os.path.join(folder, 'two_seconds.yaml')
    if not os.path.exists(scenario):
        with open(scenario, 'w', encoding='utf-8') as stream:
            stream.write(SCENARIO_YAML)
    out = os.path.join(folder, f'sweep_{jobs}_{engine}.csv')
    arguments = ['sweep', '--config', config, '--scenario', scenario, '--jobs',
                 str(jobs), '--out', out, '--quiet', '--engine', engine]
    for param in params:
        arguments += ['--param', param]
    started = time.perf_counter()
    with contextlib.redirect_stdout(io.StringIO()):
        code = ssl_omni(arguments)
    wall = time.perf_counter() - started
    if code != 0:
        raise RuntimeError(f'ssl_omni sweep exited with {code}')
    with open(out, encoding='utf-8') as stream:
        rows = sum(1 for _ in stream) - 1
    if rows != variants:
        raise RuntimeError(f'the sweep wrote {rows} rows, expected {variants}')
    return wall


def _no_traction_limit(folder: str) -> str:
    """Write the report's configuration with controller.traction_limit false; return it."""
    path = os.path.join(folder, 'no_traction_limit.yaml')
    with open(REPORT_CONFIG, encoding='utf-8') as stream:
        text = stream.read()
    with open(path, 'w', encoding='utf-8') as stream:
        stream.write(text + '    controller:\n      traction_limit: false\n')
    return path


def _same_csv(folder: str, jobs: int) -> None:
    """Raise unless the batched and single sweeps' CSVs agree (RELATIVE, or 1e-9 absolute)."""
    tables = []
    for engine in ('batch', 'single'):
        with open(os.path.join(folder, f'sweep_{jobs}_{engine}.csv'), encoding='utf-8') as f:
            tables.append(list(csv.reader(f)))
    for mine, theirs in zip(*tables):
        for a, b in zip(mine, theirs):
            if a == b:
                continue
            if not math.isclose(float(a), float(b), rel_tol=RELATIVE, abs_tol=1e-9):
                raise RuntimeError(f'the batched sweep gave {a}, the single one {b}')


def run(quick: bool = False) -> List[Figure]:
    """Return the sweep's wall time, per variant and per simulated step and core."""
    jobs = os.cpu_count() or 1
    if quick:
        grid = ('motor.gear_ratio=2:5.6:0.4', 'robot.inertia=0.004:0.0076:0.0004')
        variants, serial_variants = 100, 10
    else:
        grid = ('motor.gear_ratio=2:5.9:0.1', 'robot.inertia=0.004:0.0136:0.0004')
        variants, serial_variants = 1000, 50
    serial_grid = (f'motor.gear_ratio=2:{2 + 0.1 * (serial_variants - 1):.1f}:0.1',)
    batch_grid = ('motor.gear_ratio=2:5.8:0.2', 'robot.inertia=0.004:0.0076:0.0004')
    with tempfile.TemporaryDirectory(prefix='bench_sweep_') as folder:
        wall = _timed_sweep(folder, grid, jobs, variants)
        serial = _timed_sweep(folder, serial_grid, 1, serial_variants) / serial_variants
        config = _no_traction_limit(folder)
        batched = _timed_sweep(folder, batch_grid, jobs, 200, engine='batch', config=config)
        single = _timed_sweep(folder, batch_grid, jobs, 200, engine='single', config=config)
        _same_csv(folder, jobs)
    return [
        Figure(f'sweep 200 variants x 2 s at 1 kHz, --engine batch, --jobs {jobs} (wall)',
               batched, 's', baseline=single,
               baseline_name='--engine single, same grid and run',
               target='faster than --engine single'),
        Figure(f'sweep {variants} variants x 2 s at 1 kHz, --jobs {jobs} (wall)', wall, 's',
               baseline=serial * variants,
               baseline_name=f'--jobs 1 on {serial_variants} variants, scaled',
               target='< 60 s for 1000 variants on 2 cores'),
        Figure('sweep wall time per variant', 1e3 * wall / variants, 'ms',
               baseline=1e3 * serial, baseline_name='--jobs 1'),
        Figure('sweep core time per simulated step (wall x jobs / steps)',
               1e6 * wall * jobs / (variants * STEPS), 'us',
               baseline=1e6 * serial / STEPS, baseline_name='--jobs 1'),
    ]
