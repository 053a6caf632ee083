"""Typed description of a sensorized catheter: the fiber's cores and gratings, the EM sensors.

These objects are plain data (no I/O): :func:`cathsense.io.load_config` builds them from the
catheter TOML of CONVENTIONS.md, the simulation bench builds them directly.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from cathsense._checks import check_array, check_increasing, check_positive


@dataclass(frozen=True)
class FiberLayout:
    """Geometry and optics of a multi-core FBG fiber.

    Parameters
    ----------
    core_angles_rad : ndarray, shape (K,), rad
        Angles th_i of the outer cores 1..K in the fiber cross-section, counterclockwise about
        +z from the fiber x axis (CONVENTIONS.md, fiber frame {f}). K >= 3.
    core_radius_mm : float, mm
        Distance r of the outer cores from the central core (the neutral axis).
    strain_sensitivity : float
        S_eps, dimensionless (seed paper eq. 1).
    grating_s_mm : ndarray, shape (N,), mm
        Arc length of each grating set, strictly increasing, first usually 0.
    has_central_core : bool
        Whether core 0 sits on the neutral axis (used for temperature compensation, eq. 2).
    """

    core_angles_rad: np.ndarray
    core_radius_mm: float
    strain_sensitivity: float
    grating_s_mm: np.ndarray
    has_central_core: bool = True

    def __post_init__(self):
        ang = check_array(self.core_angles_rad, "core_angles_rad", (None,))
        if ang.size < 3:
            raise ValueError(f"expected at least 3 outer cores, got {ang.size}")
        s = check_array(self.grating_s_mm, "grating_s_mm", (None,), min_len=2)
        check_increasing(s, "grating_s_mm")
        object.__setattr__(self, "core_angles_rad", ang)
        object.__setattr__(self, "grating_s_mm", s)
        object.__setattr__(
            self, "core_radius_mm", check_positive(self.core_radius_mm, "core_radius_mm")
        )
        sens = check_positive(self.strain_sensitivity, "strain_sensitivity")
        object.__setattr__(self, "strain_sensitivity", sens)
        ang.setflags(write=False)
        s.setflags(write=False)

    @property
    def n_outer_cores(self) -> int:
        """K, the number of outer cores."""
        return int(self.core_angles_rad.size)

    @property
    def n_cores(self) -> int:
        """Number of cores in a recording: K + 1 with a central core, else K."""
        return self.n_outer_cores + (1 if self.has_central_core else 0)

    @property
    def n_gratings(self) -> int:
        """N, the number of grating sets."""
        return int(self.grating_s_mm.size)

    @property
    def core_positions_mm(self) -> np.ndarray:
        """Outer core positions p_i = r (cos th_i, sin th_i), shape (K, 2), mm, fiber frame."""
        return self.core_radius_mm * np.stack(
            [np.cos(self.core_angles_rad), np.sin(self.core_angles_rad)], axis=-1
        )

    @property
    def sensed_length_mm(self) -> float:
        """Arc length from the first to the last grating, mm."""
        return float(self.grating_s_mm[-1] - self.grating_s_mm[0])


@dataclass(frozen=True)
class TrackerLayout:
    """Where the EM tracker sensors sit along the catheter.

    Parameters
    ----------
    sensor_s_mm : ndarray, shape (m,), mm
        Arc length of each sensor along the fiber (spatial calibration), strictly increasing.
        The sensor index in EM recordings is the position in this array.
    """

    sensor_s_mm: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def __post_init__(self):
        s = check_array(self.sensor_s_mm, "sensor_s_mm", (None,))
        if s.size > 1:
            check_increasing(s, "sensor_s_mm")
        object.__setattr__(self, "sensor_s_mm", s)
        s.setflags(write=False)

    @property
    def n_sensors(self) -> int:
        return int(self.sensor_s_mm.size)


@dataclass(frozen=True)
class CatheterConfig:
    """A catheter's fiber and tracker layout, as loaded from the catheter TOML."""

    fiber: FiberLayout
    tracker: TrackerLayout = field(default_factory=TrackerLayout)
    source: str | None = None
