"""
Coupling between the wheels, in numbers: the SISO-versus-MIMO question of report §6.

Three views of the current-to-speed model (21), H_j omega' + C_j omega = k_j j:

- **Inertia ratios**: ``H_j[i, k] / H_j[i, i]``, how much wheel k's acceleration loads wheel i.
- **Mode inertias**: a per-wheel loop designed for the inertia I'_d (eq. 22) sees, in each of
  the n modes of the robot, the inertia ``lambda_k * I'_d`` where ``lambda_k`` solves the
  generalized eigenproblem ``H_j x = lambda diag(I'_d) x``. Since the gains of such loops scale
  with the inertia, the mode's loop is ``lambda_k s² + 2 zeta w_n s + w_n² = 0``: its natural
  frequency is ``1 / sqrt(lambda_k)`` times the design's, its damping ``zeta / sqrt(lambda_k)``
  (and its crossover ``1 / lambda_k`` times). lambda_k = 1 in every mode means the coupling
  does not matter to SISO loops.
- **Relative gain array** (Bristol) of G(s) = k_j (s H_j + C_j)⁻¹ over the control bandwidth,
  and the spread of its singular values (the condition number).
"""

from dataclasses import dataclass
from typing import Dict, List

import numpy as np
from scipy.linalg import eigh

from ssl_omni_control.model.dynamics import OmniModel

#: Below this largest deviation of a mode inertia from the SISO design, coupling is weak.
WEAK_MODE_DEVIATION = 0.1
#: Above this, coupling is strong: some mode's inertia is off by more than half the design's.
STRONG_MODE_DEVIATION = 0.5


def relative_gain_array(gain: np.ndarray) -> np.ndarray:
    """Return the relative gain array G ∘ (G⁻¹)ᵀ of a square transfer matrix value G."""
    return gain * np.linalg.inv(gain).T


def frequency_response(model: OmniModel, frequency_hz: float) -> np.ndarray:
    """Return G(j 2 pi f) = k_j (j 2 pi f H_j + C_j)⁻¹ [rad/s per A], from eq. (21)."""
    s = 2j * np.pi * frequency_hz
    return model.k_j * np.linalg.inv(s * model.H_j + model.C_j)


def mode_inertias(model: OmniModel, design_inertia: np.ndarray) -> Dict[str, np.ndarray]:
    """
    Return the robot's modes and their inertia relative to per-wheel ``design_inertia``.

    Solves ``H_j x = lambda diag(design_inertia) x``. Each mode's body twist (r M⁺ x, the
    direction the robot moves when the wheels turn as x) and its share outside range(M)
    (MODEL_NOTES P2) tell what the mode is.
    """
    relative, vectors = eigh(model.H_j, np.diag(design_inertia))
    twists = model.body_twist(vectors)
    norms = np.linalg.norm(vectors, axis=0)
    null_share = np.linalg.norm(model.null_projector @ vectors, axis=0) / norms
    return {'relative_inertia': relative, 'vectors': vectors, 'twists': twists,
            'null_share': null_share}


@dataclass(frozen=True)
class CouplingFigures:
    """The coupling figures of one model; see the module docstring."""

    inertia_ratios: np.ndarray
    max_inertia_ratio: float
    relative_inertia_corrected: np.ndarray
    relative_inertia_motor_only: np.ndarray
    mode_names: List[str]
    frequencies_hz: np.ndarray
    rga_diagonal: np.ndarray
    rga_max_deviation: float
    condition_numbers: np.ndarray
    verdict: str

    def as_dict(self) -> dict:
        """Return the figures as plain JSON-ready values."""
        return {
            'inertia_ratios': self.inertia_ratios.tolist(),
            'max_inertia_ratio': self.max_inertia_ratio,
            'modes': self.mode_names,
            'relative_mode_inertia_corrected': self.relative_inertia_corrected.tolist(),
            'relative_mode_inertia_motor_only': self.relative_inertia_motor_only.tolist(),
            'frequencies_hz': self.frequencies_hz.tolist(),
            'rga_diagonal': self.rga_diagonal.tolist(),
            'rga_max_deviation': self.rga_max_deviation,
            'condition_numbers': self.condition_numbers.tolist(),
            'verdict': self.verdict,
            'thresholds': {'weak_mode_deviation': WEAK_MODE_DEVIATION,
                           'strong_mode_deviation': STRONG_MODE_DEVIATION},
        }


def _mode_name(twist: np.ndarray, null_share: float, distance: float) -> str:
    if null_share > 0.5:
        return 'wheels fighting (null space, P2)'
    labels = ('v', 'v_n', 'omega')
    # Compare rim speeds: a rotation omega moves the wheels at omega * l.
    axis = int(np.argmax(np.abs(twist) * np.array([1.0, 1.0, distance])))
    return f'mostly {labels[axis]}'


def coupling_figures(model: OmniModel, *, bandwidth_hz: float = 20.0,
                     points: int = 25) -> CouplingFigures:
    """
    Return the coupling figures of ``model`` over 0.1 Hz to ``bandwidth_hz``.

    The verdict is ``'weak'`` when the inertia of every mode the robot moves in is within 10%
    of I'_d (an inertia-corrected SISO loop keeps its design bandwidth in every direction of
    travel), ``'strong'`` when one is off by more than 50%, ``'moderate'`` between. The
    wheels-fighting mode of MODEL_NOTES P2 is left out of the verdict and listed with the
    others.
    """
    if not bandwidth_hz > 0.1:
        raise ValueError(f'bandwidth_hz must be > 0.1 Hz, got {bandwidth_hz}')
    h_j = model.H_j
    ratios = h_j / np.diag(h_j)[:, None]
    off_diagonal = ratios - np.diag(np.diag(ratios))
    corrected = mode_inertias(model, model.I_d_prime)
    motor_only = mode_inertias(model, np.full(model.wheel_count, model.J_eq))
    distance = float(np.mean(model.params.robot.wheel_distances))
    names = [_mode_name(corrected['twists'][:, k], corrected['null_share'][k], distance)
             for k in range(model.wheel_count)]
    frequencies = np.logspace(-1.0, np.log10(bandwidth_hz), points)
    rga_diagonal = []
    deviation = 0.0
    conditions = []
    identity = np.eye(model.wheel_count)
    for frequency in frequencies:
        response = frequency_response(model, frequency)
        rga = relative_gain_array(response)
        rga_diagonal.append(np.real(np.diag(rga)))
        deviation = max(deviation, float(np.max(np.abs(rga - identity))))
        conditions.append(float(np.linalg.cond(response)))
    # The verdict looks at the modes the robot moves in; the wheels-fighting mode (P2) is
    # reported beside it: no-slip tracking does not excite it, but it is the light one that
    # rings first when the loop has delay.
    moving = corrected['null_share'] <= 0.5
    spread = float(np.max(np.abs(corrected['relative_inertia'][moving] - 1.0)))
    if spread < WEAK_MODE_DEVIATION:
        verdict = 'weak'
    elif spread > STRONG_MODE_DEVIATION:
        verdict = 'strong'
    else:
        verdict = 'moderate'
    return CouplingFigures(
        inertia_ratios=ratios, max_inertia_ratio=float(np.max(np.abs(off_diagonal))),
        relative_inertia_corrected=corrected['relative_inertia'],
        relative_inertia_motor_only=motor_only['relative_inertia'], mode_names=names,
        frequencies_hz=frequencies, rga_diagonal=np.array(rga_diagonal),
        rga_max_deviation=deviation, condition_numbers=np.array(conditions), verdict=verdict)
