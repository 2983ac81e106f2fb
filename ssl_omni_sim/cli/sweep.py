"""
``ssl_omni sweep``: envelope and closed-loop figures over a grid of design parameters.

Each ``--param NAME=LO:HI[:STEP]`` is a range of :mod:`ssl_omni_sim.studies.sweep`; every
variant of their grid is validated before any run starts, then run by the engine
(:func:`~ssl_omni_sim.studies.engine.evaluate`, ``--jobs`` worker processes; ``--engine``:
the batched core where it can, the single-robot runner for the rest, one stderr line saying
which and why), one CSV row per variant on standard output or in ``--out``, with a plot in
``--plot``.
"""

import argparse
import os
import sys
import time

from ssl_omni_sim.cli.args import (check_output, finite_positive, positive_int,
                                   progress_bar, range_argument)
from ssl_omni_sim.studies.config import load_config
from ssl_omni_sim.studies.engine import describe, engine_note, ENGINES, evaluate, validate
from ssl_omni_sim.studies.scenarios import get_scenario
from ssl_omni_sim.studies.sweep import (columns, csv_text, DEFAULT_MU, DEFAULT_POINTS, grid,
                                        plot_sweep, rows_of)


def run_sweep_command(arguments: argparse.Namespace) -> int:
    """Run ``ssl_omni sweep``: check everything, run the grid, write the CSV and plot."""
    if len(arguments.param) > 2 and arguments.plot:
        raise ValueError('argument --plot: a plot needs 1 or 2 --param (a heat map for 2)')
    check_output('--out', arguments.out)
    check_output('--plot', arguments.plot, '.png')
    if arguments.out and arguments.plot and \
            os.path.abspath(arguments.out) == os.path.abspath(arguments.plot):
        raise ValueError('arguments --out and --plot must name different files')
    base, _ = load_config(arguments.config)
    scenario = get_scenario(arguments.scenario, seed=arguments.seed)
    variants = grid(arguments.param, arguments.points)
    validate(base, variants, arguments.config, scenarios=(scenario,))
    started = time.perf_counter()
    with progress_bar(len(variants), 'sweep', arguments.quiet) as bar:
        outcomes = evaluate(base, {scenario.name: scenario},
                            [(overrides, scenario.name) for overrides in variants],
                            jobs=arguments.jobs, mu=arguments.mu, progress=bar.update,
                            engine=arguments.engine)
    elapsed = time.perf_counter() - started
    text = csv_text(columns(arguments.param), rows_of(variants, outcomes))
    if arguments.out:
        with open(arguments.out, 'w', encoding='utf-8', newline='') as stream:
            stream.write(text)
    else:
        sys.stdout.write(text)
    if arguments.plot:
        swept = ', '.join(f'{item.name} {item.text}' for item in arguments.param)
        plot_sweep(arguments.plot, arguments.param, variants, outcomes, points=arguments.points,
                   title=f'Sweep of {os.path.basename(arguments.config)}: {swept}; scenario '
                         f'{scenario.name} ({scenario.duration:g} s), floor mu = '
                         f'{arguments.mu:g}')
    failed = [outcome for outcome in outcomes if outcome.error]
    batched = sum(outcome.engine == 'batch' for outcome in outcomes)
    if arguments.out:
        print(f'{len(variants)} variants of {arguments.config} on scenario {scenario.name} '
              f'({scenario.duration:g} s) in {elapsed:.1f} s with {arguments.jobs} jobs, '
              f'{batched} on the batched core: {arguments.out}'
              + (f', plot {arguments.plot}' if arguments.plot else ''))
    note = engine_note(outcomes, 'variants')
    if note:
        print(f'ssl_omni sweep: {note}', file=sys.stderr)
    for outcome in failed[:5]:
        print(f'ssl_omni sweep: variant {describe(variants[outcome.index])} failed: '
              f'{outcome.error}', file=sys.stderr)
    if len(failed) > 5:
        print(f'ssl_omni sweep: {len(failed) - 5} more variants failed (column error)',
              file=sys.stderr)
    return 0


def add_parser(commands) -> argparse.ArgumentParser:
    """Register ``ssl_omni sweep`` in the subparsers ``commands`` of ``ssl_omni``."""
    parser = commands.add_parser(
        'sweep', help='envelope and closed-loop figures over a grid of parameters',
        description='For each value of --param (the grid of all combinations for several), '
                    'the envelope figures and the tracking report of one closed-loop run of '
                    'the scenario; one CSV row per variant.')
    parser.add_argument('--config', required=True, metavar='FILE', help='ROS 2 params file')
    parser.add_argument('--param', required=True, action='append', type=range_argument,
                        metavar='NAME=LO:HI[:STEP]',
                        help='numeric parameter of the schema and its range (repeatable: '
                             f'grid); without STEP, --points values (default {DEFAULT_POINTS})')
    parser.add_argument('--points', type=positive_int, default=DEFAULT_POINTS, metavar='N',
                        help='values of a LO:HI range without a step')
    parser.add_argument('--scenario', default='step', metavar='NAME',
                        help='built-in scenario or .yaml file (default step)')
    parser.add_argument('--seed', type=int, default=None, metavar='N',
                        help='seed of the random scenario (default 0)')
    parser.add_argument('--mu', type=finite_positive, default=DEFAULT_MU, metavar='MU',
                        help=f'floor friction of the envelope figures (default {DEFAULT_MU:g})')
    parser.add_argument('--out', metavar='FILE.csv',
                        help='write the CSV there (default: standard output)')
    parser.add_argument('--plot', metavar='OUT.png',
                        help='figures against the parameter (a heat map for 2 parameters)')
    parser.add_argument('--jobs', type=positive_int, default=os.cpu_count() or 1, metavar='N',
                        help='worker processes (default: every core, %(default)s)')
    parser.add_argument('--engine', choices=ENGINES, default='auto',
                        help='closed loops on the batched core (batch; auto: not for fewer '
                             'than a few variants, where the single runner is faster) or one '
                             'robot at a time (single); a variant the batch refuses runs '
                             'single, said on stderr (default auto)')
    parser.add_argument('--quiet', action='store_true', help='no progress bar')
    parser.set_defaults(handler=run_sweep_command)
    return parser
