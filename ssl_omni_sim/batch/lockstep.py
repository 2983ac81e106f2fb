"""
N robots in closed loop at once: :func:`~ssl_omni_sim.studies.lockstep.run_lockstep` batched.

The same loop as the single runner, for a batch: every control period the scenario's cmd_vel
(one for all robots, re-sent at ``command_rate_hz``) and each robot's measured wheel speeds
go into :class:`~ssl_omni_sim.batch.controller.BatchController`; its currents into
:class:`~ssl_omni_sim.batch.plant.BatchPlant`, advanced ``plant.rate_hz /
controller.rate_hz`` steps.

The record keeps, per robot, what the tracking report's figures need
(:func:`~ssl_omni_sim.studies.report.analyse`) as running sums and peaks, O(N) memory
whatever the duration; full traces (O(steps N)) only when asked for.
"""

from dataclasses import dataclass
from typing import Dict, Optional, Sequence

import numpy as np
from ssl_omni_control.control.controller import SLIP_FLAG_FACTOR
from ssl_omni_control.model.schema import OmniParams
from ssl_omni_sim.batch.controller import BatchController
from ssl_omni_sim.batch.plant import BatchError, BatchPlant

#: How often the scenario's command is re-sent [Hz] (as the single runner).
DEFAULT_COMMAND_RATE_HZ = 100.0
#: The traces :func:`run_batch` keeps with ``traces=True``, each (steps, N, ...).
TRACE_NAMES = ('command', 'reference', 'twist', 'pose', 'currents', 'applied_currents',
               'wheel_speeds', 'saturated', 'null_space_speed', 'slip_speeds', 'true_twist',
               'true_pose', 'normal_loads')
#: A wheel slides when |s_i| exceeds this many floor.slip_velocity (as the tracking
#: report's ``SLIDING_FACTOR`` and the controller's slip flag).
SLIDING_FACTOR = SLIP_FLAG_FACTOR


@dataclass(frozen=True)
class BatchRecord:
    """
    The figures of a batch run, one entry per robot (axis 0 is the robot), SI units.

    Attributes
    ----------
    steps : int
        Control steps run; ``period`` the control period [s].
    rms_error, peak_error : ndarray, shape (N, 3)
        RMS and peak of twist - reference per axis [m/s, m/s, rad/s] (as ``analyse``).
    peak_current, rms_current : ndarray, shape (N, n)
        Peak |applied current| and its RMS per wheel [A].
    saturated_fraction : ndarray, shape (N,)
        Share of the control steps the currents were scaled or a driver hit the supply.
    null_space_rms, null_space_peak : ndarray, shape (N,)
        RMS and peak of |P omega_w| [rad/s] (MODEL_NOTES P2).
    copper_loss, electrical_energy : ndarray, shape (N,)
        Energy over the run [J].
    final_pose, final_twist : ndarray, shape (N, 3)
        Pose in odom and body twist at the end.
    faults, rejected_feedback : ndarray of int, shape (N,)
        Controller steps with a non-finite law; feedback samples refused.
    located_steps : int
        Plant robot-steps with a possible driver mode switch, integrated by the single
        plant's exact integrator.
    peak_slip, rms_slip : ndarray, shape (N, n)
        Peak and RMS of each wheel's |s_i| [m/s] at the control steps (zero on the no-slip
        models; as ``analyse``).
    sliding_time : ndarray, shape (N,)
        Time any wheel's |s_i| exceeded :data:`SLIDING_FACTOR` floor.slip_velocity [s].
    odom_drift, peak_odom_drift : ndarray, shape (N,)
        Wheel odometry against the true position at the end and its peak [m].
    odom_heading_drift : ndarray, shape (N,)
        |odometry heading - true heading| at the end [rad], wrapped.
    final_true_pose : ndarray, shape (N, 3)
        The true pose in odom at the end (``final_pose`` is the wheel odometry's).
    lifted_steps : ndarray of int, shape (N,)
        Control steps that ended with a wheel off the floor (``traction``).
    traces : dict of ndarray, optional
        With ``traces=True``: the :data:`TRACE_NAMES` arrays, shape (steps, N, ...)
        (``normal_loads`` only for ``traction``), and ``time`` (steps,).

    """

    scenario: str
    modes: tuple
    period: float
    steps: int
    rms_error: np.ndarray
    peak_error: np.ndarray
    peak_current: np.ndarray
    rms_current: np.ndarray
    saturated_fraction: np.ndarray
    null_space_rms: np.ndarray
    null_space_peak: np.ndarray
    copper_loss: np.ndarray
    electrical_energy: np.ndarray
    final_pose: np.ndarray
    final_twist: np.ndarray
    faults: np.ndarray
    rejected_feedback: np.ndarray
    located_steps: int
    peak_slip: np.ndarray
    rms_slip: np.ndarray
    sliding_time: np.ndarray
    odom_drift: np.ndarray
    peak_odom_drift: np.ndarray
    odom_heading_drift: np.ndarray
    final_true_pose: np.ndarray
    lifted_steps: np.ndarray
    traces: Optional[Dict[str, np.ndarray]] = None


def run_batch(params: Sequence[OmniParams], scenario, *,
              plant_params: Optional[Sequence[OmniParams]] = None,
              command_rate_hz: float = DEFAULT_COMMAND_RATE_HZ, traces: bool = False,
              controller: Optional[BatchController] = None,
              plant: Optional[BatchPlant] = None) -> BatchRecord:
    """
    Run ``scenario`` in closed loop for every robot; return the record.

    Parameters
    ----------
    params : sequence of OmniParams, length N
        Each robot's controller configuration (and plant's, unless ``plant_params``).
    scenario : Scenario
        The cmd_vel every robot follows (``command_at(t)``, ``duration``, ``name``).
    plant_params : sequence of OmniParams, optional
        Other robot values for the plants (robustness to model error), length N.
    command_rate_hz : float
        How often the command is re-sent.
    traces : bool
        Keep every step's signals too (memory O(steps N)).
    controller, plant : optional
        Ready batches to use instead of new ones (they are reset first).

    Raises
    ------
    BatchError
        For batches that do not match, or a plant rate that is not a whole multiple of the
        control rate.

    """
    params = list(params)
    plant_params = list(plant_params) if plant_params is not None else params
    if len(plant_params) != len(params):
        raise BatchError(f'plant_params must have one entry per robot ({len(params)}), got '
                         f'{len(plant_params)}')
    controller = controller if controller is not None else BatchController(params)
    plant = plant if plant is not None else BatchPlant(plant_params)
    controller.reset()
    sample = plant.reset()
    ratio = controller.period / plant.period
    substeps = int(round(ratio))
    if substeps < 1 or abs(ratio - substeps) > 1e-9:
        raise BatchError(f'plant.rate_hz ({1.0 / plant.period:g}) must be a whole multiple '
                         f'of controller.rate_hz ({1.0 / controller.period:g})')
    period = controller.period
    steps = int(round(scenario.duration / period))
    resend = max(1, int(round(1.0 / (period * command_rate_hz))))
    count, n = controller.count, controller.wheel_count
    error_squares, error_peak = np.zeros((count, 3)), np.zeros((count, 3))
    current_squares, current_peak = np.zeros((count, n)), np.zeros((count, n))
    null_squares, null_peak = np.zeros(count), np.zeros(count)
    saturated_steps = np.zeros(count)
    slip_squares, slip_peak = np.zeros((count, n)), np.zeros((count, n))
    sliding_steps, drift_peak = np.zeros(count), np.zeros(count)
    lifted_steps = np.zeros(count, int)
    sliding_speed = SLIDING_FACTOR * np.array([p.floor.slip_velocity for p in plant_params])
    kept = ({name: [] for name in TRACE_NAMES} if traces else None)
    command = (0.0, 0.0, 0.0)
    located = plant.located_steps
    for step in range(steps):
        time = step * period
        if step % resend == 0:
            command = scenario.command_at(time)
            controller.set_command(command, time)
        controller.set_feedback(sample.measured_wheel_speeds, time)
        output = controller.step(time)
        plant.command(output.currents)
        sample = plant.step()
        limited = sample.voltage_limited
        for _ in range(substeps - 1):
            sample = plant.step()
            limited = limited | sample.voltage_limited
        saturated = output.saturated | limited
        error = sample.body_twist - output.reference
        error_squares += error * error
        np.maximum(error_peak, np.abs(error), out=error_peak)
        applied = sample.applied_currents
        current_squares += applied * applied
        np.maximum(current_peak, np.abs(applied), out=current_peak)
        null = sample.null_space_speed
        null_squares += null * null
        np.maximum(null_peak, null, out=null_peak)
        saturated_steps += saturated
        slip = np.abs(sample.slip_speeds)
        slip_squares += slip * slip
        np.maximum(slip_peak, slip, out=slip_peak)
        sliding_steps += (slip > sliding_speed[:, None]).any(axis=1)
        lifted_steps += sample.lifted_wheels > 0
        drift = sample.pose[:, :2] - sample.true_pose[:, :2]
        np.maximum(drift_peak, np.hypot(drift[:, 0], drift[:, 1]), out=drift_peak)
        if kept is not None:
            for name, value in (('command', np.broadcast_to(command, (count, 3))),
                                ('reference', output.reference), ('twist', sample.body_twist),
                                ('pose', sample.pose), ('currents', output.currents),
                                ('applied_currents', applied),
                                ('wheel_speeds', sample.wheel_speeds),
                                ('saturated', saturated), ('null_space_speed', null),
                                ('slip_speeds', sample.slip_speeds),
                                ('true_twist', sample.true_twist),
                                ('true_pose', sample.true_pose),
                                ('normal_loads', sample.normal_loads)):
                if value is not None:
                    kept[name].append(np.array(value))
    steps_done = max(steps, 1)
    final_drift = sample.pose[:, :2] - sample.true_pose[:, :2]
    heading_drift = sample.pose[:, 2] - sample.true_pose[:, 2]
    if kept is not None:
        kept = {name: np.array(values) for name, values in kept.items() if values}
        kept['time'] = np.arange(steps) * period
    return BatchRecord(
        scenario=scenario.name, modes=tuple(controller.modes), period=period, steps=steps,
        rms_error=np.sqrt(error_squares / steps_done), peak_error=error_peak,
        peak_current=current_peak, rms_current=np.sqrt(current_squares / steps_done),
        saturated_fraction=saturated_steps / steps_done,
        null_space_rms=np.sqrt(null_squares / steps_done), null_space_peak=null_peak,
        copper_loss=sample.copper_loss.copy(), electrical_energy=sample.electrical_energy.copy(),
        final_pose=sample.pose.copy(), final_twist=sample.body_twist.copy(),
        faults=controller.faults.copy(), rejected_feedback=controller.rejected_feedback.copy(),
        located_steps=plant.located_steps - located,
        peak_slip=slip_peak, rms_slip=np.sqrt(slip_squares / steps_done),
        sliding_time=sliding_steps * period, odom_drift=np.hypot(*final_drift.T),
        peak_odom_drift=drift_peak, odom_heading_drift=np.abs(np.remainder(
            heading_drift + np.pi, 2.0 * np.pi) - np.pi),
        final_true_pose=sample.true_pose.copy(), lifted_steps=lifted_steps, traces=kept)
