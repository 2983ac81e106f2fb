"""
``ssl_omni compare``: SISO (motor-only, inertia-corrected) against LQR, the study of §6.

The study is :mod:`ssl_omni_sim.studies.compare`: every run is planned and validated
(:func:`~ssl_omni_sim.studies.compare.plan_study`) before the engine starts ``--jobs`` worker
processes (``--engine``: the batched core where it takes the runs, one stderr line naming what
ran on the single-robot runner and why); then the table, the coupling and the recommendation
are printed (or one JSON object), and the plot written to ``--plot``.
"""

import argparse
import json
import os
import sys
from typing import Dict, Optional, Sequence

from ssl_omni_sim.cli.args import (check_output, integer_at_least, positive_int, progress_bar,
                                   range_argument)
from ssl_omni_sim.studies.compare import (coupling_summary, DEFAULT_LQR_DELAY_STEPS,
                                          DEFAULT_PLANT_MODEL, DEFAULT_SCENARIOS,
                                          FEEDFORWARD_CHOICES, format_study, plan_study,
                                          plot_study, recommend, run_study, Setting,
                                          setting_text, study_json, study_outcomes)
from ssl_omni_sim.studies.config import load_config, STUDY_SCHEMA
from ssl_omni_sim.studies.engine import engine_note, ENGINES
from ssl_omni_sim.studies.scenarios import get_scenario, Scenario
from ssl_omni_sim.studies.sweep import DEFAULT_POINTS


def load_scenarios(names: Sequence[str], seed: Optional[int]) -> Dict[str, Scenario]:
    """Return the scenarios by the names given (each once); raise ScenarioError if unknown."""
    if len(set(names)) != len(names):
        raise ValueError('argument --scenarios: each scenario may be listed once')
    return {name: get_scenario(name, seed=seed) for name in names}


def run_compare_command(arguments: argparse.Namespace) -> int:
    """Run ``ssl_omni compare``: check everything, run the study, print and plot it."""
    check_output('--plot', arguments.plot, '.png')
    if arguments.vary is not None and arguments.vary.step is None and arguments.points < 2:
        raise ValueError('argument --points: must be at least 2')
    base, _ = load_config(arguments.config)
    scenarios = load_scenarios(arguments.scenarios, arguments.seed)
    setting = Setting(arguments.plant_model, arguments.lqr_delay_steps)
    plan = plan_study(base, scenarios, conditions=FEEDFORWARD_CHOICES[arguments.feedforward],
                      setting=setting, vary=arguments.vary, points=arguments.points,
                      source=arguments.config)
    with progress_bar(len(plan.tasks), 'compare', arguments.quiet) as bar:
        study = run_study(plan, jobs=arguments.jobs, progress=bar.update,
                          engine=arguments.engine)
    note = engine_note(study_outcomes(study))
    if note:
        print(f'ssl_omni compare: {note}', file=sys.stderr)
    coupling = coupling_summary(study[0].coupling)
    recommendation = recommend(study[0].summary, coupling,
                               [scenario.name for scenario in scenarios.values()])
    if arguments.plot:
        plot_study(arguments.plot, study, scenarios, recommendation, vary=arguments.vary,
                   title=f'ssl_omni compare {os.path.basename(arguments.config)}: '
                         f'plant.model {setting.plant_model}, LQR delay_steps '
                         f'{setting.lqr_delay_steps}, designed gains')
    if arguments.json:
        json.dump(study_json(study, scenarios, recommendation, config=arguments.config,
                             setting=setting, vary=arguments.vary, plot=arguments.plot),
                  sys.stdout)
        sys.stdout.write('\n')
    else:
        print(format_study(study, scenarios, recommendation, config=arguments.config,
                           setting=setting_text(setting, base), vary=arguments.vary))
        if arguments.plot:
            print(f'plot: {arguments.plot}')
    return 0


def add_parser(commands) -> argparse.ArgumentParser:
    """Register ``ssl_omni compare`` in the subparsers ``commands`` of ``ssl_omni``."""
    parser = commands.add_parser(
        'compare', help='SISO (motor-only, inertia-corrected) against LQR: the study of §6',
        description='Runs SISO with motor-only inertia, inertia-corrected SISO and LQR over '
                    'the scenarios on a rigid-body plant, with the feedforward off (the loop '
                    'alone) and on; prints one table, the coupling figures and a '
                    'recommendation.')
    parser.add_argument('--config', required=True, metavar='FILE', help='ROS 2 params file')
    parser.add_argument('--scenarios', nargs='+', default=list(DEFAULT_SCENARIOS),
                        metavar='NAME', help='built-in scenarios or .yaml files (default: '
                                             + ' '.join(DEFAULT_SCENARIOS) + ')')
    parser.add_argument('--seed', type=int, default=None, metavar='N',
                        help='seed of the random scenario (default 0)')
    parser.add_argument('--feedforward', choices=tuple(FEEDFORWARD_CHOICES), default='both',
                        help='run with the feedforward off (the loop alone), on (deployed) '
                             'or both (default)')
    parser.add_argument('--plant-model', choices=STUDY_SCHEMA.by_name['plant.model'].choices,
                        default=DEFAULT_PLANT_MODEL,
                        help="plant of the study (default rigid_body: not the controllers' "
                             'model; traction: wheels that slip on floor.mu)')
    parser.add_argument('--lqr-delay-steps', type=integer_at_least(0),
                        default=DEFAULT_LQR_DELAY_STEPS, metavar='N',
                        help='loop delay the LQR is designed for (default '
                             f'{DEFAULT_LQR_DELAY_STEPS}: the lockstep loop closes within one '
                             'period)')
    parser.add_argument('--vary', type=range_argument, metavar='NAME=LO:HI[:STEP]',
                        help='repeat the study over a range of one numeric parameter')
    parser.add_argument('--points', type=positive_int, default=DEFAULT_POINTS, metavar='N',
                        help=f'values of --vary without a step (default {DEFAULT_POINTS})')
    parser.add_argument('--plot', metavar='OUT.png', help='write the plot there')
    parser.add_argument('--json', action='store_true', help='print one JSON object')
    parser.add_argument('--jobs', type=positive_int, default=os.cpu_count() or 1, metavar='N',
                        help='worker processes (default: every core, %(default)s)')
    parser.add_argument('--engine', choices=ENGINES, default='auto',
                        help='closed loops on the batched core (batch; auto: not for fewer '
                             'than a few runs of a scenario) or one at a time (single); runs '
                             'the batch refuses (a design the controller refuses) run single, '
                             'said on stderr (default auto)')
    parser.add_argument('--quiet', action='store_true', help='no progress bar')
    parser.set_defaults(handler=run_compare_command)
    return parser
