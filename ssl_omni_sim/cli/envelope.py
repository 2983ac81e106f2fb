"""
``ssl_omni envelope``: the acceleration and speed limits in every direction, printed and plotted.

The figures are :func:`~ssl_omni_control.model.envelope.compute_envelope`'s, shown by
:mod:`ssl_omni_sim.studies.envelope_report` beside the controller's reference limits; the
configuration is read with :data:`~ssl_omni_control.control.schema.CONTROLLER_SCHEMA` (the
robot's sections and ``controller``).
"""

import argparse
import json
import math
import sys

import numpy as np
from ssl_omni_control.control.schema import CONTROLLER_SCHEMA
from ssl_omni_control.model.envelope import compute_envelope, LOAD_SHARES
from ssl_omni_sim.cli.args import finite_positive, writable_png
from ssl_omni_sim.studies.envelope_report import (envelope_json, format_envelope,
                                                  write_envelope_plot)

#: Direction step of the table and JSON [deg], by default.
DEFAULT_TABLE_STEP_DEG = 15.0
#: Direction step of the ``--plot`` figure [deg].
PLOT_STEP_DEG = 1.0


def _table_step(text: str) -> float:
    value = finite_positive(text)
    if value > 90.0:
        raise argparse.ArgumentTypeError(f'must be at most 90 deg, got {text!r}')
    return value


def add_parser(commands) -> argparse.ArgumentParser:
    """Register ``ssl_omni envelope`` in the subparsers ``commands`` of ``ssl_omni``."""
    parser = commands.add_parser(
        'envelope', help='print the acceleration and speed limits in every direction',
        description='Largest acceleration from rest (motor.max_current) and top speed '
                    '(supply voltage) in every direction of travel and for rotation, from '
                    'the model; with --mu also the floor friction limit.')
    parser.add_argument('--config', required=True, metavar='FILE', help='ROS 2 params file')
    parser.add_argument('--mu', type=finite_positive, metavar='MU',
                        help='floor friction coefficient: add the floor limit (e.g. 0.8)')
    parser.add_argument('--load-share', choices=LOAD_SHARES, default='transfer',
                        help="normal load per wheel: 'equal' m g / n, 'static' (statics of "
                             "the layout and robot.com_offset) or 'transfer' (static plus the "
                             'load transfer of the acceleration, floor.cm_height; default)')
    parser.add_argument('--step', type=_table_step, default=DEFAULT_TABLE_STEP_DEG,
                        metavar='DEG', help='direction step of the table and JSON '
                                            f'(default {DEFAULT_TABLE_STEP_DEG:g} deg)')
    parser.add_argument('--plot', type=writable_png, metavar='OUT.png',
                        help=f'also write a polar plot (every {PLOT_STEP_DEG:g} deg)')
    parser.add_argument('--json', action='store_true', help='print one JSON object')
    parser.set_defaults(handler=run_envelope_command)
    return parser


def run_envelope_command(arguments: argparse.Namespace) -> int:
    """Run ``ssl_omni envelope``: print the table (or JSON), write the plot; return 0."""
    _, params = CONTROLLER_SCHEMA.load(arguments.config)
    step = math.radians(arguments.step)
    angles = np.arange(0.0, 2.0 * math.pi - 1e-9, step)
    envelope = compute_envelope(params, mu=arguments.mu, directions=angles,
                                load_share=arguments.load_share)
    if arguments.plot:
        fine = compute_envelope(params, mu=arguments.mu,
                                directions=int(round(360.0 / PLOT_STEP_DEG)),
                                load_share=arguments.load_share)
        try:
            write_envelope_plot(fine, params, arguments.config, arguments.plot)
        except OSError as error:
            raise ValueError(f'argument --plot: cannot write {arguments.plot!r} '
                             f'({error.strerror or error})') from None
    if arguments.json:
        figures = envelope_json(envelope, params, arguments.config)
        figures['plot'] = arguments.plot
        json.dump(figures, sys.stdout)
        sys.stdout.write('\n')
    else:
        print(format_envelope(envelope, params, arguments.config))
        if arguments.plot:
            print(f'plot: {arguments.plot}')
    return 0
