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
from cathsense.curves.integration import (  # [A2]
    INTEGRATION_METHODS,
    FrameCurve,
    cumulative_rotations,
    frenet_curvature_torsion,
    integrate_curvature,
)
from cathsense.curves.interpolation import (  # [A2]
    INTERPOLATION_METHODS,
    arc_length_grid,
    interpolate_curvature,
    interpolation_matrix,
)
from cathsense.curves.polyline import closest_distances, closest_points, resample_polyline  # [C]

__all__ = [
    # [A2] curvature interpolation and shape integration
    "INTEGRATION_METHODS",
    "INTERPOLATION_METHODS",
    "FrameCurve",
    "arc_length_grid",
    "cumulative_rotations",
    "frenet_curvature_torsion",
    "integrate_curvature",
    "interpolate_curvature",
    "interpolation_matrix",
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
