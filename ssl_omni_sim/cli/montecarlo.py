"""
``ssl_omni montecarlo``: the controllers on sampled robots, their tails and a paired test.

Every ``--vary NAME=DIST`` of :mod:`ssl_omni_sim.studies.montecarlo` is checked, and every
sample validated, before any run; the runs are batches of
:func:`~ssl_omni_sim.batch.lockstep.run_batch`, in this process, on ``--jobs`` local worker
processes or on the Dask cluster of ``--scheduler``: the numbers are the same. One CSV row per
(sample, scenario, mode) in ``--out`` (the floor's slip figures too); the CDFs in ``--plot``
(the slip's where a wheel slipped); a params file per controller
that reruns its worst sample with ``ssl_omni run`` in ``--worst-dir``; the summary on
standard output (``--json``: one object).
"""

import argparse
import csv
import json
import os
import sys
import time

from ssl_omni_sim.cli.args import check_output, integer_at_least, positive_int, writable_png
from ssl_omni_sim.studies.config import load_config
from ssl_omni_sim.studies.montecarlo import (configured_value, CONTROLLERS, csv_rows,
                                             DEFAULT_RETRIES, draw_samples, format_summary,
                                             over_scenarios, PAIRED_FIGURE, parse_variation,
                                             run_study, sample_params, SHOWN_FIGURES,
                                             SHOWN_SLIP_FIGURES, slipped, summary, TAIL,
                                             worst_config)
from ssl_omni_sim.studies.scenarios import get_scenario, require_control_steps

DEFAULT_MODES = ('lqr', 'siso')
#: The figures of the plot's CDF panels, with their axis labels.
PLOT_LABELS = {
    'rms_error_mps': 'RMS error |[e_v, e_vn, l e_omega]| [m/s]',
    'peak_current_A': 'peak current, worst wheel [A]',
    'saturated_time_s': 'time saturated [s]',
    'electrical_energy_J': 'electrical energy [J]',
    'copper_loss_J': 'copper loss [J]',
    'peak_slip_mps': 'peak slip speed, worst wheel [m/s]',
    'sliding_time_s': 'time any wheel slid [s]',
    'odom_drift_m': 'final odometry drift from the true position [m]',
}


def variation_argument(text: str):
    """Return :func:`parse_variation` of ``text`` (an argparse type)."""
    try:
        return parse_variation(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def mode_list(text: str):
    """Return the controllers of ``lqr,siso,...`` (an argparse type)."""
    modes = [item.strip() for item in text.split(',') if item.strip()]
    unknown = [mode for mode in modes if mode not in CONTROLLERS]
    if not modes or unknown:
        raise argparse.ArgumentTypeError('must be a comma-separated list of '
                                         f'{", ".join(CONTROLLERS)}, got {text!r}')
    if len(set(modes)) != len(modes):
        raise argparse.ArgumentTypeError(f'each mode once, got {text!r}')
    return modes


def run_montecarlo_command(arguments: argparse.Namespace) -> int:
    """Run ``ssl_omni montecarlo``: check everything, run the batches, write and summarise."""
    check_output('--out', arguments.out, '.csv')
    if arguments.worst_dir is not None and not os.path.isdir(arguments.worst_dir):
        raise ValueError(f'argument --worst-dir: must be an existing directory, got '
                         f'{arguments.worst_dir!r}')
    if arguments.samples < 1:
        raise ValueError(f'argument --samples: must be >= 1, got {arguments.samples}')
    overrides: dict = {}
    flat, base = load_config(arguments.config, overrides)
    names = [item.strip() for item in arguments.scenarios.split(',') if item.strip()]
    if not names:
        raise ValueError('argument --scenarios: needs at least one scenario')
    seed = arguments.seed or 0
    scenarios = [get_scenario(name, seed=seed) for name in names]
    for scenario in scenarios:
        require_control_steps(scenario, base.controller.rate_hz)
    drawn = draw_samples(arguments.vary, base, arguments.samples, seed)
    samples = sample_params(flat, drawn, overrides)
    if not drawn:
        samples = samples * arguments.samples
    started = time.perf_counter()
    results = run_study(base, samples, arguments.modes, scenarios, matched=arguments.matched,
                        chunk=arguments.chunk, jobs=arguments.jobs,
                        scheduler=arguments.scheduler, retries=arguments.retries)
    elapsed = time.perf_counter() - started
    document = summary(results, drawn, arguments.modes, scenarios, arguments.samples,
                       arguments.matched)
    document['traction_limit'] = base.controller.traction_limit
    document['seed'] = seed
    document['varied'] = [variation.text for variation in arguments.vary]
    document['wall_time_s'] = elapsed
    document['rerun'] = _write_worst(arguments, flat, overrides, names, seed, document)
    if arguments.out:
        header, rows = csv_rows(results, drawn, arguments.modes, scenarios)
        with open(arguments.out, 'w', encoding='utf-8', newline='') as stream:
            writer = csv.writer(stream)
            writer.writerow(header)
            writer.writerows(rows)
    if arguments.plot:
        _plot(arguments, results, scenarios, base, document)
    if arguments.json:
        json.dump(document, sys.stdout)
        sys.stdout.write('\n')
    else:
        print(format_summary(document))
        for mode, rerun in document['rerun'].items():
            print(f'  rerun the worst {mode} sample: ' + '; '.join(rerun['commands']))
        where = f'Dask at {arguments.scheduler}' if arguments.scheduler else \
            f'{arguments.jobs} local process{"es" if arguments.jobs > 1 else ""}'
        print(f'({len(samples)} robots x {len(arguments.modes)} controllers x '
              f'{len(scenarios)} scenarios in {elapsed:.1f} s on {where}'
              + (f'; CSV {arguments.out}' if arguments.out else '')
              + (f'; plot {arguments.plot}' if arguments.plot else '') + ')')
    return 0


def _write_worst(arguments, flat, overrides, names, seed, document) -> dict:
    """Write a params file per controller that reruns its worst sample; return the commands."""
    if arguments.worst_dir is None:
        return {}
    reruns = {}
    for mode, figures in document['controllers'].items():
        stats = figures[PAIRED_FIGURE]
        sample = {key: value for key, value in stats['worst_sample'].items() if key != 'index'}
        path = os.path.join(arguments.worst_dir, f'worst_{mode}.yaml')
        commands = [f'ssl_omni run --config {path} --scenario {name}'
                    + (f' --seed {seed}' if name == 'random' else '') for name in names]
        comment = (f'ssl_omni montecarlo: sample #{stats["worst_sample"]["index"]}, the worst '
                   f'{PAIRED_FIGURE} of {mode} over {", ".join(document["scenarios"])} '
                   f'({stats["worst"]:.6g} m/s), from {arguments.config}\n'
                   + '\n'.join(commands))
        with open(path, 'w', encoding='utf-8') as stream:
            stream.write(worst_config(flat, overrides, mode, sample, matched=arguments.matched,
                                      comment=comment))
        reruns[mode] = {'config': path, 'sample': stats['worst_sample'], 'commands': commands}
    return reruns


def _plot(arguments, results, scenarios, base, document) -> None:
    from ssl_omni_sim.studies.plots import plot_montecarlo

    combined = {mode: over_scenarios(results, mode, scenarios) for mode in arguments.modes}
    # The floor's panels only where a wheel slipped (on the no-slip plants they are zeros).
    shown = SHOWN_FIGURES + (SHOWN_SLIP_FIGURES if slipped(document['controllers']) else ())
    panels = [(PLOT_LABELS[name], {mode: combined[mode][name] for mode in arguments.modes})
              for name in shown if name in PLOT_LABELS]
    worst = {}
    for mode in arguments.modes:
        sample = document['controllers'][mode][PAIRED_FIGURE]['worst_sample']
        worst[mode] = {name: (value, configured_value(base, name))
                       for name, value in sample.items() if name != 'index'}
    plot_montecarlo(arguments.plot, title=f'{arguments.config}: {arguments.samples} sampled '
                    f'robots over {", ".join(document["scenarios"])}; dotted: {TAIL}',
                    panels=panels, worst=worst)


def add_parser(commands) -> argparse.ArgumentParser:
    """Register ``ssl_omni montecarlo`` in the subparsers ``commands`` of ``ssl_omni``."""
    parser = commands.add_parser(
        'montecarlo', help='controllers on sampled robots: tails and a paired comparison',
        description='Sample robots from --vary distributions, run every controller on the '
                    'same samples in batches, and summarise the tails (median, p90, p99, '
                    'worst with its parameters), the paired comparison and a recommendation '
                    'argued from the tails.')
    parser.add_argument('--config', required=True, metavar='FILE', help='ROS 2 params file')
    parser.add_argument('--samples', required=True, type=int, metavar='N',
                        help='number of sampled robots (>= 1)')
    parser.add_argument('--vary', nargs='*', default=[], type=variation_argument,
                        metavar='NAME=DIST',
                        help='normal:S or uniform:LO:HI (relative to the configured value), '
                             'normal_abs:MEAN:STD or uniform_abs:LO:HI (absolute)')
    parser.add_argument('--modes', type=mode_list, default=list(DEFAULT_MODES), metavar='LIST',
                        help=f'controllers, comma-separated, of {", ".join(CONTROLLERS)} '
                             f'(default {",".join(DEFAULT_MODES)})')
    parser.add_argument('--scenarios', default='step', metavar='LIST',
                        help='built-in scenarios or .yaml files, comma-separated (default step)')
    parser.add_argument('--seed', type=int, default=None, metavar='S',
                        help='seed of the samples and of the random scenario (default 0)')
    parser.add_argument('--matched', action='store_true',
                        help='design each controller for each sample (default: for the '
                             "configuration's robot, run on the sampled plant)")
    parser.add_argument('--chunk', type=positive_int, default=None, metavar='N',
                        help='robots per batch (default: up to 2000, fewer so every worker '
                             'has two batches, not under 250)')
    parser.add_argument('--jobs', type=positive_int, default=1, metavar='N',
                        help='local worker processes, one batch each at a time (default 1)')
    parser.add_argument('--scheduler', metavar='ADDRESS',
                        help='run the batches on the Dask distributed cluster of this '
                             'scheduler (tcp://host:8786) instead of --jobs local processes')
    parser.add_argument('--retries', type=integer_at_least(0), default=DEFAULT_RETRIES,
                        metavar='N', help='times a failed batch is run again (default '
                        f'{DEFAULT_RETRIES})')
    parser.add_argument('--out', metavar='FILE.csv', help='per-sample figures as CSV')
    parser.add_argument('--plot', type=writable_png, metavar='PNG',
                        help='write the CDFs per controller and the worst parameters')
    parser.add_argument('--worst-dir', metavar='DIR',
                        help='write worst_<mode>.yaml there: ssl_omni run --config it reruns '
                             "the controller's worst sample")
    parser.add_argument('--json', action='store_true', help='print the summary as one object')
    parser.set_defaults(handler=run_montecarlo_command)
    return parser
