"""Shape methods: classic (integrate + register), Bezier fusion (EM + FBG), EM-only Bezier."""

from cathsense.shape.types import ShapeEstimate

__all__ = ["ShapeEstimate"]
