"""Shape methods: classic (integrate + register), Bezier fusion (EM + FBG), EM-only Bezier."""

from cathsense.shape.classic import (  # [A2]
    ClassicBatch,
    reconstruct_classic,
    reconstruct_classic_batch,
    shape_in_fiber_frame,
)
from cathsense.shape.emt import reconstruct_emt  # [C]
from cathsense.shape.fusion import reconstruct_fusion  # [C]
from cathsense.shape.metrics import ShapeErrors, shape_errors  # [C]
from cathsense.shape.types import ShapeEstimate

__all__ = ["ShapeEstimate"]
__all__ += ["ShapeErrors", "reconstruct_emt", "reconstruct_fusion", "shape_errors"]  # [C]
__all__ += [  # [A2]
    "ClassicBatch",
    "reconstruct_classic",
    "reconstruct_classic_batch",
    "shape_in_fiber_frame",
]
