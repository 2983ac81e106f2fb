"""
What ``ssl_omni identify`` prints, writes and plots: the report, its JSON, the params file.

:func:`params_file_text` writes the configuration's ``/**`` block with the identified values
in place, each commented with its 95 % interval and the recording's name, as a ROS 2 params
file that the nodes (``--params-file``) and :meth:`Schema.load` accept.
"""

import math
import textwrap
from typing import Any, Dict, List, Mapping

from ssl_omni_control.model.schema import read_params_file
from ssl_omni_sim.studies.identify import Identification
import yaml

#: What the data cannot give, said in the report, the JSON and the params file.
NOT_SEPARABLE = ('k_j = N eta K (motor.torque_constant, motor.gear_ratio, '
                 'motor.gear_efficiency) is taken from the config: from currents and speeds '
                 'alone only the parameters divided by k_j are determined, so an error in k_j '
                 'scales every identified inertia and friction by the same factor')


def _json_number(value: float):
    return float(value) if math.isfinite(value) else None


def identification_json(result: Identification) -> Dict[str, Any]:
    """Return the one JSON object of ``--json``, parameters under their params-file names."""
    parameters = {}
    for name, estimate in {**result.parameters, **result.derived}.items():
        low, high = estimate.ci95
        parameters[name] = {
            'estimate': _json_number(estimate.estimate),
            'ci95': [_json_number(low), _json_number(high)],
            'relative_std_error': _json_number(result.relative_errors.get(
                name, estimate.std_error / abs(estimate.estimate)
                if estimate.estimate else math.inf)),
            'std_error': _json_number(estimate.std_error), 'unit': estimate.unit,
            'identifiable': estimate.identifiable, 'config_value': estimate.prior,
        }
        if estimate.reason:
            parameters[name]['reason'] = estimate.reason
    fit = {key: (_json_number(value) if isinstance(value, float) else value)
           for key, value in result.fit.items()}
    return {'recording': result.recording, 'parameters': parameters, 'fit': fit,
            'validation': result.validation, 'not_separable': NOT_SEPARABLE,
            'floor': result.floor.as_dict() if result.floor is not None else {},
            'notes': list(result.notes)}


def _format_value(value: float) -> str:
    return f'{value:.5g}' if math.isfinite(value) else '-'


#: How the report names the two equations of ``identify(model=...)``.
LABELS = {'e3': 'with the velocity product (E3)', 'eq21': 'without it (eq. 21)'}


def format_identification(result: Identification) -> str:
    """Return the text report."""
    fit = result.fit
    equation = ('eq. 21 with E3' if fit.get('model', 'e3') == 'e3'
                else 'eq. 21 without E3, as the seed plant')
    lines = [f'identification from {result.recording} (equation error, {equation}, and dry '
             'friction)']
    lines.append(f'  {"parameter":24s} {"estimate":>12s} {"95 % interval":>27s} '
                 f'{"rel. s.e.":>9s} {"config":>11s}  identifiable')
    for name, estimate in {**result.parameters, **result.derived}.items():
        low, high = estimate.ci95
        relative = result.relative_errors.get(name)
        if relative is None:
            relative = (estimate.std_error / abs(estimate.estimate) if estimate.estimate
                        else math.inf)
        flag = 'yes' if estimate.identifiable else 'NO: ' + estimate.reason
        relative_text = f'{relative:9.2e}' if math.isfinite(relative) else f'{"-":>9s}'
        lines.append(f'  {name:24s} {_format_value(estimate.estimate):>12s} '
                     f'[{_format_value(low):>11s}, {_format_value(high):>11s}] '
                     f'{relative_text} {_format_value(estimate.prior):>11s}  {flag}')
        if name == 'floor.mu':
            lines.append('  combined quantities at the wheel (what the equation holds):')
    residuals = fit.get('model_residuals', {})
    if len(residuals) > 1:
        lines.append('  model: ' + ', '.join(
            f'{LABELS[name]} leaves a residual sum of squares of {value:.3g}'
            for name, value in residuals.items()) + f'; kept {LABELS[fit["model"]]}')
    lines.append(f'  estimator: {fit["estimator"]} (Hausman test of least squares against '
                 f'instrumental variables: p = {fit["hausman_p_value"]:.3g})')
    lines.append(f'  fit: {fit["samples"]} samples ({fit["duplicates"]} duplicates dropped, '
                 f'{fit["gaps"]} gaps), {fit["equations"]} window equations of '
                 f'{fit["window_s"]:g} s, condition number {fit["condition_number"]:.3g}')
    lines.append('       residual RMS per wheel (as current): '
                 + ', '.join(f'{value:.4f}' for value in fit['residual_rms_current_A'])
                 + f' A; fraction of variance explained {fit["fraction_explained"]:.6f}')
    validation = result.validation
    if validation:
        lines.append(f'  validation on the last {validation["samples"]} samples '
                     f'({validation["start_s"]:.2f}-{validation["end_s"]:.2f} s), simulated '
                     'open loop with the recorded currents:')
        lines.append('       prediction RMS error per wheel: '
                     + ', '.join(f'{value:.4f}' for value in validation['rms_error_rad_s'])
                     + ' rad/s (wheel speeds RMS '
                     + ', '.join(f'{value:.2f}' for value in validation['rms_speed_rad_s'])
                     + f'); fraction explained {validation["fraction_explained"]:.5f}'
                     + (' (diverged)' if validation['diverged'] else ''))
    lines.append(f'  not separable: {NOT_SEPARABLE}.')
    lines.extend(_slip_lines(result))
    for note in result.notes:
        lines.append(f'  note: {note}')
    return '\n'.join(lines)


def _slip_lines(result: Identification) -> List[str]:
    """Return what the ground truth did: the samples eq. (21) left out, mu's equations."""
    fit, floor = result.fit, result.floor
    if not fit.get('ground_truth'):
        return ['  no ground truth: the slip is not known, eq. (21) is fitted on every sample '
                '(wrong where the wheels slid) and floor.mu is not identifiable.']
    lines = [f'  slip (ground truth): eq. (21) fitted without the {fit["slip_excluded_samples"]}'
             f' samples where a wheel\'s |s| > {fit["slip_exclusion_m_s"]:g} m/s (it assumes '
             'no slip)']
    if floor is not None:
        if floor.sliding_intervals:
            rms = f'{floor.residual_rms_force:.3g}'
            lines.append(f'       floor.mu from {floor.sliding_intervals} sliding intervals '
                         f'(|s| > {floor.sliding_threshold:g} m/s, largest '
                         f'{floor.max_slip:.3g}) in {floor.equations} window equations, '
                         f'floor.slip_velocity {floor.slip_velocity:g} m/s from the config, '
                         f'residual RMS {rms} N')
        else:
            lines.append(f'       largest |s| {floor.max_slip:.3g} m/s: no wheel slid')
    return lines


def _yaml_float(value: float) -> str:
    """Return ``repr(value)`` as YAML 1.1 reads a float (``7e-06`` would be a string)."""
    text = repr(float(value))
    mantissa, _, exponent = text.partition('e')
    if exponent and '.' not in mantissa:
        text = f'{mantissa}.0e{exponent}'
    return text


def _yaml_value(value: Any) -> str:
    if isinstance(value, float):
        return _yaml_float(value)
    if isinstance(value, (list, tuple)):
        return '[' + ', '.join(_yaml_value(item) for item in value) + ']'
    text = yaml.safe_dump(value, default_flow_style=True).strip()
    return text[:-4].strip() if text.endswith('...') else text


def _nested(flat: Mapping[str, Any]) -> Dict[str, Any]:
    tree: Dict[str, Any] = {}
    for name, value in flat.items():
        node = tree
        parts = name.split('.')
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        node[parts[-1]] = value
    return tree


def identified_flat(result: Identification) -> Dict[str, Any]:
    """Return the identified configuration's robot, motor and wheel values by name."""
    params = result.params
    robot, motor, wheel = params.robot, params.motor, params.wheel
    return {
        'robot.mass': robot.mass, 'robot.inertia': robot.inertia,
        'robot.com_offset': list(robot.com_offset),
        'motor.rotor_inertia': motor.rotor_inertia,
        'motor.viscous_friction': motor.viscous_friction,
        'motor.coulomb_friction': motor.coulomb_friction,
        'wheel.inertia': wheel.inertia, 'wheel.viscous_friction': wheel.viscous_friction,
        'wheel.coulomb_friction': wheel.coulomb_friction,
        **({'floor.mu': params.floor.mu} if result.floor is not None
           and result.floor.identifiable else {}),
    }


def params_file_text(result: Identification, config_path: str) -> str:
    """Return the params file of ``--out`` (see the module docstring)."""
    flat = read_params_file(config_path)
    with open(config_path, encoding='utf-8') as stream:
        document = yaml.safe_load(stream)
    blocks = [name for name in document if name != '/**']
    changed = identified_flat(result)
    comments: Dict[str, str] = {}
    for name, estimate in result.parameters.items():
        key, _, element = name.partition('[')
        low, high = estimate.ci95
        label = {'0]': 'x ', '1]': 'y '}.get(element, '')
        text = (f'{label}95 % CI [{low:.5g}, {high:.5g}]' if estimate.identifiable else
                f'{label}not identifiable, config value kept')
        comments[key] = (comments[key] + ', ' + text if key in comments
                         else f'{result.recording}: {text}')
    for name in ('motor.rotor_inertia', 'motor.viscous_friction', 'motor.coulomb_friction'):
        if changed[name] == flat.get(name, 0.0):
            del changed[name]           # the motor's part as the config has it
        else:
            comments[name] = ("set to 0: the identified equivalent is below the config's "
                              'motor part; the wheel value holds all of it')
    flat.update(changed)
    lines = [f'# Identified by ssl_omni identify from {result.recording}, starting from '
             f'{config_path};',
             '# each identified value is commented with the recording and its 95 % interval.']
    lines += ['# ' + line for line in textwrap.wrap(NOT_SEPARABLE + '.', 90)]
    mu = result.parameters.get('floor.mu')
    if mu is not None and not mu.identifiable:
        lines += ['# ' + line for line in textwrap.wrap(
            f'floor.mu: not identifiable ({mu.reason}).', 90)]
    if blocks:
        lines.append(f'# The node blocks of the config ({", ".join(blocks)}) are not copied.')
    lines += ['/**:', '  ros__parameters:']

    def emit(tree: Mapping[str, Any], prefix: str, indent: int) -> None:
        for key, value in tree.items():
            name = prefix + key
            if isinstance(value, dict):
                lines.append(' ' * indent + f'{key}:')
                emit(value, name + '.', indent + 2)
                continue
            line = ' ' * indent + f'{key}: {_yaml_value(value)}'
            if name in comments:
                line += f'  # {comments[name]}'
            lines.append(line)

    emit(_nested(flat), '', 4)
    return '\n'.join(lines) + '\n'


def plot_identification(result: Identification, path: str) -> None:
    """Write ``--plot``: measured against predicted speeds, residuals, the intervals."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    figure, axes = plt.subplots(3, 1, figsize=(11, 11))
    speeds_axis, residual_axis, interval_axis = axes
    if result.held_out is not None:
        time, measured, predicted = result.held_out
        for wheel in range(measured.shape[1]):
            line, = speeds_axis.plot(time, measured[:, wheel], lw=0.8,
                                     label=f'wheel {wheel + 1} measured')
            speeds_axis.plot(time, predicted[:, wheel], '--', lw=1.0, color=line.get_color(),
                             label=f'wheel {wheel + 1} predicted')
            residual_axis.plot(time, measured[:, wheel] - predicted[:, wheel], lw=0.7,
                               color=line.get_color(), label=f'wheel {wheel + 1}')
    speeds_axis.set_title('held-out data: measured and predicted wheel speeds (open loop on '
                          'the recorded currents)')
    speeds_axis.set_ylabel('rad/s')
    speeds_axis.legend(ncol=4, fontsize=7)
    residual_axis.set_title('prediction error (measured - predicted)')
    residual_axis.set_ylabel('rad/s')
    residual_axis.set_xlabel('time [s]')
    residual_axis.legend(ncol=4, fontsize=7)
    names: List[str] = []
    for row, (name, estimate) in enumerate({**result.parameters, **result.derived}.items()):
        # Against the config's value, or the estimate where the config has 0.
        by_config = bool(estimate.prior)
        reference = abs(estimate.prior) if by_config else abs(estimate.estimate) or 1.0
        low, high = estimate.ci95
        color = 'C0' if estimate.identifiable else 'C3'
        interval_axis.errorbar([estimate.estimate / reference], [row],
                               xerr=[[(estimate.estimate - low) / reference],
                                     [(high - estimate.estimate) / reference]],
                               fmt='o', color=color, capsize=3)
        interval_axis.plot([estimate.prior / reference], [row], 'kx')
        names.append(name + (' / config' if by_config else ' / |estimate|'))
    interval_axis.set_yticks(range(len(names)), names, fontsize=8)
    interval_axis.set_title('estimates with 95 % intervals (red: not identifiable; x: config)')
    interval_axis.grid(True, alpha=0.3)
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)
