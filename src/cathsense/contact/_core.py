"""The per-frame kernel of the contact framework, shared by the batch API
(:func:`cathsense.contact.localize_contacts`) and the stream (:class:`ContactLocalizer`).

:func:`analyse_frames` does everything that does not depend on the detection decision (E_k,
e_k, the profile residual, the distal contact, k_act, k_ext, the further contacts and their
forces); :func:`detection_statistic` picks the statistic compared with the threshold and
:func:`finalise_frames` applies the decision. Plain names: this module is private to the
package (STYLE.md, "shared fast paths live in underscore modules").

Why the further contacts are found in the bending *moment*: between point forces the external
moment EI(s) k_ext(s) is piecewise linear in s whatever the stiffness profile, but the
curvature k_ext = moment / EI(s) kinks wherever EI changes. On the v0.1 bench (EI halving at
s = 40 mm) that kink was segmented as a contact in 43-57 % of the hold frames (issue 11).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from cathsense._checks import check_array
from cathsense.contact._frame_kernel import frame_joint, frame_prelude
from cathsense.contact._joint_kernel import joint_passes
from cathsense.contact._kernels import error_matrix_mean, shape_forces_compiled, use_compiled
from cathsense.contact._knn_kernel import knn_profiles, knn_query_grid
from cathsense.contact._tail_kernel import free_tail_segmentation
from cathsense.contact.detection import (
    GLRT_NEIGHBOURS,
    GLRT_RIDGE,
    error_matrix,
    glrt_layout,
    glrt_statistic,
    mean_error,
)
from cathsense.contact.dic import dic_contacts
from cathsense.contact.force import contact_forces
from cathsense.contact.localization import (
    actuation_curvature,
    hinge_contact,
    index_at,
    locate_distal_contact,
)
from cathsense.contact.moments import (
    RIDGE,
    Geometry,
    fit_forces,
    shape_grid,
    stiffness_at_gratings,
)
from cathsense.contact.segmentation import segment_profiles, segment_with_free_tail
from cathsense.contact.types import ContactBatch, ContactEstimate, ContactSettings
from cathsense.status import STATUS_EXTRAPOLATED, STATUS_INVALID, STATUS_MASKED, STATUS_OK

#: The joint k_act match starts this many gratings beyond the one after the distal contact
#: (gratings just distal of a contact estimate may still carry some of its curvature).
KACT_MARGIN_GRATINGS = 1

#: With ``distal="consistency"`` the hinge searches from the last inconsistent grating to this
#: far distal of it (mm).
CONSISTENCY_SEARCH_MM = 100.0

#: Iterations of hinge refinement and k_act update.
HINGE_ITERATIONS = 2

#: Run the default path's joint passes in one compiled call (_joint_kernel; False: the
#: Python loop of compiled kernels that it fuses, for the tests that compare the two).
FUSED_JOINT_PASSES = True

#: Run the whole default path in two compiled calls (_frame_kernel; False: the separate
#: kernels with NumPy between them, for the tests that compare the two).
FUSED_FRAME = True


@dataclass(frozen=True)
class Analysis:
    """Per-frame results before the detection decision (arrays with a leading frame axis F).

    Attributes
    ----------
    e_k, residual : ndarray, shape (F,), 1/mm
        eq. 7 and the joint whole-profile residual (NaN for invalid frames).
    glrt : ndarray, shape (F,)
        The contact GLRT (:func:`cathsense.contact.detection.glrt_statistic`; NaN for
        invalid frames).
    candidates, forces : ndarray, shape (F, m)
        Contact arc lengths (mm, distal first, NaN padded) and force magnitudes (N).
    normals : ndarray, shape (F, m, 2)
        Unit force directions in the fiber frame's cross-section.
    distal_index : ndarray of int, shape (F,)
    outside_all, outside_distal : ndarray of bool, shape (F,)
        Extrapolation at any grating / at the gratings distal of the distal contact.
    masked : ndarray of bool, shape (F, N)
    invalid : ndarray of bool, shape (F,)
    k_act, k_ext : ndarray, shape (F, N, 2), 1/mm
    error_matrix : ndarray, shape (F, N, N) or None
    """

    e_k: np.ndarray
    residual: np.ndarray
    glrt: np.ndarray
    candidates: np.ndarray
    forces: np.ndarray
    normals: np.ndarray
    distal_index: np.ndarray
    outside_all: np.ndarray
    outside_distal: np.ndarray
    masked: np.ndarray
    invalid: np.ndarray
    k_act: np.ndarray
    k_ext: np.ndarray
    error_matrix: np.ndarray | None

    @staticmethod
    def concatenate(parts: list[Analysis]) -> Analysis:
        """Join analyses of consecutive blocks of frames."""
        first = parts[0]
        out = {}
        for name in first.__dataclass_fields__:
            vals = [getattr(p, name) for p in parts]
            out[name] = None if vals[0] is None else np.concatenate(vals)
        return Analysis(**out)


def fill_masked(s: np.ndarray, k: np.ndarray, masked: np.ndarray) -> np.ndarray:
    """Interpolate NaN gratings linearly along s (constant beyond the ends), per frame."""
    out = k.copy()
    if not masked.any():
        return out
    for f in np.flatnonzero(masked.any(axis=1)):
        good = ~masked[f]
        if good.sum() == 0:
            out[f] = 0.0
            continue
        for c in range(2):
            out[f, ~good, c] = np.interp(s[~good], s[good], k[f, good, c])
    return out


def iclip(v, lo, hi):
    """np.clip for integer arrays, without its per-call overhead (the same values)."""
    return np.minimum(np.maximum(v, lo), hi)


@functools.lru_cache(maxsize=8)
def segment_axis(s_bytes: bytes):
    """The centred, scaled arc length of segment_with_free_tail for gratings s (float64
    bytes): (x0, xs, x), computed once per layout."""
    s = np.frombuffer(s_bytes, dtype=float)
    x0, xs = s.mean(), max(np.ptp(s), 1e-12)
    x = (s - x0) / xs
    x.setflags(write=False)
    return x0, xs, x


def segmentation_weights(model, domain: str, start, stiffness: str = "free-space") -> np.ndarray:
    """1 / variance of the free-space external profile per grating, shape (F, N).

    From the model's calibrated ``noise_profile`` (free-space leave-one-out |k_m - k_act|
    per grating, with k_act matched from grating ``start`` on, per frame); uniform when the
    model has none.

    Parameters
    ----------
    model : FreeSpaceModel
    domain : {"moment", "curvature"}
    start : ndarray of int, shape (F,)
        First grating of the joint k_act match.
    stiffness : {"free-space", "datasheet"}
        EI of ``domain="moment"`` (:func:`cathsense.contact.moments.stiffness_at_gratings`).
    """
    st = iclip(np.asarray(start, dtype=int), 0, model.n_gratings - 1)
    if model.noise_profile is None:
        return np.ones((st.size, model.n_gratings))
    return weights_for_every_start(model, domain, stiffness)[st]


def weights_for_every_start(model, domain: str, stiffness: str) -> np.ndarray:
    """:func:`segmentation_weights` of the starts 0..N-1, (N, N), once per model (row by row
    the same arithmetic as per frame; needs the model's ``noise_profile``)."""
    tables = model.__dict__.setdefault("_segmentation_weights_cache", {})
    table = tables.get((domain, stiffness))
    if table is None:
        table = weights_table(model, domain, np.arange(model.n_gratings), stiffness)
        table.setflags(write=False)
        tables[(domain, stiffness)] = table
    return table


def weights_table(model, domain: str, st, stiffness: str) -> np.ndarray:
    """:func:`segmentation_weights` computed for the starts ``st`` (clipped, F)."""
    sigma = model.noise_profile[st]
    if domain != "curvature":
        sigma = sigma * stiffness_at_gratings(model, stiffness)[None]
    floor = 1e-3 * np.maximum(sigma.max(axis=1, keepdims=True), 1e-300)
    return 1.0 / np.maximum(sigma, floor) ** 2


def analyse_frames(model, curvature, settings: ContactSettings, rmse_threshold: float,
                   keep_error_matrix: bool) -> Analysis:
    """Everything that does not depend on the detection decision, for a block of frames.

    Parameters
    ----------
    model : FreeSpaceModel
    curvature : ndarray, shape (F, N, 2), 1/mm, fiber frame (NaN = masked grating)
    settings : ContactSettings
    rmse_threshold : float
        Algorithm 2's stopping RMSE (``selection="rmse"``), unit of the segmented profile.
    keep_error_matrix : bool

    Returns
    -------
    Analysis
    """
    s = model.grating_s_mm
    n = model.n_gratings
    k = check_array(curvature, "curvature", (None, n, 2), finite=False)
    masked = ~np.isfinite(k).all(axis=-1)
    invalid = (~masked).sum(axis=1) < max(2, (n + 1) // 2)
    filled = fill_masked(s, k, masked)
    if fused_path(model, settings):  # the same in two compiled calls (_frame_kernel)
        return analyse_fused(model, filled, masked, invalid, settings, keep_error_matrix)
    if use_compiled():  # model.predict's compiled path without its checks (filled is finite)
        idx, dist = knn_query_grid(filled, model.knn_grid(), model.k)
        profiles = knn_profiles(idx, dist, model.kernel_arrays()[2], model.weighting == "uniform")
    else:
        profiles, _ = model.predict(filled)
    valid = ~masked
    if use_compiled():  # eq. 6 and 7 in one compiled pass (the code below is the reference)
        E, e_k = error_matrix_mean(filled, profiles, valid)
    else:
        E = error_matrix(filled, profiles)
        e_k = mean_error(np.where(valid[:, :, None] & valid[:, None, :], E, np.nan))
    e_k = np.where(invalid, np.nan, e_k)
    # (compiled, the cross sums of every start are not kept: the matches recompute theirs)
    sums = model.segment_sums(filled, all_starts=False)
    _, residual = model.match_segments(sums, np.zeros(k.shape[0], dtype=int))
    residual = np.where(invalid, np.nan, residual)
    # the contact GLRT against the training frames nearest over all gratings (no rotation)
    zw0 = sums.zw[:, :, 0] if sums.zw is not None else sums.zw0
    d2_all = sums.zz[:, :1] + sums.ww[None, :, 0] - 2.0 * zw0.real
    glrt = np.where(invalid, np.nan, glrt_statistic(model, filled, d2_all))
    rotate = settings.rotation
    # (DiC segments the measured moment with the datasheet, as its own RMSE threshold is
    # calibrated; the free-space stiffness is part of the proposed method)
    stiffness = settings.stiffness if settings.method == "proposed" else "datasheet"
    ei = stiffness_at_gratings(model, stiffness) if settings.domain != "curvature" else np.ones(n)

    def moment_of(k_ext):
        return k_ext * ei[None, :, None]

    def k_act_for(v):
        if settings.actuation == "mean":
            return actuation_curvature(profiles, v)
        start = np.minimum(v + 1 + KACT_MARGIN_GRATINGS, n - 1)
        return model.match_segments(sums, start, rotate=rotate)[0]

    hinge = settings.refine == "hinge"
    n_frames = k.shape[0]
    found = np.zeros(n_frames, dtype=bool)
    consistency = settings.distal == "consistency" and model.consistency_threshold is not None
    if consistency:
        bad = (model.segment_consistency(sums, rotate=rotate)
               > model.consistency_threshold[None])
        found = bad.any(axis=1)
        last_bad = n - 1 - np.argmax(bad[:, ::-1], axis=1)
    # eq. 8 where the consistency test does not place the distal contact
    v = np.ones(n_frames, dtype=int)
    s_v = np.full(n_frames, s[1])
    todo = np.flatnonzero(~found)
    if todo.size:
        v[todo], s_v[todo], _ = locate_distal_contact(
            E[todo], s, normalization=settings.normalization,
            refine="none" if hinge else settings.refine)
    search = None
    tail_min = np.ones(n_frames, dtype=int)
    tail_max = np.full(n_frames, n, dtype=int)
    if consistency:
        # the contact lies distal of the last grating that is not in a free-space state
        v = np.where(found, iclip(last_bad, 1, n - 1), v)
        s_v = np.where(found, s[v], s_v)
        search = (np.where(found, 0.0, np.inf), np.where(found, CONSISTENCY_SEARCH_MM, np.inf))
        tail_min = np.where(found, iclip(last_bad + 1, 1, n), 1)
        reach = np.searchsorted(s, s[iclip(last_bad, 0, n - 1)] + CONSISTENCY_SEARCH_MM,
                                side="right")
        tail_max = np.where(found, iclip(reach, 1, n), n)
    m = int(settings.max_contacts)
    cand = np.full((k.shape[0], m), np.nan)
    joint = settings.method == "proposed" and settings.selection == "bic"
    fast_tail = joint and use_compiled() and settings.segment_on == "vector"
    if fast_tail:
        # segment_with_free_tail's loop invariants, once (its compiled kernel runs directly)
        seg_x0, seg_xs, seg_x = segment_axis(s.tobytes())
        seg_lo = iclip(np.asarray(tail_min, dtype=int), 1, n)
        seg_hi = np.minimum(np.maximum(np.asarray(tail_max, dtype=int), seg_lo), n)
    fused = (FUSED_JOINT_PASSES and fast_tail and settings.actuation != "mean" and sums.zw is None
             and model.noise_profile is not None)
    if fused:
        # the loop below in one compiled call per block (_joint_kernel: the same bits)
        v, k_act, k_ext, cand, weights = joint_passes(
            model.kernel_arrays(), sums, model.k, model.weighting == "uniform", rotate,
            filled, ei, weights_for_every_start(model, settings.domain, stiffness),
            KACT_MARGIN_GRATINGS, HINGE_ITERATIONS, s, seg_x, seg_x0, seg_xs,
            int(settings.min_segment), m, seg_lo, seg_hi, float(settings.bic_penalty),
            float(settings.noise_penalty), v)
        s_v = cand[:, 0]
        prev = v
    elif joint:
        # every contact at once (straight moment runs, then a free tail), k_act re-derived
        # from the gratings distal of the distal contact
        prev = None
        for _ in range(HINGE_ITERATIONS + 1):
            if prev is not None and np.array_equal(prev, v):
                break  # converged: another pass would repeat this one exactly
            prev = v
            k_act = k_act_for(v)
            k_ext = filled - k_act
            prof = moment_of(k_ext)
            if settings.segment_on == "magnitude":
                prof = np.linalg.norm(prof, axis=-1)
            weights = segmentation_weights(model, settings.domain,
                                           v + 1 + KACT_MARGIN_GRATINGS, stiffness)
            if fast_tail:
                cand, _ = free_tail_segmentation(
                    s, seg_x, seg_x0, seg_xs, np.where(np.isfinite(prof), prof, 0.0), weights,
                    int(settings.min_segment), m, seg_lo, seg_hi, float(settings.bic_penalty),
                    float(settings.noise_penalty))
            else:
                cand, _ = segment_with_free_tail(s, prof, max_contacts=m, weights=weights,
                                                 min_len=settings.min_segment,
                                                 tail_min=tail_min, tail_max=tail_max,
                                                 bic_penalty=settings.bic_penalty,
                                                 noise_penalty=settings.noise_penalty)
            s_v = cand[:, 0]
            v = index_at(s, s_v)
    else:
        k_act = k_act_for(v)
        k_ext = filled - k_act
        if hinge:
            # refine with the hinge fit of the external moment and re-derive k_act distal of it
            for _ in range(HINGE_ITERATIONS):
                m_ext = moment_of(k_ext)
                if search is None:
                    s_v = hinge_contact(s, m_ext, s_v)
                else:
                    s_v = hinge_contact(s, m_ext, s_v, search_mm=search)
                    search = (np.where(np.isfinite(search[0]), 10.0, np.inf), search[1])
                v = index_at(s, s_v)
                k_act = k_act_for(v)
                k_ext = filled - k_act
    m_ext = moment_of(k_ext)
    if not (joint and np.array_equal(prev, v)):
        # (after a converged joint loop the last pass's weights are these already)
        weights = segmentation_weights(model, settings.domain, v + 1 + KACT_MARGIN_GRATINGS,
                                       stiffness)
    if settings.method == "proposed":
        if not joint:
            cand[:, 0] = s_v
        if m > 1 and not joint:
            prof = m_ext if settings.segment_on == "vector" else np.linalg.norm(m_ext, axis=-1)
            seg = segment_profiles(s, prof, rmse_threshold=rmse_threshold, max_breaks=m - 1,
                                   length=v + 1, min_len=settings.min_segment,
                                   selection=settings.selection,
                                   bic_penalty=settings.bic_penalty)
            # further contacts, distal first, strictly proximal of the distal one
            further = np.where(seg.location_mm < s_v[:, None], seg.location_mm, np.nan)
            cand[:, 1:] = -np.sort(-further, axis=1)
        if settings.domain == "moment" and model.has_mechanics:
            forces, normals = shape_forces(s, filled, m_ext, cand, weights,
                                           settings.tangent_penalty)
        else:
            forces, normals = contact_forces(s, m_ext, cand, weights=weights)
    else:
        cand[:] = dic_contacts(filled * ei[None, :, None], s, rmse_threshold=rmse_threshold,
                               max_contacts=m, min_segment=settings.min_segment,
                               selection=settings.selection, bic_penalty=settings.bic_penalty)
        # DiC has no actuation model, hence no external moment: no forces, no directions
        forces = np.full(cand.shape, np.nan)
        normals = np.full((*cand.shape, 2), np.nan)
    if not joint:  # (the joint segmentation returns them sorted already)
        order = np.argsort(-np.where(np.isfinite(cand), cand, -np.inf), axis=1, kind="stable")
        cand = np.take_along_axis(cand, order, axis=1)  # NaN last, distal first
        forces = np.take_along_axis(forces, order, axis=1)
        normals = np.take_along_axis(normals, order[..., None], axis=1)
    if not model.has_mechanics or settings.domain == "curvature" or settings.method != "proposed":
        # forces need EI, and the external moment of the proposed method (DiC's measured
        # profile still holds the actuation)
        forces = np.full_like(forces, np.nan)
    # gratings the estimate relies on, for the extrapolation flag
    beyond = np.arange(n)[None, :] > np.minimum(v, n - 2)[:, None]
    outside = model.outside_range(filled) & valid
    return Analysis(
        e_k=e_k, residual=residual, glrt=glrt, candidates=cand, forces=forces, normals=normals,
        distal_index=v, outside_all=outside.any(axis=1),
        outside_distal=(outside & beyond).any(axis=1), masked=masked, invalid=invalid,
        k_act=k_act, k_ext=k_ext, error_matrix=E if keep_error_matrix else None,
    )


def fused_path(model, settings: ContactSettings) -> bool:
    """Whether :func:`analyse_frames` runs the default path in two compiled calls
    (:mod:`cathsense.contact._frame_kernel`; the same bits as its separate kernels)."""
    return (FUSED_FRAME and FUSED_JOINT_PASSES and use_compiled()
            and settings.method == "proposed" and settings.selection == "bic"
            and settings.segment_on == "vector" and settings.actuation != "mean"
            and settings.domain == "moment" and model.has_mechanics
            and model.noise_profile is not None)


def extrapolation_limit(model) -> np.ndarray:
    """The largest trained |k_i| plus ``extrapolation_radius`` (N,), once per model: a grating
    beyond it is outside (FreeSpaceModel.outside_range, the same values)."""
    limit = model.__dict__.get("_extrapolation_limit_cache")
    if limit is None:
        top = np.linalg.norm(model.training_curvature, axis=-1).max(axis=0)
        limit = np.ascontiguousarray(top + model.extrapolation_radius, dtype=float)
        limit.setflags(write=False)
        model.__dict__["_extrapolation_limit_cache"] = limit
    return limit


def fused_constants(model, settings: ContactSettings) -> dict:
    """The model's and settings' arguments of :func:`frame_prelude` and :func:`frame_joint`
    (after the frames' own), once per model and settings (cached on the model)."""
    cache = model.__dict__.setdefault("_fused_constants_cache", {})
    const = cache.get(settings)
    if const is not None:
        return const
    s = model.grating_s_mm
    parts = model.kernel_arrays()
    ww = parts[3].T  # the training suffix sums of |w|^2 (M, N), read along M contiguously
    uniform = model.weighting == "uniform"
    consistency = settings.distal == "consistency" and model.consistency_threshold is not None
    stiffness = settings.stiffness
    grid, at = shape_grid(s)
    const = {
        "prelude": (model.knn_grid(), model.k, parts[2], uniform, parts, ww,
                    model.consistency_threshold if consistency else None, settings.rotation,
                    KACT_MARGIN_GRATINGS, CONSISTENCY_SEARCH_MM, s, glrt_layout(model),
                    min(GLRT_NEIGHBOURS, model.n_training), GLRT_RIDGE),
        "joint": (parts, ww, model.k, uniform, settings.rotation,
                  np.ascontiguousarray(stiffness_at_gratings(model, stiffness), dtype=float),
                  weights_for_every_start(model, settings.domain, stiffness),
                  KACT_MARGIN_GRATINGS, HINGE_ITERATIONS, s, segment_axis(s.tobytes()),
                  int(settings.min_segment), int(settings.max_contacts),
                  float(settings.bic_penalty), float(settings.noise_penalty), grid, at,
                  float(settings.tangent_penalty), RIDGE, extrapolation_limit(model)),
    }
    cache[settings] = const
    return const


def analyse_fused(model, filled, masked, invalid, settings: ContactSettings,
                  keep_error_matrix: bool) -> Analysis:
    """:func:`analyse_frames` of the frames in two compiled calls (:func:`fused_path`)."""
    s = model.grating_s_mm
    const = fused_constants(model, settings)
    z = filled[..., 0] + 1j * filled[..., 1]  # zz exactly as FreeSpaceModel.segment_sums
    zz = np.ascontiguousarray(np.cumsum((np.abs(z) ** 2)[:, ::-1], axis=1)[:, ::-1])
    pre = frame_prelude(filled, masked, zz, invalid, *const["prelude"])
    v = pre["v"]
    if not pre["found"].all():  # eq. 8 where the consistency test does not place the contact
        todo = np.flatnonzero(~pre["found"])
        v[todo], _, _ = locate_distal_contact(
            pre["E"][todo], s, normalization=settings.normalization,
            refine="none" if settings.refine == "hinge" else settings.refine)
    v, k_act, k_ext, cand, _, forces, normals, outside_all, outside_distal = frame_joint(
        pre, filled, masked, v, *const["joint"])
    return Analysis(
        e_k=pre["e_k"], residual=pre["residual"], glrt=pre["glrt"], candidates=cand,
        forces=forces, normals=normals, distal_index=v, outside_all=outside_all,
        outside_distal=outside_distal, masked=masked, invalid=invalid, k_act=k_act,
        k_ext=k_ext, error_matrix=pre["E"] if keep_error_matrix else None,
    )


def shape_forces(s, curvature, m_ext, contacts_s_mm, weights, tangent_penalty):
    """Forces of located contacts with the measured shape (:mod:`cathsense.contact.moments`).

    Returns (magnitude (F, m) N, fiber-frame cross-section direction (F, m, 2))."""
    if use_compiled():  # the same in one compiled pass (the code below is the reference)
        grid, at = shape_grid(s)
        return shape_forces_compiled(s, grid, at, curvature, m_ext, contacts_s_mm, weights,
                                     tangent_penalty, RIDGE)
    geom = Geometry(s, curvature)
    y = np.stack([-m_ext[..., 1], m_ext[..., 0]], axis=-1)  # material components m1, m2
    fw = fit_forces(geom, y, contacts_s_mm, weights, tangent_penalty=tangent_penalty)
    ok = np.isfinite(contacts_s_mm)
    nf = geom.to_fiber(contacts_s_mm, np.where(ok[..., None], fw, 0.0))[..., :2]
    with np.errstate(invalid="ignore", divide="ignore"):
        normal = nf / np.linalg.norm(nf, axis=-1, keepdims=True)
    return np.linalg.norm(fw, axis=-1), np.where(ok[..., None], normal, np.nan)


def detection_statistic(raw: Analysis, settings: ContactSettings) -> np.ndarray:
    """The (unsmoothed) value compared with the threshold, shape (F,) (1/mm; the GLRT in
    units of the whitened free-space noise)."""
    return {"e_k": raw.e_k, "profile": raw.residual, "glrt": raw.glrt}[settings.detector]


def finalise_frames(raw: Analysis, stat: np.ndarray, threshold: float) -> ContactBatch:
    """Apply the detection decision to analysed frames."""
    in_contact = np.isfinite(stat) & (stat > threshold) & ~raw.invalid
    cand = raw.candidates
    contacts = np.where(in_contact[:, None], cand, np.nan)
    n_contacts = np.isfinite(contacts).sum(axis=1)
    extrap = np.where(in_contact, raw.outside_distal, raw.outside_all)
    extrap = extrap & ~raw.invalid
    status = np.full(in_contact.size, STATUS_OK, dtype=object)
    status[extrap] = STATUS_EXTRAPOLATED
    status[raw.masked.any(axis=1)] = STATUS_MASKED
    status[raw.invalid] = STATUS_INVALID
    return ContactBatch(
        in_contact=in_contact,
        e_k=raw.e_k,
        profile_residual=raw.residual,
        statistic=stat,
        contacts_s_mm=contacts,
        n_contacts=n_contacts,
        candidates_s_mm=cand,
        candidates_force_n=raw.forces,
        candidates_normal=raw.normals,
        distal_index=raw.distal_index,
        extrapolated=extrap,
        masked=raw.masked,
        status=status.astype(str),
        k_act=raw.k_act,
        k_ext=raw.k_ext,
        error_matrix=raw.error_matrix,
    )


def estimate_frame(raw: Analysis, stat: float, threshold: float) -> ContactEstimate:
    """``finalise_frames(raw, [stat], threshold).estimate(0)`` for a single analysed frame,
    with Python scalars instead of the batch's arrays (the same values; the stream's path)."""
    invalid = bool(raw.invalid[0])
    in_contact = math.isfinite(stat) and stat > threshold and not invalid
    masked = raw.masked[0]
    any_masked = bool(masked.any())
    if in_contact:
        cand = raw.candidates[0].tolist()
        n = sum(1 for x in cand if math.isfinite(x))
        contacts = tuple(cand[:n])
        force = raw.forces[0, :n].tolist()
        normal = raw.normals[0, :n].tolist()
    else:
        n, contacts, force, normal = 0, (), [], []
    extrap = bool(raw.outside_distal[0] if in_contact else raw.outside_all[0]) and not invalid
    status = STATUS_OK
    if extrap:
        status = STATUS_EXTRAPOLATED
    if any_masked:
        status = STATUS_MASKED
    if invalid:
        status = STATUS_INVALID
    isfinite = math.isfinite
    known = all(isfinite(x) for x in force)
    return ContactEstimate(
        in_contact=in_contact,
        e_k=float(raw.e_k[0]),
        contacts_s_mm=contacts,
        extrapolated=extrap,
        masked_gratings=tuple(np.flatnonzero(masked).tolist()) if any_masked else (),
        status=status,
        statistic=float(stat),
        contacts_force_n=tuple(force) if known else (),
        contacts_normal=tuple((a, b) for a, b in normal)
        if all(isfinite(a) and isfinite(b) for a, b in normal) else (),
    )
