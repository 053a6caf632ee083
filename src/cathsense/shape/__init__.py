"""Shape methods: classic (integrate + register), Bezier fusion (EM + FBG), EM-only Bezier."""

from cathsense.shape.classic import (  # [A2]
    ClassicBatch,
    reconstruct_classic,
    reconstruct_classic_batch,
    shape_in_fiber_frame,
)
from cathsense.shape.emt import emt_method, reconstruct_emt  # [C]
from cathsense.shape.fusion import reconstruct_fusion, reconstruct_fusion_batch  # [C] [G]
from cathsense.shape.metrics import ShapeErrors, shape_errors  # [C]
from cathsense.shape.types import ShapeEstimate

__all__ = ["ShapeEstimate"]
__all__ += ["reconstruct_fusion_batch"]  # [G]
__all__ += ["METHODS", "ShapeErrors", "reconstruct_emt", "reconstruct_fusion",  # [C]
            "shape_errors"]

#: [C] Shape methods by name, all callable as ``f(curvature (N, 2), grating_s_mm (N,),
#: sensor_s_mm (m,), sensor_positions_mm (m, 3), sensor_tangents (m, 3), *, step_mm=1.0,
#: **method_options) -> ShapeEstimate`` (fusion options: degree, solver, parameterization...).
METHODS = {"traditional": reconstruct_classic, "fusion": reconstruct_fusion, "emt": emt_method}

__all__ += [  # [A2]
    "ClassicBatch",
    "reconstruct_classic",
    "reconstruct_classic_batch",
    "shape_in_fiber_frame",
]
