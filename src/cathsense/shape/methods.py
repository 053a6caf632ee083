"""The one registry of shape methods: names, options (defaults, choices) and how to run them.

Every caller that picks a shape method by name (the CLI, the stream, the experiments, the
benchmarks) asks this module; no other module of ``src/`` holds a method name. A method is a
:class:`ShapeMethodSpec`: its name, a one-line summary, its options (:class:`OptionSpec`, from
which the CLI generates its arguments), the number of EM sensors it needs, a factory of
per-recording solvers (:func:`open_solver`) and, where it has one, a batch fast path used by
:func:`reconstruct_frames`.

Methods:

- ``classic``: integrate the FBG curvature and register the shape onto the EM poses (seed paper
  II-B; :func:`cathsense.shape.reconstruct_classic`).
- ``bezier``: the paper's EM + FBG fusion, one Bezier curve per pair of consecutive EM sensors
  (seed paper II-C; :func:`cathsense.shape.reconstruct_bezier`).
- ``emt``: EM-only, one length-matched cubic Bezier per pair of sensors (no fiber data;
  :func:`cathsense.shape.reconstruct_emt`).
- ``joint``: the joint EM + FBG estimator, one robust MAP fit per frame of the fiber's twist
  profile, a curvature gain, the sensors' mounting offsets and the pose, warm-started from the
  previous frame (:class:`cathsense.shape.joint.JointSolver`, issue 10).

The implementations import their name constant from here (``CLASSIC``, ``BEZIER`` ...); this
module imports them only inside the solver factories, so that either can be imported first.
A new method adds its constant, its option specs and one entry to :data:`SHAPE_METHODS`.

Examples
--------
>>> from cathsense.shape.methods import reconstruct_frames
>>> estimates = reconstruct_frames("bezier", curvature, grating_s_mm, sensor_s_mm,
...                                positions_mm, tangents, degree=3)  # doctest: +SKIP
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from cathsense.curves.integration import INTEGRATION_METHODS
from cathsense.curves.interpolation import INTERPOLATION_METHODS
from cathsense.errors import InputError
from cathsense.shape.types import ShapeEstimate
from cathsense.status import STATUS_NO_EM

__all__ = [
    "BEZIER",
    "BEZIER_JACOBIANS",
    "BEZIER_PARAMETERIZATIONS",
    "BEZIER_SOLVERS",
    "CLASSIC",
    "DEFAULT_SHAPE_METHOD",
    "EMT",
    "JOINT",
    "JOINT_MODELS",
    "JOINT_ROBUST_LOSSES",
    "SHAPE_METHODS",
    "FrameSolver",
    "OptionSpec",
    "ShapeMethodSpec",
    "get_shape_method",
    "iter_frames",
    "layout_options",
    "no_em_estimate",
    "open_solver",
    "reconstruct_frames",
    "resolve_shape_options",
    "shape_method_names",
]

#: Method names (the ``method`` of a ShapeEstimate and of the shapes CSV).
CLASSIC = "classic"
BEZIER = "bezier"
EMT = "emt"
JOINT = "joint"

#: Least-squares solvers of the bezier method (``scipy.optimize.least_squares``).
BEZIER_SOLVERS = ("lm", "trf")
#: Bezier parameter of the curvature samples (docs/fusion.md).
BEZIER_PARAMETERIZATIONS = ("uniform", "arclength")
#: Jacobian of the bezier residuals: closed form, or scipy's finite differences.
BEZIER_JACOBIANS = ("analytic", "2-point")

#: Twist models of the joint method: chosen per frame, or fixed.
JOINT_MODELS = ("auto", "none", "low", "rich")
#: Robust losses of the joint method's per-sensor EM residuals.
JOINT_ROBUST_LOSSES = ("cauchy", "huber", "none")

#: Frames per call of a batch fast path in :func:`iter_frames` (bounded memory; results depend
#: on it only by rounding, ~1e-13 mm, through the vectorised products).
CHUNK_FRAMES = 256


@dataclass(frozen=True)
class OptionSpec:
    """One keyword option of a shape method.

    Attributes
    ----------
    name : str
        Keyword of the method's function (the CLI flag is ``--name`` with ``-`` for ``_``).
    type : type
        ``int``, ``float``, ``str`` or ``bool``; an int is accepted for a float (converted).
    default : object
        Value used when the option is not given; ``None`` (when allowed) means "the method
        decides" and is then also an accepted value.
    choices : tuple, optional
        The accepted values, if restricted.
    help : str
        One line for ``--help``.
    minimum : float, optional
        Smallest accepted value (inclusive) of a number.
    greater_than : float, optional
        A number must exceed it (exclusive bound, e.g. 0 for a positive step).
    """

    name: str
    type: type
    default: object
    choices: tuple | None = None
    help: str = ""
    minimum: float | None = None
    greater_than: float | None = None

    def check(self, value, owner: str):
        """``value`` validated (and an int converted for a float option); ValueError else.

        ``owner`` names what the option belongs to in the message, e.g. "shape method 'bezier'".
        """
        if value is None and self.default is None:
            return None
        what = f"option {self.name!r} of {owner}"
        if self.type is bool:
            ok = isinstance(value, (bool, np.bool_))
        elif self.type is int:
            ok = isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))
        elif self.type is float:
            ok = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(
                value, (bool, np.bool_))
        else:
            ok = isinstance(value, self.type)
        if not ok:
            raise InputError(
                f"expected {what} of type {self.type.__name__}, got {value!r} "
                f"({type(value).__name__})"
            )
        if self.choices is not None and value not in self.choices:
            raise InputError(f"expected {what} in {self.choices}, got {value!r}")
        if self.type in (int, float):
            if not np.isfinite(value):
                raise InputError(f"expected {what} to be finite, got {value!r}")
            if self.minimum is not None and not value >= self.minimum:
                raise InputError(f"expected {what} >= {self.minimum:g}, got {value!r}")
            if self.greater_than is not None and not value > self.greater_than:
                raise InputError(f"expected {what} > {self.greater_than:g}, got {value!r}")
        if self.type is float:
            return float(value)
        if self.type is int:
            return int(value)
        if self.type is bool:
            return bool(value)
        return value


class FrameSolver(Protocol):
    """A shape method opened for one fiber/sensor layout (:func:`open_solver`)."""

    def solve(self, curvature, positions_mm, tangents) -> ShapeEstimate:
        """One frame: curvature (N, 2) 1/mm, fiber frame; positions_mm (m, 3) mm and
        tangents (m, 3), tracker frame {em}."""

    def reset(self) -> None:
        """Forget any state carried between frames (a new recording, a gap in the data)."""


@dataclass(frozen=True)
class ShapeMethodSpec:
    """A registered shape method.

    Attributes
    ----------
    name : str
    summary : str
        One line for ``--help`` and reports.
    options : tuple of OptionSpec
    min_sensors : int
        EM sensors the method needs.
    open_solver : callable
        ``open_solver(grating_s_mm, sensor_s_mm, *, step_mm, **options) -> FrameSolver``
        (options already resolved).
    batch : callable, optional
        ``batch(curvature (F, N, 2), grating_s_mm, sensor_s_mm, positions_mm (F, m, 3),
        tangents (F, m, 3), *, step_mm, **options) -> list[ShapeEstimate]``, equal frame by
        frame to the solver's results; ``None`` when the method has no fast path.
    stateful : bool
        True when a solver carries state between frames (warm starts): frames must then be
        solved in order by one solver.
    has_sigma : bool
        True when its estimates carry a per-point ``sigma_mm`` (the shapes CSV then gets the
        ``sigma_mm`` column).
    """

    name: str
    summary: str
    options: tuple[OptionSpec, ...]
    min_sensors: int
    open_solver: Callable[..., FrameSolver]
    batch: Callable[..., list[ShapeEstimate]] | None = None
    stateful: bool = False
    has_sigma: bool = False

    def option(self, name: str) -> OptionSpec:
        """The spec of one option (KeyError if the method has none of that name)."""
        for opt in self.options:
            if opt.name == name:
                return opt
        raise KeyError(name)

    def defaults(self) -> dict:
        """Every option at its default."""
        return {opt.name: opt.default for opt in self.options}


class FunctionSolver:
    """A stateless :class:`FrameSolver`: calls ``function(curvature, grating_s_mm, sensor_s_mm,
    positions_mm, tangents, step_mm=..., **options)`` per frame."""

    def __init__(self, function, grating_s_mm, sensor_s_mm, *, step_mm: float = 1.0,
                 **options):
        self.function = function
        self.grating_s_mm = np.asarray(grating_s_mm, dtype=float)
        self.sensor_s_mm = np.asarray(sensor_s_mm, dtype=float)
        self.step_mm = step_mm
        self.options = options

    def solve(self, curvature, positions_mm, tangents) -> ShapeEstimate:
        return self.function(curvature, self.grating_s_mm, self.sensor_s_mm, positions_mm,
                             tangents, step_mm=self.step_mm, **self.options)

    def reset(self) -> None:
        """Nothing to forget."""


# ------------------------------------------------------------------------------- classic
def _open_classic(grating_s_mm, sensor_s_mm, *, step_mm=1.0, **options) -> FrameSolver:
    from cathsense.shape.classic import reconstruct_classic

    return FunctionSolver(reconstruct_classic, grating_s_mm, sensor_s_mm, step_mm=step_mm,
                          **options)


def _classic_batch(curvature, grating_s_mm, sensor_s_mm, positions_mm, tangents, *,
                   step_mm=1.0, **options) -> list[ShapeEstimate]:
    from cathsense.shape.classic import reconstruct_classic_batch

    return reconstruct_classic_batch(curvature, grating_s_mm, sensor_s_mm, positions_mm,
                                     tangents, step_mm=step_mm, **options).estimates()


_CLASSIC_OPTIONS = (
    OptionSpec("integration", str, "exponential", INTEGRATION_METHODS,
               "curvature integration: exponential map or Frenet-Serret (eq. 5)"),
    OptionSpec("interpolation", str, "cubic", INTERPOLATION_METHODS,
               "curvature interpolation along s between the gratings"),
    OptionSpec("tangent_lever_mm", float, None, None,
               "lever of the tangent points in the registration, mm (default: half the mean "
               "sensor spacing)", minimum=0.0),
    OptionSpec("max_sensor_residual_mm", float, None, None,
               "largest registration residual at a sensor before a frame is 'inconsistent', "
               "mm (default: 5 percent of the sensors' arc length)", greater_than=0.0),
)


# -------------------------------------------------------------------------------- bezier
def _open_bezier(grating_s_mm, sensor_s_mm, *, step_mm=1.0, **options) -> FrameSolver:
    from cathsense.shape.bezier import reconstruct_bezier

    return FunctionSolver(reconstruct_bezier, grating_s_mm, sensor_s_mm, step_mm=step_mm,
                          **options)


def _bezier_batch(curvature, grating_s_mm, sensor_s_mm, positions_mm, tangents, *,
                  step_mm=1.0, **options) -> list[ShapeEstimate]:
    from cathsense.shape.bezier import reconstruct_bezier_batch

    return reconstruct_bezier_batch(curvature, grating_s_mm, sensor_s_mm, positions_mm,
                                    tangents, step_mm=step_mm, **options)


_BEZIER_OPTIONS = (
    OptionSpec("degree", int, 4, None, "Bezier degree n >= 3 (the paper: 3 and 4)", minimum=3),
    OptionSpec("solver", str, "lm", BEZIER_SOLVERS,
               "least-squares solver: Levenberg-Marquardt or trust-region reflective"),
    OptionSpec("parameterization", str, "uniform", BEZIER_PARAMETERIZATIONS,
               "Bezier parameter of the curvature samples (uniform: the paper's eq. 9)"),
    OptionSpec("alpha", float, 1.0, None, "weight of the length term (eq. 7), dimensionless",
               minimum=0.0),
    OptionSpec("beta", float, 1.0, None, "weight of the curvature term (eq. 7), dimensionless",
               minimum=0.0),
    OptionSpec("sample_step_mm", float, 1.0, None,
               "spacing of the curvature samples along a segment, mm", greater_than=0.0),
    OptionSpec("interpolation", str, "cubic", INTERPOLATION_METHODS,
               "curvature interpolation along s (samples and classic initial guess)"),
    OptionSpec("jacobian", str, "analytic", BEZIER_JACOBIANS,
               "closed-form Jacobian or finite differences"),
    OptionSpec("max_nfev", int, 200, None, "residual evaluations per solve", minimum=1),
    OptionSpec("tol", float, 1e-5, None, "ftol = xtol = gtol of least_squares",
               greater_than=0.0),
    OptionSpec("joint_solve", bool, None, None,
               "all segments of a frame in one least_squares call (default: for trf + "
               "uniform)"),
)


# ----------------------------------------------------------------------------------- emt
def _emt_frame(curvature, grating_s_mm, sensor_s_mm, positions_mm, tangents, *,
               step_mm=1.0) -> ShapeEstimate:
    from cathsense.shape.emt import reconstruct_emt

    return reconstruct_emt(sensor_s_mm, positions_mm, tangents, step_mm=step_mm)


def _open_emt(grating_s_mm, sensor_s_mm, *, step_mm=1.0, **options) -> FrameSolver:
    return FunctionSolver(_emt_frame, grating_s_mm, sensor_s_mm, step_mm=step_mm, **options)


# --------------------------------------------------------------------------------- joint
def _open_joint(grating_s_mm, sensor_s_mm, *, step_mm=1.0, **options) -> FrameSolver:
    from cathsense.shape.joint import JointSolver

    return JointSolver(grating_s_mm, sensor_s_mm, step_mm=step_mm, **options)


_JOINT_OPTIONS = (
    OptionSpec("position_sigma_mm", float, 0.5, None,
               "EM position noise per axis, mm ([tracker] position_sigma_mm)"),
    OptionSpec("tangent_sigma_deg", float, 0.3, None,
               "EM tangent noise, deg ([tracker] tangent_sigma_deg)"),
    OptionSpec("model", str, "auto", JOINT_MODELS,
               "twist model: chosen per frame by evidence, none, low-order, or rich spline"),
    OptionSpec("twist_knots", int, 7, None, "knots of the rich twist spline (>= 6)"),
    OptionSpec("twist_sigma_deg", float, 90.0, None,
               "prior of the low-order twist coefficients, deg"),
    OptionSpec("twist_knot_sigma_deg", float, 120.0, None,
               "prior of the rich spline's knot values, deg"),
    OptionSpec("twist_smooth_deg", float, 45.0, None,
               "prior of the rich spline's second differences, deg"),
    OptionSpec("gain_sigma", float, 0.02, None,
               "prior of the curvature gain (core radius, strain sensitivity)"),
    OptionSpec("offset_sigma_mm", float, 1.0, None, "prior of the sensor mounting offsets, mm"),
    OptionSpec("offset_bound_mm", float, 3.0, None, "bound of the sensor mounting offsets, mm"),
    OptionSpec("correction_knots", int, 0, None,
               "knots of a smooth curvature correction per component (0: none, else >= 4)"),
    OptionSpec("curvature_sigma_per_m", float, 0.5, None,
               "prior of the curvature correction, 1/m (divided by fiber_weight)"),
    OptionSpec("fiber_weight", float, 1.0, None,
               "trust in the fiber's curvature (scales the correction's prior)"),
    OptionSpec("robust", str, "cauchy", JOINT_ROBUST_LOSSES,
               "robust loss of each sensor's EM residual"),
    OptionSpec("robust_scale", float, 3.0, None,
               "normalised residual at which the robust loss bends"),
    OptionSpec("consistency_threshold", float, 4.0, None,
               "per-sensor normalised residual above which a frame is 'inconsistent'"),
    OptionSpec("fit_step_mm", float, 2.0, None,
               "integration step of the fit at the sensors, mm (the output uses step_mm)"),
    OptionSpec("multistart_step_deg", float, 30.0, None,
               "spacing of the tip-twist starts in [-90, 90] deg at a global start"),
    OptionSpec("max_iter", int, 100, None, "Levenberg-Marquardt iterations per fit"),
    OptionSpec("uncertainty", bool, True, None, "compute the per-point 1-sigma uncertainty"),
    OptionSpec("model_average", bool, True, None,
               "output the evidence-weighted mixture of the near-tied twist hypotheses"),
)


#: The registered shape methods by name.
SHAPE_METHODS: dict[str, ShapeMethodSpec] = {
    CLASSIC: ShapeMethodSpec(
        CLASSIC, "integrate the FBG curvature, register the shape onto the EM poses (II-B)",
        _CLASSIC_OPTIONS, 2, _open_classic, batch=_classic_batch),
    BEZIER: ShapeMethodSpec(
        BEZIER, "EM + FBG fusion: one Bezier curve per pair of EM sensors (II-C)",
        _BEZIER_OPTIONS, 2, _open_bezier, batch=_bezier_batch),
    EMT: ShapeMethodSpec(
        EMT, "EM only: one length-matched cubic Bezier per pair of EM sensors", (), 2,
        _open_emt),
    JOINT: ShapeMethodSpec(
        JOINT, "joint EM + FBG fit of twist, gain, sensor offsets and pose (robust MAP)",
        _JOINT_OPTIONS, 2, _open_joint, stateful=True, has_sigma=True),
}

#: The method of the CLI, the stream and the demo when none is named: the joint estimator
#: (issue 10; C1's tuning-bench sweep: never worse than its better input but at two points).
DEFAULT_SHAPE_METHOD = JOINT


def shape_method_names() -> tuple[str, ...]:
    """Names of the registered shape methods, in registration order."""
    return tuple(SHAPE_METHODS)


def get_shape_method(name: str) -> ShapeMethodSpec:
    """The spec of a shape method; ValueError naming the known methods otherwise."""
    spec = SHAPE_METHODS.get(name) if isinstance(name, str) else None
    if spec is None:
        raise InputError(f"expected a shape method in {shape_method_names()}, got {name!r}")
    return spec


def resolve_shape_options(name: str, options: dict | None = None) -> dict:
    """A method's options validated and completed with the defaults.

    Parameters
    ----------
    name : str
        A registered method.
    options : dict, optional
        Option values by name; each is checked against its :class:`OptionSpec` (type,
        choices). Unknown names are rejected.

    Returns
    -------
    dict
        Every option of the method, given or default (a new dict).
    """
    spec = get_shape_method(name)
    options = dict(options or {})
    known = {opt.name for opt in spec.options}
    unknown = sorted(set(options) - known)
    if unknown:
        raise InputError(
            f"expected options of shape method {name!r} among {tuple(sorted(known))}, got "
            f"{', '.join(map(repr, unknown))}"
        )
    owner = f"shape method {name!r}"
    return {opt.name: opt.check(options[opt.name], owner) if opt.name in options
            else opt.default for opt in spec.options}


def open_solver(name: str, grating_s_mm, sensor_s_mm, *, step_mm: float = 1.0,
                **options) -> FrameSolver:
    """A method opened for one layout: ``.solve(curvature, positions_mm, tangents)`` per frame.

    Parameters
    ----------
    name : str
        A registered method.
    grating_s_mm : ndarray, shape (N,), mm
        Arc length of the gratings.
    sensor_s_mm : ndarray, shape (m,), mm
        Arc length of the EM sensors.
    step_mm : float, mm
        Spacing of the output points along s.
    **options
        The method's options (:func:`resolve_shape_options`).

    Returns
    -------
    FrameSolver
        ``solve(curvature (N, 2) 1/mm fiber frame, positions_mm (m, 3) mm {em}, tangents
        (m, 3) {em}) -> ShapeEstimate`` and ``reset()``.
    """
    spec = get_shape_method(name)
    resolved = resolve_shape_options(name, options)
    return spec.open_solver(grating_s_mm, sensor_s_mm, step_mm=step_mm, **resolved)


def layout_options(name: str, tracker) -> dict:
    """The options of a method that the catheter's description supplies (its EM noise).

    A method option named ``position_sigma_mm`` takes ``tracker.position_sigma_mm`` and one
    named ``tangent_sigma_deg`` takes ``tracker.tangent_sigma_rad`` in degrees (the
    ``[tracker]`` table of the catheter TOML). Callers let explicit options override these.

    Parameters
    ----------
    name : str
        A registered method.
    tracker : cathsense.layout.TrackerLayout

    Returns
    -------
    dict
        Option values by name, only for options the method has.
    """
    spec = get_shape_method(name)
    known = {opt.name for opt in spec.options}
    values = {"position_sigma_mm": float(tracker.position_sigma_mm),
              "tangent_sigma_deg": float(np.degrees(tracker.tangent_sigma_rad))}
    return {key: value for key, value in values.items() if key in known}


def no_em_estimate(name: str) -> ShapeEstimate:
    """The estimate of a frame without valid EM data: no points, status ``"no_em"``."""
    return ShapeEstimate(s_mm=np.empty(0), points_mm=np.empty((0, 3)), method=name,
                         status=STATUS_NO_EM)


def _check_frames(curvature, positions_mm, tangents, valid):
    k = np.asarray(curvature, dtype=float)
    pos = np.asarray(positions_mm, dtype=float)
    tan = np.asarray(tangents, dtype=float)
    if k.ndim != 3 or k.shape[-1] != 2:
        raise InputError(f"expected curvature of shape (F, N, 2), got {k.shape}")
    n = k.shape[0]
    for label, arr in (("positions_mm", pos), ("tangents", tan)):
        if arr.ndim != 3 or arr.shape[0] != n or arr.shape[-1] != 3:
            raise InputError(f"expected {label} of shape ({n}, m, 3), got {arr.shape}")
    if valid is None:
        ok = np.ones(n, dtype=bool)
    else:
        ok = np.asarray(valid)
        if ok.shape != (n,) or ok.dtype != bool:
            raise InputError(f"expected valid as a boolean array of shape ({n},), got "
                             f"{ok.dtype} {ok.shape}")
    return k, pos, tan, ok


def iter_frames(name: str, curvature, grating_s_mm, sensor_s_mm, positions_mm, tangents,
                valid=None, *, step_mm: float = 1.0, progress=None, frame_solver=None,
                **options) -> Iterator[ShapeEstimate]:
    """:func:`reconstruct_frames` one frame at a time (bounded memory: batches of
    :data:`CHUNK_FRAMES` frames for a method with a batch fast path).

    ``frame_solver``: an open solver of this method (:func:`open_solver`) to continue with, so
    that a stateful method keeps its state across successive calls (a recording read in
    chunks); default a new one. Methods with a batch fast path do not need it. (Not
    ``solver``: that is an option of the bezier method.)
    """
    spec = get_shape_method(name)
    resolved = resolve_shape_options(name, options)
    k, pos, tan, ok = _check_frames(curvature, positions_mm, tangents, valid)
    if spec.batch is not None and not spec.stateful:
        idx = np.flatnonzero(ok)
        out: dict[int, ShapeEstimate] = {}
        start = 0
        for a in range(0, idx.size, CHUNK_FRAMES):
            chunk = idx[a:a + CHUNK_FRAMES]
            ests = spec.batch(k[chunk], grating_s_mm, sensor_s_mm, pos[chunk], tan[chunk],
                              step_mm=step_mm, **resolved)
            out = dict(zip(chunk.tolist(), ests, strict=True))
            stop = int(chunk[-1]) + 1
            for i in range(start, stop):
                yield out[i] if i in out else no_em_estimate(name)
            start = stop
            if progress is not None:
                progress(chunk.size)
        for _ in range(start, k.shape[0]):
            yield no_em_estimate(name)
        return
    solver = frame_solver
    if solver is None:
        solver = spec.open_solver(grating_s_mm, sensor_s_mm, step_mm=step_mm, **resolved)
    for i in range(k.shape[0]):
        if not ok[i]:
            yield no_em_estimate(name)
            continue
        try:
            est = solver.solve(k[i], pos[i], tan[i])
        except InputError as exc:  # bad data of this frame; anything else is a bug: as is
            raise InputError(f"frame {i}: {exc}") from exc
        if progress is not None:
            progress(1)
        yield est


def reconstruct_frames(name: str, curvature, grating_s_mm, sensor_s_mm, positions_mm,
                       tangents, valid=None, *, step_mm: float = 1.0, progress=None,
                       **options) -> list[ShapeEstimate]:
    """Shapes of F frames with one method (its batch fast path where it has one).

    Parameters
    ----------
    name : str
        A registered method (:func:`shape_method_names`).
    curvature : ndarray, shape (F, N, 2), 1/mm, fiber frame
        Curvature vector at the gratings, per frame.
    grating_s_mm : ndarray, shape (N,), mm
    sensor_s_mm : ndarray, shape (m,), mm
    positions_mm : ndarray, shape (F, m, 3), mm, tracker frame {em}
        EM sensor positions at each frame's time.
    tangents : ndarray, shape (F, m, 3), tracker frame {em}
        EM sensor tangents at each frame's time.
    valid : ndarray of bool, shape (F,), optional
        Frames with EM data; the others get a ``"no_em"`` estimate without points
        (:func:`no_em_estimate`). Default: all valid.
    step_mm : float, mm
        Spacing of the output points along s.
    progress : callable, optional
        Called with the number of frames just finished (e.g. a tqdm bar's ``update``).
    **options
        The method's options (:func:`resolve_shape_options`: validated, defaults filled).

    Returns
    -------
    list of ShapeEstimate
        One per frame, in order; each equal to ``open_solver(...).solve`` on that frame.

    Raises
    ------
    ValueError
        Unknown method or option, bad option type or choice, bad array shapes, or a frame the
        method rejects (the message names the frame index).
    """
    return list(iter_frames(name, curvature, grating_s_mm, sensor_s_mm, positions_mm,
                            tangents, valid, step_mm=step_mm, progress=progress, **options))
