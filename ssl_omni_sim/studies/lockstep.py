"""
Controller and plant stepped in lockstep without ROS: the same classes the nodes run.

Each control period: the scenario's cmd_vel (re-sent at ``command_rate_hz``, as a teleop or
planner does) and the plant's last measured wheel speeds go into
:class:`~ssl_omni_control.control.controller.OmniController`; its currents go into
:class:`~ssl_omni_sim.plant.omni_plant.OmniPlant`, which advances
``plant.rate_hz / controller.rate_hz`` steps. Nothing is random but the plant's seeded
encoder noise, so a run is deterministic.
"""

from dataclasses import dataclass
from typing import List, Optional

import numpy as np
from ssl_omni_control.control.controller import OmniController
from ssl_omni_control.model.schema import OmniParams
from ssl_omni_sim.plant.omni_plant import OmniPlant
from ssl_omni_sim.studies.scenarios import Scenario

#: How often the scenario's command is re-sent [Hz] (cmd_vel of a typical SSL stack).
DEFAULT_COMMAND_RATE_HZ = 100.0


@dataclass(frozen=True)
class RunRecord:
    """
    Everything a closed-loop run produced, one row per control step, SI units.

    Attributes
    ----------
    time : ndarray, shape (k,)
        Control step times [s].
    command, reference, twist : ndarray, shape (k, 3)
        Commanded twist, the controller's limited reference and the plant's body twist
        (base_link) at the end of the step [m/s, m/s, rad/s].
    pose : ndarray, shape (k, 3)
        Plant pose [x, y, psi] in odom at the end of the step.
    currents, applied_currents : ndarray, shape (k, n)
        The controller's commands and the mean current the driver applied [A].
    wheel_speeds : ndarray, shape (k, n)
        True wheel speeds at the end of the step [rad/s].
    saturated : ndarray of bool, shape (k,)
        The controller scaled its currents to the limit, or a driver hit the supply voltage.
    null_space_speed : ndarray, shape (k,)
        |P omega_w| [rad/s] (MODEL_NOTES P2).
    copper_loss, electrical_energy : float
        Energy over the run [J].
    slip_speeds : ndarray, shape (k, n)
        Each wheel's slip s = r omega_i - (M v_r)_i [m/s] at the end of the step, v_r the
        body's true twist (zero on the no-slip models ``seed`` and ``rigid_body``).
    true_twist, true_pose : ndarray, shape (k, 3)
        The body's true twist (base_link) and pose (odom) at the end of the step: where the
        wheels slip, ``twist`` and ``pose`` are the wheel odometry's, and these the truth.
    slip_velocity : float
        ``floor.slip_velocity`` of the plant [m/s]: the scale of "slipping".

    """

    scenario: str
    mode: str
    period: float
    time: np.ndarray
    command: np.ndarray
    reference: np.ndarray
    twist: np.ndarray
    pose: np.ndarray
    currents: np.ndarray
    applied_currents: np.ndarray
    wheel_speeds: np.ndarray
    saturated: np.ndarray
    null_space_speed: np.ndarray
    copper_loss: float
    electrical_energy: float
    max_current: float
    slip_speeds: np.ndarray
    true_twist: np.ndarray
    true_pose: np.ndarray
    slip_velocity: float


def run_lockstep(params: OmniParams, scenario: Scenario, *,
                 plant_params: Optional[OmniParams] = None,
                 command_rate_hz: float = DEFAULT_COMMAND_RATE_HZ,
                 controller: Optional[OmniController] = None,
                 plant: Optional[OmniPlant] = None) -> RunRecord:
    """
    Run ``scenario`` in closed loop; return the record.

    Parameters
    ----------
    params : OmniParams
        The controller's configuration (and the plant's, unless ``plant_params`` is given).
    scenario : Scenario
        The cmd_vel to follow.
    plant_params : OmniParams, optional
        Other robot values for the plant, to test robustness to model error.
    command_rate_hz : float
        How often the command is re-sent to the controller.
    controller, plant : optional
        Ready objects to use instead of new ones (they are reset first).

    """
    controller = controller if controller is not None else OmniController(params)
    plant = plant if plant is not None else OmniPlant(plant_params or params)
    controller.reset()
    sample = plant.reset()
    control_rate = controller.params.controller.rate_hz
    ratio = plant.params.plant.rate_hz / control_rate
    substeps = int(round(ratio))
    if substeps < 1 or abs(ratio - substeps) > 1e-9:
        raise ValueError(f'plant.rate_hz ({plant.params.plant.rate_hz:g}) must be a whole '
                         f'multiple of controller.rate_hz ({control_rate:g})')
    period = 1.0 / control_rate
    steps = int(round(scenario.duration * control_rate))
    resend = max(1, int(round(control_rate / command_rate_hz)))
    columns: List[list] = [[] for _ in range(13)]
    (times, commands, references, twists, poses, currents, applied, speeds, saturated,
     null, slips, true_twists, true_poses) = columns
    command = (0.0, 0.0, 0.0)
    # The loop runs a few hundred thousand times in a sweep: bound methods and appends as
    # locals, and the record kept as lists of the (already fresh) arrays.
    set_command, set_feedback, control = (controller.set_command, controller.set_feedback,
                                          controller.step)
    plant_command, plant_step = plant.command, plant.step
    for step in range(steps):
        time = step * period
        if step % resend == 0:
            command = scenario.command_at(time)
            set_command(command, time)
        set_feedback(sample.measured_wheel_speeds, time)
        output = control(time)
        plant_command(output.currents)
        sample = plant_step()
        limited = True in sample.voltage_limited.tolist()
        for _ in range(substeps - 1):
            sample = plant_step()
            limited = limited or True in sample.voltage_limited.tolist()
        times.append(time)
        commands.append(command)
        references.append(output.reference.twist)
        twists.append(sample.body_twist)
        poses.append(sample.pose)
        currents.append(output.currents)
        applied.append(sample.applied_currents)
        speeds.append(sample.wheel_speeds)
        saturated.append(output.saturated or limited)
        null.append(sample.null_space_speed)
        slips.append(sample.slip_speeds)
        true_twists.append(sample.true_twist)
        true_poses.append(sample.true_pose)
    return RunRecord(
        scenario=scenario.name, mode=controller.setup.gains.mode, period=period,
        time=np.array(times), command=np.array(commands, dtype=float),
        reference=np.array(references), twist=np.array(twists), pose=np.array(poses),
        currents=np.array(currents), applied_currents=np.array(applied),
        wheel_speeds=np.array(speeds), saturated=np.array(saturated, dtype=bool),
        null_space_speed=np.array(null), copper_loss=float(sample.copper_loss),
        electrical_energy=float(sample.electrical_energy),
        max_current=controller.params.motor.max_current,
        slip_speeds=np.array(slips).reshape(-1, plant.params.robot.wheel_count),
        true_twist=np.array(true_twists).reshape(-1, 3),
        true_pose=np.array(true_poses).reshape(-1, 3),
        slip_velocity=plant.params.floor.slip_velocity)
