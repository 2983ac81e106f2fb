"""
The ``ssl_omni`` command line: thin over the model, control and simulation modules.

Subcommands:

- ``ssl_omni model --config FILE [--json] [--rate HZ]``: the robot's matrices.
- ``ssl_omni gains --config FILE [--mode lqr|siso] [--json]``: the designed gains.
- ``run``, ``compare``, ``envelope``, ``sweep``, ``firmware``: the tools of the simulator, the
  studies and the firmware export, each in its module of this package
  (``ssl_omni_sim.cli.run`` ...), registered by its ``add_parser``.

Every invalid input ends with exit code 2 and one line on stderr, before any work starts.
"""

import argparse
import json
import math
import sys
from typing import Dict, Optional, Sequence

import numpy as np

from ssl_omni_control.control.controller import design_loop
from ssl_omni_control.control.schema import CONTROLLER_SCHEMA
from ssl_omni_control.model.coupling import coupling_figures
from ssl_omni_control.model.dynamics import OmniModel
from ssl_omni_control.model.params import MODEL_SCHEMA
from ssl_omni_control.model.schema import ConfigError
from ssl_omni_sim.cli import compare, envelope, excite, firmware, identify, run, sweep
from ssl_omni_sim.cli import montecarlo  # batch increment (issue 13)
from ssl_omni_sim.cli.args import finite_positive

EXIT_USAGE = 2

#: Modules that add a subcommand of their own: each has ``add_parser(commands)``, which
#: registers its parser with ``set_defaults(handler=...)``.
TOOL_MODULES = (run, envelope, compare, sweep, firmware, excite, identify,
                montecarlo)

#: (JSON key, description, unit) of every matrix ``ssl_omni model`` prints, in order.
MODEL_QUANTITIES = (
    ('M', 'wheel matrix, r omega_w = M v_r (eq. 2)', 'rows [1, 1, m]'),
    ('M_pinv', 'pseudo-inverse, v_r = M+ r omega_w (eq. 5)', 'rows [1], [1], [1/m]'),
    ('H_r', 'robot inertia in wheel space (eqs. 12-16)', 'kg*m^2'),
    ('J_eq', 'equivalent motor and wheel inertia N^2 eta J_m + J_w (eq. 20)', 'kg*m^2'),
    ('B_eq', 'equivalent viscous friction N^2 eta B_m + B_w (eq. 20)', 'N*m*s/rad'),
    ('k_j', 'torque per ampere N eta K (eq. 21)', 'N*m/A'),
    ('H_j', 'inertia matrix H_r + J_eq I (eq. 21)', 'kg*m^2'),
    ('C_j', 'damping matrix B_eq I (eq. 21)', 'N*m*s/rad'),
    ('I_d_prime', "inertia one wheel's loop sees, diag(H_j) (eq. 22)", 'kg*m^2'),
    ('H_v', 'inertia matrix of the voltage model, = H_j (eq. 25)', 'kg*m^2'),
    ('C_v', 'damping with back-EMF (B_eq + N^2 eta K^2/R) I (eq. 25, E2)', 'N*m*s/rad'),
    ('k_v', 'torque per volt N eta K / R (eq. 25)', 'N*m/V'),
    ('A_current', 'state matrix, current input (eq. 26)', '1/s'),
    ('B_current', 'input matrix, current input (eq. 26)', 'rad/s^2 per A'),
    ('A_voltage', 'state matrix, voltage input (eq. 26)', '1/s'),
    ('B_voltage', 'input matrix, voltage input (eq. 26)', 'rad/s^2 per V'),
)

DISCRETE_QUANTITIES = (
    ('A_d_current', 'exact ZOH state matrix, current input', '1'),
    ('B_d_current', 'exact ZOH input matrix, current input', 'rad/s per A'),
    ('A_d_voltage', 'exact ZOH state matrix, voltage input', '1'),
    ('B_d_voltage', 'exact ZOH input matrix, voltage input', 'rad/s per V'),
)


class UsageError(Exception):
    """A command-line argument that is wrong; ends the command with exit code 2."""


class _Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line and exit code 2."""

    def error(self, message):
        raise UsageError(message)


def model_figures(model: OmniModel, *, rate_hz: Optional[float] = None,
                  bandwidth_hz: float = 20.0) -> Dict[str, object]:
    """Return every quantity ``ssl_omni model --json`` prints, as JSON-ready values."""
    figures: Dict[str, object] = {}
    for key, _, _ in MODEL_QUANTITIES:
        value = getattr(model, key)
        figures[key] = value.tolist() if isinstance(value, np.ndarray) else value
    if rate_hz is not None:
        for kind in ('current', 'voltage'):
            state, inputs = model.discretized(rate_hz, input_kind=kind)
            figures[f'A_d_{kind}'] = state.tolist()
            figures[f'B_d_{kind}'] = inputs.tolist()
        figures['rate_hz'] = rate_hz
    figures['coupling'] = coupling_figures(model, bandwidth_hz=bandwidth_hz).as_dict()
    figures['null_projector'] = model.null_projector.tolist()
    return figures


def _format_quantity(name: str, description: str, unit: str, value) -> str:
    if isinstance(value, float):
        return f'{name} = {value:.6g} [{unit}]  {description}'
    text = np.array2string(np.asarray(value), precision=5, suppress_small=False,
                           max_line_width=99, formatter={'float_kind': '{: .5e}'.format})
    return f'{name} [{unit}]  {description}\n{text}'


def _print_model(model: OmniModel, figures: Dict[str, object], config: str) -> None:
    robot = model.params.robot
    angles = ', '.join(f'{math.degrees(a):g}' for a in robot.wheel_angles)
    print(f'Robot model of {config}: {robot.wheel_count} wheels at alpha = [{angles}] deg, '
          f'r = {robot.wheel_radius:g} m, m = {robot.mass:g} kg, I_cm = {robot.inertia:g} kg*m^2')
    print()
    quantities = MODEL_QUANTITIES + (DISCRETE_QUANTITIES if 'rate_hz' in figures else ())
    for key, description, unit in quantities:
        if key.startswith('A_d_'):
            description += f' at {figures["rate_hz"]:g} Hz'
        value = getattr(model, key, None)
        print(_format_quantity(key, description, unit,
                               value if value is not None else figures[key]))
        print()
    coupling = figures['coupling']
    print('Coupling (report §6):')
    print(f'  largest off-diagonal H_j[i,k]/H_j[i,i]: {coupling["max_inertia_ratio"]:.3f}')
    print('  inertia each mode has, relative to the one a per-wheel loop assumes:')
    for name, corrected, motor_only in zip(coupling['modes'],
                                           coupling['relative_mode_inertia_corrected'],
                                           coupling['relative_mode_inertia_motor_only']):
        print(f"    {name:34s} {corrected:7.3f} of I'_d   {motor_only:7.3f} of J_eq")
    band = coupling['frequencies_hz'][-1]
    print(f'  relative gain array, largest |RGA - I| up to {band:g} Hz: '
          f'{coupling["rga_max_deviation"]:.3f}')
    print(f'  condition number of G(jw) up to {band:g} Hz: '
          f'{min(coupling["condition_numbers"]):.2f} to {max(coupling["condition_numbers"]):.2f}')
    print(f'  verdict: {coupling["verdict"]} coupling')
    print(f'  top wheel speed the supply allows (no load): {model.free_speed_limit():.1f} rad/s')


def _command_model(arguments: argparse.Namespace) -> int:
    model = OmniModel(MODEL_SCHEMA.load(arguments.config)[1])
    figures = model_figures(model, rate_hz=arguments.rate, bandwidth_hz=arguments.bandwidth)
    if arguments.json:
        json.dump(figures, sys.stdout)
        sys.stdout.write('\n')
    else:
        _print_model(model, figures, arguments.config)
    return 0


def _matrix_text(value) -> str:
    return np.array2string(np.asarray(value), precision=6, max_line_width=99,
                           formatter={'float_kind': '{: .6e}'.format})


def _print_poles(title: str, poles: Dict[str, list]) -> None:
    print(title)
    for real, imag, magnitude, frequency in zip(poles['discrete_real'], poles['discrete_imag'],
                                                poles['magnitude'],
                                                poles['natural_frequency_hz']):
        print(f'  z = {real: .6f} {imag:+.6f}j   |z| = {magnitude:.6f}   '
              f'{frequency:8.2f} Hz')


def _print_gains(gains, params) -> None:
    details = gains.details
    rate = params.controller.rate_hz
    if gains.mode == 'siso':
        print(f"SISO PI per wheel ({details['source']}, inertia: {details['inertia']}, "
              f"{details['bandwidth_hz']:g} Hz, damping {details['damping']:g}) at {rate:g} Hz")
        print('  law: j = j_ff + Kp e + Ki z,  e = omega_ref - omega [rad/s],  '
              'z += T e [rad]')
        rows = zip(details['kp'], details['ki'], details['design_inertia'])
        for wheel, (kp, ki, inertia) in enumerate(rows, start=1):
            print(f'  wheel {wheel}: Kp = {kp:.6g} A*s/rad   Ki = {ki:.6g} A/rad   '
                  f'(designed for {inertia:.4e} kg*m^2)')
        poles = ', '.join(f'{real:.2f}{imag:+.2f}j'
                          for real, imag in details['design_poles_continuous'])
        print(f'  design poles of each wheel alone: s = {poles} rad/s')
        _print_poles('Closed-loop poles of these loops on the coupled model (21):',
                     details['closed_loop_poles_coupled'])
        return
    print(f'Discrete LQR with integral action at {rate:g} Hz; {details["sign_convention"]}')
    print('K_speed [A*s/rad]'), print(_matrix_text(details['K_speed']))
    print('K_integral [A/rad]'), print(_matrix_text(details['K_integral']))
    if details['delay_steps']:
        print(f"K_delay [1] on the last {details['delay_steps']} commands (newest first)")
        print(_matrix_text(details['K_delay']))
    count = len(details['K_speed'])
    print('Design model A_aug (states: ' + ', '.join(details['states']) + ')')
    print(_matrix_text(details['A']))
    print('B_aug')
    print(_matrix_text(details['B']))
    lqr = params.controller.lqr
    print(f'Q = diag({lqr.q_speed:g} x {count}, {lqr.q_integral:g} x {count}),  '
          f'R = {lqr.r_current:g} I')
    _print_poles('Closed-loop poles:', details['closed_loop_poles'])


def _command_gains(arguments: argparse.Namespace) -> int:
    _, params = CONTROLLER_SCHEMA.load(
        arguments.config, {'controller.mode': arguments.mode} if arguments.mode else None)
    gains = design_loop(params, OmniModel(params))
    if arguments.json:
        json.dump({'mode': gains.mode, 'rate_hz': params.controller.rate_hz,
                   gains.mode: gains.details}, sys.stdout)
        sys.stdout.write('\n')
    else:
        _print_gains(gains, params)
    return 0


def build_parser() -> argparse.ArgumentParser:
    """Return the parser of ``ssl_omni`` and its subcommands."""
    parser = _Parser(prog='ssl_omni', description=__doc__.strip().splitlines()[0])
    commands = parser.add_subparsers(dest='command', metavar='COMMAND', parser_class=_Parser)
    commands.required = True
    model = commands.add_parser('model', help="print the robot's matrices (report eqs. 1-26)")
    model.add_argument('--config', required=True, metavar='FILE', help='ROS 2 params file')
    model.add_argument('--json', action='store_true', help='print one JSON object')
    model.add_argument('--rate', type=finite_positive, metavar='HZ',
                       help='also print the exact zero-order-hold model at this rate')
    model.add_argument('--bandwidth', type=finite_positive, default=20.0, metavar='HZ',
                       help='upper frequency of the coupling figures (default 20 Hz)')
    model.set_defaults(handler=_command_model)
    gains = commands.add_parser('gains', help='print the designed wheel-speed loop gains')
    gains.add_argument('--config', required=True, metavar='FILE', help='ROS 2 params file')
    gains.add_argument('--mode', choices=('lqr', 'siso'),
                       help='design to print (default: controller.mode of the file)')
    gains.add_argument('--json', action='store_true', help='print one JSON object')
    gains.set_defaults(handler=_command_gains)
    for module in TOOL_MODULES:
        module.add_parser(commands)
    return parser


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Run ``ssl_omni``; return its exit code (2 for any invalid input)."""
    parser = build_parser()
    try:
        arguments = parser.parse_args(argv)
        return arguments.handler(arguments)
    except (UsageError, ConfigError, ValueError) as error:
        print(f'ssl_omni: error: {error}', file=sys.stderr)
        return EXIT_USAGE
    except BrokenPipeError:
        return 0


if __name__ == '__main__':
    sys.exit(main())
