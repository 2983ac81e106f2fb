"""
``ssl_omni run``: the controller and plant nodes in closed loop over DDS, with a report.

Checks the arguments and both nodes' configurations (each node reads ``/**`` and its own
block of the file, as with ``--params-file``) before anything starts, runs
:func:`ssl_omni_sim.ros.run.run_nodes` in a ROS domain of its own and prints the report of
:func:`ssl_omni_sim.studies.report.analyse` (or its JSON), with an optional plot and MCAP
recording. A run that stalls or loses messages ends with exit code 1. A real-time run also
reports how well the loop kept its pace (:class:`~ssl_omni_sim.ros.run.LoopPace`), and warns
when it fell behind real time.
"""

import argparse
import json
import os
import sys
import time
from typing import Optional

from ssl_omni_control.model.schema import ConfigError
from ssl_omni_sim.cli.args import check_output
from ssl_omni_sim.grsim.paths import format_path_report
from ssl_omni_sim.grsim.schema import GRSIM_SCHEMA
from ssl_omni_sim.ros.grsim_bridge import BridgeInRun
from ssl_omni_sim.ros.run import (LoopPace, MIN_PACE_FRACTION, REALTIME_STEPS_PER_COMMAND,
                                  run_domain, run_nodes)
from ssl_omni_sim.studies.config import load_config
from ssl_omni_sim.studies.report import analyse, format_report
from ssl_omni_sim.studies.scenarios import get_scenario, require_control_steps, ScenarioError


def _command_run(arguments: argparse.Namespace) -> int:
    check_output('--plot', arguments.plot, '.png')
    check_output('--record', arguments.record, '.mcap')
    try:
        scenario = get_scenario(arguments.scenario, seed=arguments.seed)
    except ScenarioError as error:
        raise ConfigError('--scenario', str(error)) from None
    # Each node reads /** and its own block, as with --params-file.
    flat, params = load_config(arguments.config,
                               {'controller.mode': arguments.mode} if arguments.mode else None,
                               node_name='omni_controller')
    plant_flat, plant_params = load_config(arguments.plant_config or arguments.config,
                                           node_name='omni_plant')
    try:
        require_control_steps(scenario, params.controller.rate_hz)
    except ScenarioError as error:
        raise ConfigError('--scenario', str(error)) from None
    if not (arguments.realtime or arguments.grsim) and \
            plant_params.plant.rate_hz != params.controller.rate_hz:
        # In lockstep the plant takes one step per command.
        raise ConfigError('plant.rate_hz', 'must equal controller.rate_hz '
                          f'({params.controller.rate_hz:g} Hz) in a lockstep run; --realtime '
                          'runs them at different rates', plant_params.plant.rate_hz)
    bridge = _grsim_bridge(arguments, flat)              # --grsim (issue 14)
    realtime = arguments.realtime or bridge is not None  # grSim has no lockstep
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    domain = run_domain(arguments.domain_id)
    started = time.monotonic()
    paces = []
    # grSim moves its robot on the wall clock: with it the plant may not wait for commands.
    steps_per_command = 0 if bridge is not None else REALTIME_STEPS_PER_COMMAND
    try:
        record = run_nodes(params, flat, scenario, realtime=realtime,
                           plant_flat=plant_flat, record=arguments.record, domain_id=domain,
                           extra_nodes=bridge, on_pace=paces.append,
                           steps_per_command=steps_per_command)
    except RuntimeError as error:   # the run stalled or lost messages
        print(f'ssl_omni run: error: {error}', file=sys.stderr)
        return 1
    elapsed = time.monotonic() - started
    report = analyse(record, scenario)
    paths = bridge.node.paths.report() if bridge is not None else None
    pace = paces[0] if paces else None
    if arguments.json:
        json.dump({**report.as_dict(), **({'grsim': paths.as_dict()} if paths else {}),
                   **({'realtime': pace.as_dict()} if pace else {})}, sys.stdout)
        sys.stdout.write('\n')
    else:
        print(format_report(report))
        if paths is not None:
            print(format_path_report(paths))
        if pace is not None:
            print(format_pace(pace))
        print(f'  ({"real time" if realtime else "lockstep over DDS"} in ROS '
              f'domain {domain}: {elapsed:.1f} s wall for '
              f'{scenario.duration:g} s simulated)')
    if pace is not None and not pace.kept_pace:
        print(pace_warning(pace, steps_per_command), file=sys.stderr)
    if arguments.plot:
        from ssl_omni_sim.studies.plots import plot_run
        plot_run(record, scenario, arguments.plot, title=f'{arguments.config}: {scenario.name}, '
                 f'{record.mode}')
        print(f'  plot: {arguments.plot}', file=sys.stderr)
    if arguments.record:
        print(f'  recording: {arguments.record}', file=sys.stderr)
    return 0


def format_pace(pace: LoopPace) -> str:
    """Return the lines of a real-time run's pace."""
    return (f'  loop pace: plant {pace.real_time_fraction:.3f} of real time ({pace.held_steps} '
            f'steps waiting for a command), {pace.answered_fraction:.1%} of its steps with a '
            f'new command; {pace.fresh_feedback_fraction:.1%} of {pace.control_steps} control '
            f'steps with a new wheel state; executor {pace.executor_rate_hz:.0f} callbacks/s '
            f'({pace.callbacks_per_step:.1f} a plant step)')


def pace_warning(pace: LoopPace, steps_per_command: int) -> str:
    """Return the warning of a real-time run that did not keep its pace."""
    text = (f'ssl_omni run: warning: the loop did not keep its pace (plant '
            f'{pace.real_time_fraction:.2f} of real time, a new command for '
            f'{pace.answered_fraction:.0%} of its steps; below {MIN_PACE_FRACTION:g}): the one '
            f'executor of the run served {pace.executor_rate_hz:.0f} callbacks/s, '
            f'{pace.callbacks_per_step:.1f} a plant step; ')
    if steps_per_command:
        return text + (f'the plant waited rather than run a command for more than '
                       f"{steps_per_command} steps, so the tracking is the loop's and the "
                       "timing this machine's")
    return text + ('the plant ran on the wall clock (grSim), and the controller did not answer '
                   'each step: the figures show this machine, not the controller')


def _grsim_bridge(arguments: argparse.Namespace, flat) -> Optional[BridgeInRun]:
    """Return the bridge of ``--grsim`` (its grsim.* checked now), or None without it."""
    if not arguments.grsim:
        return None
    overrides = {name: value for name, value in flat.items() if name.startswith('grsim.')}
    if arguments.grsim_address is not None:
        overrides['grsim.address'] = arguments.grsim_address
    GRSIM_SCHEMA.build(overrides).grsim      # raises ConfigError: one line, exit 2
    return BridgeInRun(overrides)


def add_parser(commands) -> None:
    """Register ``ssl_omni run``."""
    parser = commands.add_parser(
        'run', help='run the controller and plant nodes in closed loop over DDS')
    parser.add_argument('--config', required=True, metavar='FILE', help='ROS 2 params file')
    parser.add_argument('--scenario', default='step', metavar='NAME',
                        help='step, square, circle, spin_drive, random, or a .yaml file')
    parser.add_argument('--seed', type=int, default=0, help='seed of the random scenario')
    parser.add_argument('--mode', choices=('lqr', 'siso'), help='override controller.mode')
    parser.add_argument('--plant-config', metavar='FILE',
                        help='other robot values for the plant (robustness to model error)')
    parser.add_argument('--plot', metavar='PNG', help='write a plot of the run')
    parser.add_argument('--record', metavar='MCAP', help='record every topic to an MCAP file')
    parser.add_argument('--realtime', action='store_true',
                        help='pace to the wall clock instead of lockstep')
    parser.add_argument('--json', action='store_true', help='print the report as JSON')
    parser.add_argument('--grsim', action='store_true',
                        help='also drive a robot in grSim from the plant (omni_grsim_bridge, '
                        "the config's grsim.*); implies --realtime")
    parser.add_argument('--grsim-address', metavar='HOST',
                        help="grSim's host (overrides grsim.address)")
    parser.add_argument('--domain-id', type=_domain_id, metavar='N',
                        help='ROS domain of the run (default: one of its own, so that no '
                        'other node hears it)')
    parser.set_defaults(handler=_command_run)


def _domain_id(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = -1
    if not 0 <= value <= 232:
        raise argparse.ArgumentTypeError(f'must be a ROS domain id in [0, 232] (got {text!r})')
    return value
