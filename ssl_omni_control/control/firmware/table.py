"""
The cost table of ``ssl_omni firmware --cost``: SISO and LQR side by side (report §6).

The report weighs per-wheel SISO loops against an LQR as "more complicated ... harder to
implement on the FPGA and more computationally costly"; :func:`cost_columns` puts numbers on
it for one robot: the SISO design and the LQR designed for 0 to 4 delay steps, in one number
format.
"""

from dataclasses import replace
from typing import List

from ssl_omni_control.control.controller import prepare_setup
from ssl_omni_control.control.firmware.codegen import law_cost
from ssl_omni_control.control.firmware.cost import CostColumn
from ssl_omni_control.control.firmware.fixed_point import FixedPointError, FORMATS, scale_law
from ssl_omni_control.control.firmware.law import firmware_law
from ssl_omni_control.model.dynamics import OmniModel
from ssl_omni_control.model.schema import OmniParams

#: The LQR delay steps the table compares.
DELAY_STEPS_COMPARED = (0, 1, 2, 3, 4)
#: Column labels of the SISO feedback options (``controller.siso.feedback``).
SHORT_FEEDBACK = {'body_consistent': 'body', 'raw': 'raw'}


def cost_columns(params: OmniParams, model: OmniModel, numeric: str) -> List[CostColumn]:
    """
    Return the cost of SISO and of the LQR for each of :data:`DELAY_STEPS_COMPARED`.

    Each design is that of ``params`` with only the mode (and the LQR's delay steps)
    changed; SISO is also shown with ``raw`` feedback (the report's loop as printed, one
    scalar loop per wheel) when the file's is ``body_consistent``. A column whose design
    does not fit a fixed-point ``numeric`` keeps its cost and carries the refusal.

    Raises
    ------
    ValueError
        If a design fails (an unstable LQR, say), or ``numeric`` is unknown.

    """
    if numeric not in FORMATS:
        raise ValueError(f"numeric must be one of {', '.join(FORMATS)}, got {numeric!r}")
    controller = params.controller
    siso = controller.siso
    variants = [(f'SISO {SHORT_FEEDBACK[siso.feedback]}', replace(controller, mode='siso'))]
    if siso.feedback != 'raw':
        variants.append(('SISO raw', replace(controller, mode='siso',
                                             siso=replace(siso, feedback='raw'))))
    variants += [(f'LQR d={steps}', replace(controller, mode='lqr',
                                            lqr=replace(controller.lqr, delay_steps=steps)))
                 for steps in DELAY_STEPS_COMPARED]
    columns = []
    for label, variant in variants:
        setup = prepare_setup(params.replace(controller=variant), model)
        law = firmware_law(setup, model)
        cost, reference_cost = law_cost(law, numeric)
        refusal = ''
        if FORMATS[numeric].fixed:
            try:
                scale_law(law, numeric)
            except FixedPointError as error:
                refusal = str(error)
        columns.append(CostColumn(label, cost, reference_cost, refusal))
    return columns
