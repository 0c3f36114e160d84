"""orthoap: self-calibrating bundle block adjustment with orthogonal additional parameters.

Ebner's 12 and Grün's 44 parameter sets (``ap_set``), an AP camera
(``Camera``), the block (``Block``), the adjustment (``adjust``), its
statistics and a block simulator. See ``shared/spec/ap-models.md`` for the
mathematics and the README for conventions.
"""

from .adjustment import AdjustmentResult, AdjustOptions, Layout, adjust, covariance
from .ap import AP_SET_NAMES, APSet, ap_set, standard_grid
from .block import Block, control_sigma, with_ap_set
from .camera import Camera
from .errors import AdapterError, BlockError, DatumError, OptionsError, OrthoapError, RankDeficientError
from .simulate import Simulation, SimulationSpec, simulate_block

__version__ = "0.1.0"

__all__ = [
    "AP_SET_NAMES",
    "APSet",
    "ap_set",
    "standard_grid",
    "AdjustmentResult",
    "AdjustOptions",
    "Layout",
    "adjust",
    "covariance",
    "Block",
    "control_sigma",
    "with_ap_set",
    "Camera",
    "AdapterError",
    "BlockError",
    "DatumError",
    "OptionsError",
    "OrthoapError",
    "RankDeficientError",
    "Simulation",
    "SimulationSpec",
    "simulate_block",
]
