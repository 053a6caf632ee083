"""Ground truth from rod equilibria: dense centrelines, grating curvature, sensor poses.

Everything here is read off the mechanics (:class:`~cathsense.sim.rod.RodSolution`), never
computed by the estimators it is used to check.
"""

from __future__ import annotations

import numpy as np

from cathsense.io.truth import GroundTruth
from cathsense.sim.fbg import fiber_curvature_from_untwisted
from cathsense.sim.rod import RodSolution

__all__ = ["grating_curvature", "truth_from_solutions"]


def _node_index(solution: RodSolution, s_mm: np.ndarray) -> np.ndarray:
    i = np.searchsorted(solution.s_mm, s_mm)
    i = np.clip(i, 0, solution.s_mm.size - 1)
    lower = np.clip(i - 1, 0, None)
    i = np.where(np.abs(solution.s_mm[lower] - s_mm) < np.abs(solution.s_mm[i] - s_mm), lower, i)
    if np.any(np.abs(solution.s_mm[i] - s_mm) > 1e-6):
        raise ValueError("expected the gratings to be integration nodes (pass them as "
                         "breakpoints_mm to solve_rod)")
    return i


def grating_curvature(solution: RodSolution, grating_s_mm) -> np.ndarray:
    """Untwisted-frame curvature (kx, ky) at the gratings, shape (N, 2), 1/mm.

    The gratings must be nodes of the solution (``breakpoints_mm``).
    """
    g = np.asarray(grating_s_mm, dtype=np.float64)
    return solution.untwisted_curvature()[_node_index(solution, g)]


def truth_from_solutions(
    name: str,
    solutions: list[RodSolution],
    frame_state,
    fbg_time_s,
    *,
    grating_s_mm,
    twist_rad,
    dense_s_mm,
    temperature_K=None,
    sensor_s_mm=(),
    fiducial_s_mm=(),
    contact_s_mm=(),
    onset_time_s=(),
    contact_forces_N=None,
    tendon_tension_N=None,
    meta: dict | None = None,
) -> GroundTruth:
    """Assemble the :class:`~cathsense.io.truth.GroundTruth` of one recording.

    Parameters
    ----------
    name : str
    solutions : list of RodSolution, length n_states
    frame_state : array_like of int, shape (F,)
        State of each FBG frame.
    fbg_time_s : array_like, shape (F,), s
    grating_s_mm : array_like, shape (N,), mm
    twist_rad : array_like, shape (N,), rad
    dense_s_mm : array_like, shape (n_s,), mm
    temperature_K : array_like, shape (F, N), K, optional
    sensor_s_mm, fiducial_s_mm, contact_s_mm, onset_time_s : array_like
    contact_forces_N : array_like, shape (F, c, 3), N, optional
    tendon_tension_N : array_like, shape (F, n_tendons), N, optional
    meta : dict, optional
    """
    g = np.asarray(grating_s_mm, dtype=np.float64)
    sens = np.asarray(sensor_s_mm, dtype=np.float64)
    fid = np.asarray(fiducial_s_mm, dtype=np.float64)
    dense = np.asarray(dense_s_mm, dtype=np.float64)
    tw = np.asarray(twist_rad, dtype=np.float64)
    if tw.shape != g.shape:
        raise ValueError(f"expected twist_rad of shape {g.shape}, got {tw.shape}")
    outside = sens[(sens < g[0] - 1e-9) | (sens > g[-1] + 1e-9)]
    if outside.size:
        raise ValueError(f"expected sensor_s_mm within the fiber's gratings [{g[0]:g}, "
                         f"{g[-1]:g}] mm, got {outside[0]:g}")
    curv = np.stack([grating_curvature(sol, g) for sol in solutions])
    pts = np.stack([sol.positions_at(dense) for sol in solutions])
    sp = np.stack([sol.positions_at(sens) for sol in solutions]) if sens.size else \
        np.zeros((len(solutions), 0, 3))
    sr = np.stack([sol.rotations_at(sens) for sol in solutions]) if sens.size else \
        np.zeros((len(solutions), 0, 3, 3))
    fp = np.stack([sol.positions_at(fid) for sol in solutions]) if fid.size else \
        np.zeros((len(solutions), 0, 3))
    t = np.asarray(fbg_time_s, dtype=np.float64)
    c = np.asarray(contact_s_mm, dtype=np.float64)
    return GroundTruth(
        name=name,
        fbg_time_s=t,
        frame_state=np.asarray(frame_state, dtype=np.int64),
        s_mm=dense,
        points_mm=pts,
        grating_s_mm=g,
        curvature=curv,
        curvature_fiber=fiber_curvature_from_untwisted(curv, tw),
        twist_rad=tw,
        temperature_K=np.zeros((t.size, g.size)) if temperature_K is None else temperature_K,
        sensor_s_mm=sens,
        sensor_positions_mm=sp,
        sensor_rotations=sr,
        fiducial_s_mm=fid,
        fiducials_mm=fp,
        contact_s_mm=c,
        onset_time_s=np.asarray(onset_time_s, dtype=np.float64),
        contact_forces_N=np.zeros((t.size, c.size, 3)) if contact_forces_N is None
        else contact_forces_N,
        tendon_tension_N=np.zeros((t.size, 0)) if tendon_tension_N is None
        else tendon_tension_N,
        meta=meta or {},
    )
