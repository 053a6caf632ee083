"""Multi-core FBG fiber model: wavelengths -> bend strain -> curvature vector (seed eqs 1-4)."""

from cathsense.fiber.curvature import (
    bend_strain_from_curvature,
    curvature_from_bend_strain,
    curvature_from_wavelengths,
    curvature_magnitude_angle,
    curvature_matrix,
)
from cathsense.fiber.strain import (
    STRAIN_MODES,
    bend_strain_from_wavelengths,
    relative_wavelength_shift,
)

__all__ = [
    "STRAIN_MODES",
    "bend_strain_from_curvature",
    "bend_strain_from_wavelengths",
    "curvature_from_bend_strain",
    "curvature_from_wavelengths",
    "curvature_magnitude_angle",
    "curvature_matrix",
    "relative_wavelength_shift",
]
