"""Load the catheter TOML of CONVENTIONS.md into a validated :class:`CatheterConfig`.

Every error is a :class:`ConfigError` (a ``ValueError``) whose one-line message names the file,
the key (``fiber.core_radius_um``), what was expected and what was found. Unknown keys are
rejected with the nearest valid key suggested. The accepted keys are listed in
``docs/formats.md``.
"""

from __future__ import annotations

import difflib
import math
import sys
from pathlib import Path

import numpy as np

from cathsense.layout import CatheterConfig, FiberLayout, TrackerLayout

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - exercised on Python 3.10 only
    import tomli as tomllib

__all__ = ["ConfigError", "load_config"]

#: Valid keys of each table; values are short descriptions used in error messages.
_FIBER_KEYS = {
    "core_angles_deg": "list of at least 3 outer core angles in degrees",
    "core_radius_um": "positive number (micrometres)",
    "strain_sensitivity": "positive number",
    "grating_count": "integer >= 2",
    "grating_spacing_mm": "positive number (millimetres)",
    "grating_s_mm": "strictly increasing list of at least 2 arc lengths in mm",
    "central_core": "true or false",
}
_TRACKER_KEYS = {
    "sensor_s_mm": "strictly increasing list of sensor arc lengths in mm",
}
_TABLES = {"fiber": _FIBER_KEYS, "tracker": _TRACKER_KEYS}
#: Tolerance for a sensor lying just outside the grating range because of rounding, mm.
_SENSOR_RANGE_TOL_MM = 1e-9


class ConfigError(ValueError):
    """A catheter configuration file is invalid.

    Attributes
    ----------
    path : str
        The configuration file.
    key : str or None
        Dotted key at fault (``"fiber.core_radius_um"``), or ``None`` for file-level errors.
    """

    def __init__(self, path, key: str | None, message: str):
        self.path = str(path)
        self.key = key
        where = f"{self.path}: " + (f"key {key}: " if key else "")
        super().__init__(where + message)


def _suggest(word: str, valid) -> str:
    close = difflib.get_close_matches(word, list(valid), n=1, cutoff=0.5)
    return f" (did you mean {close[0]!r}?)" if close else ""


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _number(path, key, value, *, positive=False) -> float:
    if not _is_number(value):
        raise ConfigError(path, key, f"expected a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise ConfigError(path, key, f"expected a finite number, got {value!r}")
    if positive and v <= 0:
        raise ConfigError(path, key, f"expected a positive number, got {value!r}")
    return v


def _number_list(path, key, value, *, min_len) -> np.ndarray:
    if not isinstance(value, list):
        raise ConfigError(path, key, f"expected a list of numbers, got {value!r}")
    if len(value) < min_len:
        raise ConfigError(
            path, key, f"expected a list of at least {min_len} numbers, got {len(value)}"
        )
    for i, v in enumerate(value):
        if not _is_number(v) or not math.isfinite(float(v)):
            raise ConfigError(path, key, f"expected a finite number at index {i}, got {v!r}")
    return np.asarray(value, dtype=np.float64)


def _strictly_increasing(path, key, arr: np.ndarray) -> None:
    bad = np.flatnonzero(np.diff(arr) <= 0)
    if bad.size:
        i = int(bad[0]) + 1
        raise ConfigError(
            path,
            key,
            f"expected strictly increasing values, got {arr[i]:g} at index {i} "
            f"after {arr[i - 1]:g}",
        )


def _check_keys(path, data: dict) -> None:
    for table, value in data.items():
        if table not in _TABLES:
            raise ConfigError(
                path,
                table,
                f"unknown table [{table}]{_suggest(table, _TABLES)}; "
                f"expected one of {', '.join(f'[{t}]' for t in _TABLES)}",
            )
        if not isinstance(value, dict):
            raise ConfigError(path, table, f"expected a table [{table}], got {value!r}")
        valid = _TABLES[table]
        for key in value:
            if key not in valid:
                all_keys = {**valid, **{f"{t}.{k}": 0 for t in _TABLES for k in _TABLES[t]}}
                raise ConfigError(
                    path,
                    f"{table}.{key}",
                    f"unknown key{_suggest(key, all_keys)}; "
                    f"valid keys of [{table}] are {', '.join(valid)}",
                )


def _fiber_from_table(path, fib: dict) -> FiberLayout:
    for key in ("core_angles_deg", "core_radius_um", "strain_sensitivity"):
        if key not in fib:
            raise ConfigError(
                path, f"fiber.{key}", f"missing required key; expected {_FIBER_KEYS[key]}"
            )
    angles_deg = _number_list(path, "fiber.core_angles_deg", fib["core_angles_deg"], min_len=3)
    wrapped = np.mod(angles_deg, 360.0)
    if np.unique(np.round(wrapped, 9)).size != wrapped.size:
        raise ConfigError(
            path,
            "fiber.core_angles_deg",
            f"expected distinct core angles (modulo 360), got {fib['core_angles_deg']!r}",
        )
    radius_mm = _number(path, "fiber.core_radius_um", fib["core_radius_um"], positive=True) * 1e-3
    sens = _number(path, "fiber.strain_sensitivity", fib["strain_sensitivity"], positive=True)
    central = fib.get("central_core", True)
    if not isinstance(central, bool):
        raise ConfigError(path, "fiber.central_core", f"expected true or false, got {central!r}")

    has_list = "grating_s_mm" in fib
    has_uniform = "grating_count" in fib or "grating_spacing_mm" in fib
    if has_list and has_uniform:
        raise ConfigError(
            path,
            "fiber.grating_s_mm",
            "expected either grating_s_mm or grating_count with grating_spacing_mm, got both",
        )
    if has_list:
        key = "fiber.grating_s_mm"
        grating_s = _number_list(path, key, fib["grating_s_mm"], min_len=2)
        _strictly_increasing(path, key, grating_s)
    else:
        for key in ("grating_count", "grating_spacing_mm"):
            if key not in fib:
                raise ConfigError(
                    path,
                    f"fiber.{key}",
                    "missing required key; expected grating_count and grating_spacing_mm, "
                    "or grating_s_mm",
                )
        count = fib["grating_count"]
        if not isinstance(count, int) or isinstance(count, bool) or count < 2:
            raise ConfigError(
                path, "fiber.grating_count", f"expected an integer >= 2, got {count!r}"
            )
        spacing = _number(
            path, "fiber.grating_spacing_mm", fib["grating_spacing_mm"], positive=True
        )
        grating_s = spacing * np.arange(count, dtype=np.float64)  # first grating at s = 0
    return FiberLayout(
        core_angles_rad=np.deg2rad(angles_deg),
        core_radius_mm=radius_mm,
        strain_sensitivity=sens,
        grating_s_mm=grating_s,
        has_central_core=central,
    )


def _tracker_from_table(path, trk: dict, fiber: FiberLayout) -> TrackerLayout:
    if "sensor_s_mm" not in trk:
        raise ConfigError(
            path,
            "tracker.sensor_s_mm",
            f"missing required key; expected {_TRACKER_KEYS['sensor_s_mm']}",
        )
    key = "tracker.sensor_s_mm"
    sensor_s = _number_list(path, key, trk["sensor_s_mm"], min_len=1)
    _strictly_increasing(path, key, sensor_s)
    lo, hi = float(fiber.grating_s_mm[0]), float(fiber.grating_s_mm[-1])
    outside = np.flatnonzero(
        (sensor_s < lo - _SENSOR_RANGE_TOL_MM) | (sensor_s > hi + _SENSOR_RANGE_TOL_MM)
    )
    if outside.size:
        i = int(outside[0])
        raise ConfigError(
            path,
            key,
            f"expected every sensor within the grating range [{lo:g}, {hi:g}] mm, "
            f"got {sensor_s[i]:g} mm at index {i}",
        )
    return TrackerLayout(sensor_s_mm=np.clip(sensor_s, lo, hi))


def load_config(path) -> CatheterConfig:
    """Load and validate a catheter configuration file (TOML, CONVENTIONS.md).

    Degrees become radians (``core_angles_deg``), micrometres become millimetres
    (``core_radius_um``). The gratings are given either by ``grating_count`` and
    ``grating_spacing_mm`` (first grating at s = 0) or by ``grating_s_mm``, not both. The
    optional ``[fiber] central_core = false`` declares a fiber without a central core. The
    ``[tracker]`` table is optional (contact sensing needs no EM sensors); when present, every
    ``sensor_s_mm`` must lie within the gratings' arc-length range.

    Parameters
    ----------
    path : str or os.PathLike
        The TOML file.

    Returns
    -------
    CatheterConfig
        With ``source`` set to the file path.

    Raises
    ------
    FileNotFoundError
        If the file does not exist.
    ConfigError
        For a syntax error, an unknown table or key (nearest valid key suggested), a missing
        key, or a value of the wrong type or range.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: configuration file not found")
    try:
        with path.open("rb") as fh:
            data = tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(path, None, f"expected valid TOML, got a syntax error: {exc}") from exc
    except UnicodeDecodeError as exc:
        raise ConfigError(path, None, f"expected UTF-8 text, got {exc.reason}") from exc
    _check_keys(path, data)
    if "fiber" not in data:
        raise ConfigError(path, "fiber", "missing required table [fiber]")
    try:
        fiber = _fiber_from_table(path, data["fiber"])
        tracker = (
            _tracker_from_table(path, data["tracker"], fiber)
            if "tracker" in data
            else TrackerLayout()
        )
    except ConfigError:
        raise
    except ValueError as exc:  # a layout invariant not covered above
        raise ConfigError(path, None, str(exc)) from exc
    return CatheterConfig(fiber=fiber, tracker=tracker, source=str(path))
