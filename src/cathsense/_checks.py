"""Input validation helpers used at every public boundary of the numerical core.

They convert to float64 and raise ``ValueError`` naming what was expected and what came,
never ``assert`` (which vanishes under ``python -O``).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from cathsense.errors import InputError


def _shape_str(shape: Sequence[int | None]) -> str:
    inner = ", ".join("n" if d is None else str(d) for d in shape)
    return "(" + inner + ("," if len(shape) == 1 else "") + ")"


def check_array(
    x,
    name: str,
    shape: Sequence[int | None] | None = None,
    *,
    finite: bool = True,
    leading: bool = False,
    min_len: int | None = None,
) -> np.ndarray:
    """Return ``x`` as a float64 array, checked against ``shape``.

    Parameters
    ----------
    x : array_like
        The value to check.
    name : str
        Name used in the error message, e.g. ``"curvature"``.
    shape : sequence of int or None, optional
        Expected trailing shape; ``None`` entries accept any size.
    finite : bool
        Reject NaN and inf.
    leading : bool
        Allow any number of extra leading (batch) axes before ``shape``.
    min_len : int, optional
        Minimum size of the first axis of ``shape``.
    """
    try:
        arr = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(f"expected {name} to be numeric, got {type(x).__name__}") from exc
    if shape is not None:
        shape = tuple(shape)
        tail = arr.shape[arr.ndim - len(shape):] if arr.ndim >= len(shape) else None
        ok = tail is not None and (leading or arr.ndim == len(shape))
        if ok:
            ok = all(e is None or e == g for e, g in zip(shape, tail, strict=True))
        if not ok:
            exp = ("(..., " + _shape_str(shape)[1:]) if leading else _shape_str(shape)
            raise InputError(f"expected {name} of shape {exp}, got {arr.shape}")
        if min_len is not None and arr.shape[arr.ndim - len(shape)] < min_len:
            raise InputError(
                f"expected {name} with at least {min_len} entries along axis "
                f"{arr.ndim - len(shape)}, got {arr.shape}"
            )
    if finite and not np.isfinite(arr).all():
        bad = np.argwhere(~np.isfinite(arr))[0]
        where = tuple(int(i) for i in bad)
        raise InputError(f"{name} contains NaN or inf (first at index {where})")
    return arr


def check_positive(value, name: str, *, allow_zero: bool = False) -> float:
    """Return ``value`` as float, requiring it to be finite and > 0 (or >= 0)."""
    try:
        v = float(value)
    except (TypeError, ValueError) as exc:
        raise InputError(f"expected {name} to be a number, got {value!r}") from exc
    if not np.isfinite(v) or (v < 0 if allow_zero else v <= 0):
        rel = ">= 0" if allow_zero else "> 0"
        raise InputError(f"expected {name} {rel}, got {v}")
    return v


def check_increasing(x: np.ndarray, name: str, *, strict: bool = True) -> np.ndarray:
    """Require a 1-D array to be (strictly) increasing."""
    d = np.diff(x)
    bad = np.flatnonzero(d <= 0) if strict else np.flatnonzero(d < 0)
    if bad.size:
        i = int(bad[0])
        word = "strictly increasing" if strict else "non-decreasing"
        raise InputError(f"expected {name} {word}, but entry {i + 1} ({x[i + 1]}) follows {x[i]}")
    return x
