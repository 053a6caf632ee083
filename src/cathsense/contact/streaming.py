"""A thin stateful wrapper for streams: one curvature frame in, one contact estimate out.

It runs exactly the batch kernel (:mod:`cathsense.contact._core`, as
:func:`cathsense.contact.localize_contacts` does) on each frame and keeps the last
``smoothing`` values of the detection statistic for the causal moving mean used in detection,
so a stream and a batch over the same frames give identical results
(tests/contact/test_streaming.py).
"""

from __future__ import annotations

from collections import deque

import numpy as np

from cathsense.contact._core import (
    analyse_frames,
    detection_statistic,
    estimate_frame,
    finalise_frames,
)
from cathsense.contact.detection import smooth_causal
from cathsense.contact.models import FreeSpaceModel
from cathsense.contact.types import ContactBatch, ContactEstimate, ContactSettings


class ContactLocalizer:
    """Streaming contact detection and localization.

    Parameters
    ----------
    model : FreeSpaceModel
        Trained and calibrated free-space model.
    settings : ContactSettings, optional
        Or its fields as keyword options (``threshold=``, ``method=``, ``smoothing=`` ...).

    Examples
    --------
    >>> loc = ContactLocalizer(model, smoothing=3)            # doctest: +SKIP
    >>> est = loc.update(curvature_frame)  # (N, 2) 1/mm      # doctest: +SKIP
    >>> est.in_contact, est.contacts_s_mm, est.contacts_force_n   # doctest: +SKIP
    """

    def __init__(self, model: FreeSpaceModel, settings: ContactSettings | None = None,
                 **options):
        if settings is None:
            settings = ContactSettings(**options)
        elif options:
            raise ValueError(f"expected settings or keyword options, got both ({sorted(options)})")
        self.model = model
        self.settings = settings
        self.threshold, self.rmse_threshold = settings.resolved(model)
        self._history: deque[float] = deque(maxlen=int(settings.smoothing))
        self.frames = 0
        self._last_parts = None
        self._last: ContactBatch | None = None

    @property
    def last(self) -> ContactBatch | None:
        """The last frame's full result (a one-frame :class:`ContactBatch`; None before the
        first frame or after :meth:`reset`), built when asked for."""
        if self._last is None and self._last_parts is not None:
            raw, value, threshold = self._last_parts
            self._last = finalise_frames(raw, np.array([value]), threshold)
        return self._last

    def reset(self) -> None:
        """Forget the statistic's history (start of a new recording)."""
        self._history.clear()
        self.frames = 0
        self._last_parts = None
        self._last = None

    def update(self, curvature_frame, *, keep_error_matrix: bool = False) -> ContactEstimate:
        """Process one frame.

        Parameters
        ----------
        curvature_frame : ndarray, shape (N, 2), 1/mm, fiber frame
            Measured curvature at the gratings (NaN entries are masked).
        keep_error_matrix : bool
            Keep E_k in :attr:`last` (for figures).

        Returns
        -------
        ContactEstimate
        """
        k = np.asarray(curvature_frame, dtype=float)
        n = self.model.n_gratings
        if k.shape != (n, 2):
            raise ValueError(f"expected curvature_frame of shape ({n}, 2), got {k.shape}")
        raw = analyse_frames(self.model, k[None], self.settings, self.rmse_threshold,
                             keep_error_matrix)
        value = float(detection_statistic(raw, self.settings)[0])
        self._history.append(value)
        if self.settings.smoothing > 1:
            # the same window arithmetic as the batch (truncated at the start in the same way)
            value = float(smooth_causal(np.array(self._history), self.settings.smoothing)[-1])
        self._last_parts = (raw, value, self.threshold)
        self._last = None
        self.frames += 1
        # (the same as self.last.estimate(0), without building the batch arrays)
        return estimate_frame(raw, value, self.threshold)
