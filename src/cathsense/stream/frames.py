"""One FBG sample -> one :class:`StreamFrame`: curvature, aligned EM, shape, contacts, status.

Pure functions (no threads): :func:`prepare_sample` does everything but the shape method,
:func:`finish_frame` attaches the solver's result, :func:`process_sample` is both in one.
The engine (:mod:`cathsense.stream.engine`) runs them; the worker pool
(:mod:`cathsense.stream.workers`) runs the solver part elsewhere.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace

import numpy as np

from cathsense.fiber import fill_masked_gratings, masked_curvature_from_wavelengths
from cathsense.shape.types import ShapeEstimate
from cathsense.status import STATUS_BAD_FBG, STATUS_ERROR, STATUS_NO_EM, STATUS_OK
from cathsense.stream.sources import FBGSample
from cathsense.tracker.live import LivePoses

log = logging.getLogger(__name__)

#: Exceptions of a shape method that make an ``error`` frame (anything else is a bug and
#: stops the stream).
SHAPE_ERRORS = (ValueError, ArithmeticError, np.linalg.LinAlgError)


@dataclass(frozen=True)
class StreamFrame:
    """One processed FBG sample, as published to the sinks.

    Attributes
    ----------
    index : int
        Engine frame number (0, 1, ... over processed frames).
    sample : FBGSample
    t_enter : float, s, time.monotonic()
        When the sample entered the engine.
    curvature : ndarray, shape (N, 2), 1/mm, fiber frame, at the gratings
        NaN at gratings whose peak was lost (``sample.wavelengths_nm`` NaN there).
    sensor_positions_mm, sensor_tangents : ndarray, shape (m, 3), {em}; NaN where invalid
    sensor_valid : ndarray of bool, shape (m,)
    shape : ShapeEstimate or None
        None for an EM-less or failed frame.
    contact : object or None
        ``ContactEstimate`` when a contact model is used.
    status : str
        The shape's status (``cathsense.status``), ``no_em``, ``bad_fbg`` or ``error``.
    info : dict
        ``{"error": message}`` for an ``error`` frame.
    """

    index: int
    sample: FBGSample
    t_enter: float
    curvature: np.ndarray
    sensor_positions_mm: np.ndarray
    sensor_tangents: np.ndarray
    sensor_valid: np.ndarray
    shape: ShapeEstimate | None
    contact: object | None
    status: str
    info: dict = field(default_factory=dict, compare=False)

    @property
    def time_s(self) -> float:
        return self.sample.time_s

    @property
    def em_valid(self) -> bool:
        valid = np.asarray(self.sensor_valid)
        return valid.size > 0 and bool(valid.all())


def prepare_sample(sample: FBGSample, poses: LivePoses, frame_row: int, *, reference_nm,
                   layout, contact=None, strain_mode: str = "central", index: int = 0,
                   t_enter: float = 0.0, want_shape: bool = True) -> tuple[StreamFrame, bool]:
    """Everything of :func:`process_sample` but the shape method.

    A lost peak (NaN wavelength, any core) at one grating masks that grating: its curvature
    row is NaN (:func:`cathsense.fiber.masked_curvature_from_wavelengths`; contacts see it so)
    and the frame goes on; the shape method gets the row filled by
    :func:`cathsense.fiber.fill_masked_gratings`. The frame is ``bad_fbg`` only when every
    grating is lost or a value is infinite.

    Returns
    -------
    frame : StreamFrame
        ``shape`` None; status ``ok`` when a shape is still to be computed.
    run : bool
        Whether the shape method should run (usable FBG sample, every sensor valid).
    """
    w = np.asarray(sample.wavelengths_nm, dtype=np.float64)
    p = poses.positions_mm[frame_row]
    t = poses.tangents[frame_row]
    ok = poses.sensor_valid[frame_row]
    lost = np.isnan(w).any(axis=0)  # (N,): a grating with a lost peak on any core
    if np.any(np.isinf(w)) or lost.all():
        n = layout.n_gratings
        return StreamFrame(index, sample, t_enter, np.full((n, 2), np.nan), p, t, ok, None,
                           None, STATUS_BAD_FBG), False
    k = masked_curvature_from_wavelengths(w, reference_nm, layout, mode=strain_mode)
    contact_est = contact.update(k) if contact is not None else None
    if not (ok.size and np.all(ok)) or not want_shape:
        return StreamFrame(index, sample, t_enter, k, p, t, ok, None, contact_est,
                           STATUS_NO_EM), False
    return StreamFrame(index, sample, t_enter, k, p, t, ok, None, contact_est, STATUS_OK), True


def finish_frame(frame: StreamFrame, shape: ShapeEstimate | None = None,
                 error: BaseException | None = None) -> StreamFrame:
    """Attach the shape method's result (or its error) to a prepared frame."""
    if error is not None:
        log.warning("frame %d: shape method failed: %s", frame.index, error)
        return replace(frame, status=STATUS_ERROR, info={"error": str(error)})
    return replace(frame, shape=shape, status=shape.status)


def process_sample(sample: FBGSample, poses: LivePoses, frame_row: int, *, reference_nm,
                   layout, solver, contact=None, strain_mode: str = "central", index: int = 0,
                   t_enter: float = 0.0) -> StreamFrame:
    """One FBG sample -> one :class:`StreamFrame` (curvature, shape, contacts, status).

    Parameters
    ----------
    sample : FBGSample
    poses : LivePoses
        Aligned EM poses; row ``frame_row`` is this sample's.
    reference_nm : ndarray, shape (n_cores, N), nm
    layout : FiberLayout
    solver : FrameSolver or None
        ``solver.solve(curvature (N, 2), positions_mm (m, 3), tangents (m, 3)) ->
        ShapeEstimate`` (:func:`cathsense.shape.methods.open_solver`); None: no shape.
    contact : object with ``update(curvature (N, 2)) -> ContactEstimate``, optional
    """
    frame, run = prepare_sample(sample, poses, frame_row, reference_nm=reference_nm,
                                layout=layout, contact=contact, strain_mode=strain_mode,
                                index=index, t_enter=t_enter, want_shape=solver is not None)
    if not run:
        return frame
    try:
        shape = solver.solve(fill_masked_gratings(frame.curvature, layout.grating_s_mm),
                             frame.sensor_positions_mm, frame.sensor_tangents)
    except SHAPE_ERRORS as exc:
        solver.reset()  # a failed solve leaves no warm start behind
        return finish_frame(frame, error=exc)
    return finish_frame(frame, shape)
