"""
``ssl_omni montecarlo``: the controllers on sampled robots, their tails and a paired test.

Every ``--vary NAME=DIST`` of :mod:`ssl_omni_sim.studies.montecarlo` is checked, and every
sample validated, before any run; the runs are batches of
:func:`~ssl_omni_sim.batch.lockstep.run_batch`. One CSV row per (sample, scenario, mode) in
``--out``; the summary on standard output (``--json``: one object).
"""

import argparse
import csv
import json
import sys
import time

from ssl_omni_sim.cli.args import check_output, positive_int
from ssl_omni_sim.studies.config import load_config
from ssl_omni_sim.studies.montecarlo import (csv_rows, DEFAULT_CHUNK, draw_samples,
                                             format_summary, parse_variation, run_study,
                                             sample_params, summary)
from ssl_omni_sim.studies.scenarios import get_scenario, require_control_steps

MODES = ('lqr', 'siso')


def variation_argument(text: str):
    """Return :func:`parse_variation` of ``text`` (an argparse type)."""
    try:
        return parse_variation(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def mode_list(text: str):
    """Return the modes of ``lqr,siso`` (an argparse type)."""
    modes = [item.strip() for item in text.split(',') if item.strip()]
    unknown = [mode for mode in modes if mode not in MODES]
    if not modes or unknown:
        raise argparse.ArgumentTypeError(f'must be a comma-separated list of {", ".join(MODES)}'
                                         f', got {text!r}')
    if len(set(modes)) != len(modes):
        raise argparse.ArgumentTypeError(f'each mode once, got {text!r}')
    return modes


def run_montecarlo_command(arguments: argparse.Namespace) -> int:
    """Run ``ssl_omni montecarlo``: check everything, run the batches, write and summarise."""
    check_output('--out', arguments.out, '.csv')
    if arguments.samples < 1:
        raise ValueError(f'argument --samples: must be >= 1, got {arguments.samples}')
    overrides = {'controller.traction_limit': False}
    flat, base = load_config(arguments.config, overrides)
    names = [item.strip() for item in arguments.scenarios.split(',') if item.strip()]
    if not names:
        raise ValueError('argument --scenarios: needs at least one scenario')
    scenarios = [get_scenario(name, seed=arguments.seed) for name in names]
    for scenario in scenarios:
        require_control_steps(scenario, base.controller.rate_hz)
    drawn = draw_samples(arguments.vary, base, arguments.samples, arguments.seed or 0)
    samples = sample_params(flat, drawn, overrides)
    if not drawn:
        samples = samples * arguments.samples
    started = time.perf_counter()
    results = run_study(base, samples, arguments.modes, scenarios, matched=arguments.matched,
                        chunk=arguments.chunk, jobs=arguments.jobs)
    elapsed = time.perf_counter() - started
    document = summary(results, drawn, arguments.modes, scenarios, arguments.samples,
                       arguments.matched)
    document['wall_time_s'] = elapsed
    if arguments.out:
        header, rows = csv_rows(results, drawn, arguments.modes, scenarios)
        with open(arguments.out, 'w', encoding='utf-8', newline='') as stream:
            writer = csv.writer(stream)
            writer.writerow(header)
            writer.writerows(rows)
    if arguments.json:
        json.dump(document, sys.stdout)
        sys.stdout.write('\n')
    else:
        print(format_summary(document))
        print(f'({len(samples)} robots x {len(arguments.modes)} controllers x '
              f'{len(scenarios)} scenarios in {elapsed:.1f} s'
              + (f'; CSV {arguments.out})' if arguments.out else ')'))
    return 0


def add_parser(commands) -> argparse.ArgumentParser:
    """Register ``ssl_omni montecarlo`` in the subparsers ``commands`` of ``ssl_omni``."""
    parser = commands.add_parser(
        'montecarlo', help='controllers on sampled robots: tails and a paired comparison',
        description='Sample robots from --vary distributions, run every controller on the '
                    'same samples in batches, and summarise the tails (median, p90, p99, '
                    'worst with its parameters) and the paired comparison.')
    parser.add_argument('--config', required=True, metavar='FILE', help='ROS 2 params file')
    parser.add_argument('--samples', required=True, type=int, metavar='N',
                        help='number of sampled robots (>= 1)')
    parser.add_argument('--vary', nargs='*', default=[], type=variation_argument,
                        metavar='NAME=DIST',
                        help='normal:S or uniform:LO:HI (relative to the configured value), '
                             'normal_abs:MEAN:STD or uniform_abs:LO:HI (absolute)')
    parser.add_argument('--modes', type=mode_list, default=list(MODES), metavar='LIST',
                        help='controllers, comma-separated (default lqr,siso)')
    parser.add_argument('--scenarios', default='step', metavar='LIST',
                        help='built-in scenarios or .yaml files, comma-separated (default step)')
    parser.add_argument('--seed', type=int, default=None, metavar='S',
                        help='seed of the samples and of the random scenario (default 0)')
    parser.add_argument('--matched', action='store_true',
                        help='design each controller for each sample (default: for the '
                             "configuration's robot, run on the sampled plant)")
    parser.add_argument('--chunk', type=positive_int, default=DEFAULT_CHUNK, metavar='N',
                        help=f'robots per batch (default {DEFAULT_CHUNK})')
    parser.add_argument('--jobs', type=positive_int, default=1, metavar='N',
                        help='worker processes, one batch each at a time (default 1)')
    parser.add_argument('--out', metavar='FILE.csv', help='per-sample figures as CSV')
    parser.add_argument('--json', action='store_true', help='print the summary as one object')
    parser.set_defaults(handler=run_montecarlo_command)
    return parser
