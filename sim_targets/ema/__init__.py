"""EMA plant of seed 000 section 4: BLDC motor, ACU firmware, bridge, mechanics, kinematics.

Modules: ``params`` (load/validate ``params.toml``), ``kinematics`` (eq. 11-12, 16),
``layout`` (array slots shared with the kernels), ``firmware`` (ACU at 100 Hz),
``kernel`` (compiled switching/averaged integration), ``simulate`` (:class:`Plant` and
one-stroke runs with their figures).
"""

from .params import EmaParams, ParameterError, load
from .simulate import Plant, StrokeResult, simulate_stroke

__all__ = ["EmaParams", "ParameterError", "Plant", "StrokeResult", "load", "simulate_stroke"]
