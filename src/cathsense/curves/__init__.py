"""cathsense.curves"""

from cathsense.curves.bezier import (  # [C]
    bezier_arclength_parameters,
    bezier_curvature,
    bezier_derivative,
    bezier_length,
    bezier_points,
    bernstein_matrix,
    fit_bezier_segment,
)
from cathsense.curves.polyline import closest_distances, closest_points, resample_polyline  # [C]
