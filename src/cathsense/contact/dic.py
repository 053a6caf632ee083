"""The DiC baseline (the paper's reference [17]): contacts at the discontinuities of the
measured curvature, found by the same optimal piecewise-linear segmentation (Algorithm 2)
applied to the measured curvature magnitude over all gratings; every breakpoint is a contact.
"""

from __future__ import annotations

import numpy as np

from cathsense._checks import check_array
from cathsense.contact.segmentation import segment_profiles


def dic_contacts(curvature, grating_s_mm, *, rmse_threshold: float, max_contacts: int = 3,
                 min_segment: int = 3) -> np.ndarray:
    """Contact candidates of the DiC method for a batch of frames.

    Parameters
    ----------
    curvature : ndarray, shape (F, N, 2), 1/mm, fiber frame
        Measured curvature (finite).
    grating_s_mm : ndarray, shape (N,), mm
    rmse_threshold : float, 1/mm
        Algorithm 2 stopping RMSE.
    max_contacts : int
        Most breakpoints (N_maxDisPnt).
    min_segment : int
        Fewest gratings per segment.

    Returns
    -------
    contacts_s_mm : ndarray, shape (F, max_contacts), mm
        Breakpoints distal first, NaN padded.
    """
    s = check_array(grating_s_mm, "grating_s_mm", (None,))
    k = check_array(curvature, "curvature", (None, s.size, 2))
    seg = segment_profiles(s, np.linalg.norm(k, axis=-1), rmse_threshold=rmse_threshold,
                           max_breaks=max_contacts, min_len=min_segment)
    return -np.sort(-seg.location_mm, axis=1)
