"""
``ssl_omni identify``: the robot's parameters from an MCAP recording of its wheel states.

Reads ``--wheel-states-topic`` (sensor_msgs/JointState: velocity [rad/s], effort = applied
current [A]) of a recording as ``ssl_omni run --record`` or ``ros2 bag record -s mcap``
writes it, fits eq. (21) with the velocity-product term and dry friction
(:mod:`ssl_omni_sim.studies.identify`) and, with ``--ground-truth-topic`` (nav_msgs/Odometry)
in the recording and wheels that slid, ``floor.mu`` (:mod:`.identify_floor`); prints the
estimates with their 95 % intervals, the fit and a validation on the last 30 % (or one JSON
object), and writes the params file (``--out``) and the plot (``--plot``). Bad input: exit
code 2 and one line.
"""

import argparse
import json
import sys

from ssl_omni_sim.cli.args import check_output
from ssl_omni_sim.studies.config import load_config
from ssl_omni_sim.studies.identify import ESTIMATORS, identify, MODELS
from ssl_omni_sim.studies.identify_report import (format_identification, identification_json,
                                                  params_file_text, plot_identification)
from ssl_omni_sim.studies.recordings import read_mcap


def _joint_names(arguments: argparse.Namespace, count: int):
    names = arguments.joint_names or [f'wheel_{index + 1}' for index in range(count)]
    if len(names) != count:
        raise ValueError(f'argument --joint-names: {len(names)} names for the {count} wheels '
                         'of the config')
    if len(set(names)) != len(names):
        raise ValueError('argument --joint-names: each name may be given once')
    return names


def _command_identify(arguments: argparse.Namespace) -> int:
    check_output('--out', arguments.out, '.yaml')
    check_output('--plot', arguments.plot, '.png')
    _, params = load_config(arguments.config, node_name='omni_controller')
    names = _joint_names(arguments, params.robot.wheel_count)
    recording = read_mcap(arguments.recording, topic=arguments.wheel_states_topic,
                          joint_names=names, truth_topic=arguments.ground_truth_topic or None)
    result = identify(params, recording, estimator=arguments.estimator, model=arguments.model)
    if arguments.out:
        with open(arguments.out, 'w', encoding='utf-8') as stream:
            stream.write(params_file_text(result, arguments.config))
    if arguments.plot:
        plot_identification(result, arguments.plot)
    if arguments.json:
        json.dump(identification_json(result), sys.stdout)
        sys.stdout.write('\n')
    else:
        print(format_identification(result))
        if arguments.out:
            print(f'  params file: {arguments.out}')
        if arguments.plot:
            print(f'  plot: {arguments.plot}')
    return 0


def add_parser(commands) -> None:
    """Register ``ssl_omni identify``."""
    parser = commands.add_parser(
        'identify', help="the robot's parameters from an MCAP recording of its wheel states",
        description='Least squares on the integrated equation error of eq. (21) with the '
                    'velocity-product term and dry friction; 95 % intervals; validation on '
                    'the last 30 % of the recording.')
    parser.add_argument('--recording', required=True, metavar='FILE.mcap',
                        help='MCAP recording (ROS 2 message encoding)')
    parser.add_argument('--config', required=True, metavar='FILE',
                        help='ROS 2 params file: the layout, K, N, eta and the starting values')
    parser.add_argument('--out', metavar='FILE.yaml', help='write the identified params file')
    parser.add_argument('--plot', metavar='PNG', help='write the fit and interval plot')
    parser.add_argument('--json', action='store_true', help='print one JSON object')
    parser.add_argument('--wheel-states-topic', default='/wheel_states', metavar='TOPIC',
                        help='sensor_msgs/JointState topic (default /wheel_states)')
    parser.add_argument('--ground-truth-topic', default='/ground_truth', metavar='TOPIC',
                        help="nav_msgs/Odometry of the body's true twist in base_link, used "
                             'when the recording has it: the slip, floor.mu, and the samples '
                             "eq. (21) leaves out (default /ground_truth; '' ignores it)")
    parser.add_argument('--joint-names', nargs='+', metavar='NAME',
                        help='joint names in wheel order (default wheel_1 .. wheel_n)')
    parser.add_argument('--estimator', choices=ESTIMATORS, default='auto',
                        help='least squares, instrumental variables (unbiased under speed '
                             'noise, wider intervals), or auto: instrumental when the Hausman '
                             'test finds least squares biased (default)')
    parser.add_argument('--model', choices=MODELS, default='auto',
                        help='e3: eq. (21) with the velocity product of MODEL_NOTES E3 (a real '
                             "robot's physics); eq21: without it (the seed plant); auto: both, "
                             'the smaller residual kept (default)')
    parser.set_defaults(handler=_command_identify)
