"""
``ssl_omni firmware``: the designed wheel-speed loop as C99 for the robot's microcontroller.

``ssl_omni firmware --config FILE [--mode lqr|siso] [--numeric float32|q31|q15] [--out DIR]
[--prefix omni_]`` writes ``<prefix>controller.h`` and ``<prefix>controller.c``
(:func:`~ssl_omni_control.control.firmware.generate_firmware`): one step of the law of
:class:`~ssl_omni_control.control.controller.OmniController`, with the design's gains as
``const`` tables and the cost of a step in the header. ``--cost`` prints that cost for SISO
and the LQR (delay steps 0 to 4) side by side instead. The configuration is read with
:data:`~ssl_omni_control.control.schema.CONTROLLER_SCHEMA` (the robot's sections and
``controller``); a design that does not fit the fixed-point format is refused with one line
naming the table and the range.
"""

import argparse
import os
import sys
import tempfile

from ssl_omni_control.control.controller import prepare_setup
from ssl_omni_control.control.firmware import (check_prefix, cost_columns, DEFAULT_PREFIX,
                                               format_cost_table, generate_firmware, NUMERICS,
                                               quantisation_bound)
from ssl_omni_control.control.schema import CONTROLLER_SCHEMA
from ssl_omni_control.model.dynamics import OmniModel


def _prefix(text: str) -> str:
    try:
        return check_prefix(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def add_parser(commands) -> argparse.ArgumentParser:
    """Register ``ssl_omni firmware`` in the subparsers ``commands`` of ``ssl_omni``."""
    parser = commands.add_parser(
        'firmware', help='write the wheel-speed loop as C99 for the robot (float32, q31, q15)',
        description='Write one control step of the designed wheel-speed loop as a C99 header '
                    'and source, with the gains as const tables and the cost of a step; '
                    'or, with --cost, print that cost for SISO and LQR side by side.')
    parser.add_argument('--config', required=True, metavar='FILE', help='ROS 2 params file')
    parser.add_argument('--mode', choices=('lqr', 'siso'),
                        help='design to export (default: controller.mode of the file)')
    parser.add_argument('--numeric', choices=NUMERICS, default='float32',
                        help='number format: float32 (single precision, as on a Cortex-M4F), '
                             'q31 or q15 fixed point (default float32)')
    parser.add_argument('--out', default='.', metavar='DIR',
                        help='existing directory to write the two files into (default .)')
    parser.add_argument('--prefix', type=_prefix, default=DEFAULT_PREFIX,
                        help=f'start of every C identifier (default {DEFAULT_PREFIX})')
    parser.add_argument('--cost', action='store_true',
                        help='print the cost of one step for SISO and LQR (delay steps 0 to 4) '
                             'in --numeric, and write nothing')
    parser.set_defaults(handler=run_firmware_command)
    return parser


def _check_folder(path: str) -> None:
    """Raise ValueError unless ``path`` is a directory a file can be written into."""
    if not os.path.isdir(path):
        raise ValueError(f'argument --out: must be an existing directory, got {path!r}')
    try:
        with tempfile.NamedTemporaryFile(dir=path, prefix='.ssl_omni_'):
            pass
    except OSError as error:
        raise ValueError(f'argument --out: must be writable ({error.strerror}): '
                         f'{path!r}') from None


def run_firmware_command(arguments: argparse.Namespace) -> int:
    """Run ``ssl_omni firmware``: write the files (or print the cost table); return 0."""
    if not arguments.cost:
        _check_folder(arguments.out)
    overrides = {'controller.mode': arguments.mode} if arguments.mode else None
    _, params = CONTROLLER_SCHEMA.load(arguments.config, overrides)
    model = OmniModel(params)
    if arguments.cost:
        title = (f'Cost of one control step of {arguments.config} ({model.wheel_count} wheels, '
                 f'{params.controller.rate_hz:g} Hz), {arguments.numeric}')
        print(format_cost_table(cost_columns(params, model, arguments.numeric), title=title))
        return 0
    setup = prepare_setup(params, model)
    code = generate_firmware(setup, model, numeric=arguments.numeric, prefix=arguments.prefix,
                             source=arguments.config)
    try:
        paths = code.write(arguments.out)
    except OSError as error:
        raise ValueError(f'argument --out: cannot write into {arguments.out!r} '
                         f'({error.strerror or error})') from None
    law, worst = code.law, code.cost.worst()
    print(f'wrote {paths[0]} and {paths[1]}: {law.mode}, {law.wheel_count} wheels, '
          f'{law.delay_steps} delay steps, {code.numeric.name}')
    print(f'one step: {worst["multiply-accumulates"]} multiply-accumulates, '
          f'{worst["additions"]} additions, {worst["comparisons"]} comparisons, '
          f'{worst["divisions or square roots"]} division; {code.cost.state_bytes} bytes of '
          f'state, {code.cost.table_bytes} bytes of tables')
    if code.scaling is not None:
        bound = quantisation_bound(law, code.scaling)
        print(f'quantisation: within {bound.unsaturated:.3g} A of the float64 law from the '
              f'same state ({bound.saturated:.3g} A while the limit acts), for any input')
    sys.stdout.flush()
    return 0
