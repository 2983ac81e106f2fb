"""
The configuration of the studies and the command line: every section, validated together.

A study runs the controller on the plant, so it reads the robot's sections, ``controller``
and ``plant`` (:data:`STUDY_SCHEMA`); :func:`load_config` and :func:`params_from_flat` are
that schema's loader and validator (:class:`~ssl_omni_control.model.schema.Schema`).
"""

from typing import Any, Dict, Mapping, Optional, Tuple

from ssl_omni_control.control.schema import CONTROLLER_SCHEMA
from ssl_omni_control.model.schema import OmniParams
from ssl_omni_sim.plant.schema import PLANT_SCHEMA, PLANT_SECTION

#: Robot, controller and plant sections; run-time names are those of either node.
STUDY_SCHEMA = CONTROLLER_SCHEMA.extended(PLANT_SECTION, runtime=(
    name for name in PLANT_SCHEMA.runtime if name not in CONTROLLER_SCHEMA.runtime))


def params_from_flat(flat: Mapping[str, Any]) -> OmniParams:
    """Validate a flat mapping of every section (:meth:`Schema.build` of the study schema)."""
    return STUDY_SCHEMA.build(flat)


def load_config(path: str, overrides: Optional[Mapping[str, Any]] = None, *,
                node_name: str = '') -> Tuple[Dict[str, Any], OmniParams]:
    """Read and validate a params file with every section; return (flat, params)."""
    return STUDY_SCHEMA.load(path, overrides, node_name=node_name)


def load_params(path: str, node_name: str = '') -> OmniParams:
    """Read and validate a params file with every section; return the params."""
    return load_config(path, node_name=node_name)[1]
