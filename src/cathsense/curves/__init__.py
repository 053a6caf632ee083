"""cathsense.curves"""

from cathsense.curves.bezier import (  # [C]
    bernstein_matrix,
    bezier_arclength_parameters,
    bezier_curvature,
    bezier_derivative,
    bezier_length,
    bezier_points,
    fit_bezier_segment,
)
from cathsense.curves.polyline import closest_distances, closest_points, resample_polyline  # [C]

__all__ = [
    # [C] Bezier geometry and polylines
    "bernstein_matrix",
    "bezier_arclength_parameters",
    "bezier_curvature",
    "bezier_derivative",
    "bezier_length",
    "bezier_points",
    "closest_distances",
    "closest_points",
    "fit_bezier_segment",
    "resample_polyline",
]
