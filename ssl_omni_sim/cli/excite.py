"""
``ssl_omni excite``: a scenario file that excites every parameter ``ssl_omni identify`` fits.

The scenario (:mod:`ssl_omni_sim.studies.excite`) is written in the format ``ssl_omni run
--scenario FILE`` reads, to ``--out`` or to stdout.
"""

import argparse
import sys

from ssl_omni_sim.cli.args import check_output, finite_positive
from ssl_omni_sim.studies.config import load_config
from ssl_omni_sim.studies.excite import excite_scenario, scenario_yaml


def _command_excite(arguments: argparse.Namespace) -> int:
    check_output('--out', arguments.out, '.yaml')
    _, params = load_config(arguments.config, node_name='omni_controller')
    scenario = excite_scenario(params, seconds=arguments.seconds, seed=arguments.seed)
    text = scenario_yaml(scenario, params, seed=arguments.seed, config=arguments.config)
    if arguments.out:
        with open(arguments.out, 'w', encoding='utf-8') as stream:
            stream.write(text)
        print(f'scenario: {arguments.out} ({len(scenario.times)} segments, '
              f'{scenario.duration:g} s)', file=sys.stderr)
    else:
        sys.stdout.write(text)
    return 0


def add_parser(commands) -> None:
    """Register ``ssl_omni excite``."""
    parser = commands.add_parser(
        'excite', help='write an excitation scenario for ssl_omni identify',
        description='Multisines on v, v_n and omega within the controller limits and the '
                    'floor, with coast-down segments; the format ssl_omni run --scenario '
                    'reads (or a real robot its cmd_vel).')
    parser.add_argument('--config', required=True, metavar='FILE', help='ROS 2 params file')
    parser.add_argument('--seconds', type=finite_positive, default=20.0, metavar='S',
                        help='duration (default 20 s)')
    parser.add_argument('--seed', type=int, default=0, metavar='N',
                        help='seed of the phases (default 0)')
    parser.add_argument('--out', metavar='FILE.yaml', help='write the scenario there '
                        '(default: stdout)')
    parser.set_defaults(handler=_command_excite)
