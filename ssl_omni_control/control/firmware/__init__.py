"""
The designed wheel-speed loop as C for the robot's microcontroller (``ssl_omni firmware``).

:func:`generate_firmware` writes the law of
:class:`~ssl_omni_control.control.controller.OmniController` as a C99 header and source, in
single precision or q31/q15 fixed point (:mod:`.fixed_point`), with the cost of one step
(:mod:`.cost`); :func:`cost_columns` gives that cost for SISO and LQR side by side.
"""

from ssl_omni_control.control.firmware.codegen import (check_prefix, DEFAULT_PREFIX,
                                                       generate_firmware, GeneratedCode,
                                                       law_cost)
from ssl_omni_control.control.firmware.cost import (CostColumn, format_cost_table, StepCost,
                                                    struct_bytes)
from ssl_omni_control.control.firmware.fixed_point import (FixedPointError,
                                                           FixedPointScaling, FORMATS,
                                                           NUMERICS, quantisation_bound,
                                                           QuantisationBound, scale_law)
from ssl_omni_control.control.firmware.law import firmware_law, FirmwareLaw
from ssl_omni_control.control.firmware.table import cost_columns, DELAY_STEPS_COMPARED

__all__ = [
    'check_prefix', 'cost_columns', 'CostColumn', 'DEFAULT_PREFIX', 'DELAY_STEPS_COMPARED',
    'FirmwareLaw', 'firmware_law', 'FixedPointError', 'FixedPointScaling',
    'format_cost_table', 'FORMATS', 'generate_firmware', 'GeneratedCode', 'law_cost', 'NUMERICS',
    'quantisation_bound', 'QuantisationBound', 'scale_law', 'StepCost', 'struct_bytes',
]
