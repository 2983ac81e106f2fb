"""
Speed of ``ssl_omni identify`` on a 20 s recording at 1 kHz of a four-wheel robot.

The recording (the excitation of ``ssl_omni excite`` on a ``rigid_body`` plant with hidden
values and encoder noise) is made headless and written as MCAP first, untimed; then the
reading of the file, the fit, and the whole identification with the validation's
simulation of the last 30 % are timed (best of the repeats, wall clock).
"""

import os
import tempfile
import time
from typing import List

from bench.common import Figure, REPORT_CONFIG
from ssl_omni_control.model.schema import read_params_file
from ssl_omni_sim.ros.joint_state_bag import joint_state, write_joint_states
from ssl_omni_sim.studies.config import params_from_flat
from ssl_omni_sim.studies.excite import excite_scenario
from ssl_omni_sim.studies.identify import identify
from ssl_omni_sim.studies.recordings import read_mcap, simulate_recording

HIDDEN = {'robot.mass': 2.8, 'robot.inertia': 0.0095, 'robot.com_offset': [0.006, -0.004],
          'wheel.inertia': 3.0e-5, 'wheel.viscous_friction': 8.0e-5,
          'wheel.coulomb_friction': 2.0e-3, 'plant.model': 'rigid_body',
          'plant.encoder_noise_std': 0.05}
NAMES = [f'wheel_{index}' for index in range(1, 5)]


def _write(path, recording) -> None:
    stamps = [int(round(time * 1e9)) for time in recording.time]
    write_joint_states(path, ((stamp, joint_state(stamp, NAMES, speeds, currents))
                              for stamp, speeds, currents in zip(stamps, recording.speeds,
                                                                 recording.currents)))


def _best(work, repeats: int) -> float:
    best = float('inf')
    for _ in range(repeats):
        started = time.perf_counter()
        work()
        best = min(best, time.perf_counter() - started)
    return best


def run(quick: bool = False) -> List[Figure]:
    """Return the seconds to read, fit and identify a 20 s recording at 1 kHz."""
    repeats = 1 if quick else 3
    flat = read_params_file(REPORT_CONFIG)
    params = params_from_flat(flat)
    plant = params_from_flat({**flat, **HIDDEN})
    recording = simulate_recording(params, plant, excite_scenario(params, seconds=20.0))
    with tempfile.TemporaryDirectory() as folder:
        path = os.path.join(folder, 'robot.mcap')
        _write(path, recording)
        read = _best(lambda: read_mcap(path, joint_names=NAMES), repeats)
    fit = _best(lambda: identify(params, recording, validate=False), repeats)
    whole = _best(lambda: identify(params, recording), repeats)
    samples = len(recording.time)
    return [
        Figure(f'identify: read the MCAP recording ({samples} wheel states)', read, 's'),
        Figure('identify: fit of a 20 s recording at 1 kHz (n = 4)', fit, 's'),
        Figure('identify: read + fit + validation (the whole command)', read + whole, 's',
               target='< 10'),
    ]
