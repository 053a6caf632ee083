"""The joint EM + FBG shape estimator: a stateful per-recording solver and one-frame functions.

Per frame (:meth:`JointSolver.solve`):

1. the fiber's curvature vector (both components) is interpolated onto the fit grid
   (``fit_step_mm``, the sensors' arc lengths included);
2. the low-order twist model (twist rate + curvature of twist, gain, sensor offsets, pose) is
   fitted, warm from the previous frame; at the first frame, after :meth:`JointSolver.reset`
   (a gap in the data) or when the EM chi-square jumps (:data:`JUMP_FACTOR`) a global
   multi-start over the tip twist (-90..90 deg, ``multistart_step_deg``) is run instead (or as
   well, keeping the better);
3. model choice (``model="auto"``), hypotheses scored by their Laplace evidence
   (``solver.Fit.log_evidence_term``): the low model; the rich twist spline; the planar
   hypothesis (the catheter bends in one plane: the twist is read off the fiber's
   bending-plane angle, :func:`cathsense.shape.joint.model.planar_twist`, prior odds
   :data:`PLANAR_PRIOR_TERM`); and, when the low model fails its chi-square test
   (:data:`MODEL_GATE_P`), "sensor j is an outlier" (:data:`OUTLIER_SIGMA_FACTOR`,
   :data:`OUTLIER_PROBABILITY`). The most probable is kept, then the parameter blocks its
   posterior does not support (the twist of the low model, the sensor offsets) are dropped by
   the Savage-Dickey density ratio and the reduced model refitted (so that without twist the
   estimate is the classic shape with a calibrated gain and a better registration). With
   ``model_average`` (default) the output shape is the evidence-weighted mixture of the
   hypotheses (each reduced so) within :data:`average.MODEL_AVERAGE_GAP` of the best
   (:mod:`cathsense.shape.joint.average`; the planar one only as the winner, none when a sensor
   is left out as an outlier); the other estimates (twist, gain, offsets, pose) stay the most
   probable one's. In a
   warm-started recording a hypothesis far behind (:data:`RECHECK_MARGIN`) is refitted every
   :data:`RECHECK_FRAMES` frames only;
4. the shape is integrated on the output grid (``step_mm``), mapped into {em}, and each point
   gets a 1-sigma position uncertainty from the fit's covariance mapped through the
   integration (Birge-scaled by chi2 / dof when the fit is worse than the sigmas say);
5. the per-sensor consistency ``z_j = sqrt(b_j / 5)`` (RMS normalised residual of the sensor's
   5 pose components, ~1 when the EM poses agree with the shape at the configured sigmas) is
   reported; above :data:`CONSISTENCY_THRESHOLD` the status is ``"inconsistent"``.

Limits (tested): with EM sigmas growing without bound the estimate is the classic shape (twist
0, gain 1, the pose the classic weighted registration); with ``fiber_weight`` -> 0 and a
curvature correction the shape passes through the EM poses.

Known limit: with three sensors a bumped base or tip sensor can often be explained by a twist
near that end as well as by an outlier; the model choice then keeps the twist and the frame is
not flagged. A bumped middle sensor (or any sensor with four) is caught.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cathsense._checks import check_array, check_increasing, check_positive
from cathsense.curves.interpolation import extrapolation_sigma_mm, sensor_extent
from cathsense.errors import InputError
from cathsense.registration.rigid import RigidTransform
from cathsense.shape.joint._kernel import curve_points, node_curvature
from cathsense.shape.joint._lm import savage_dickey_at
from cathsense.shape.joint.average import MODEL_AVERAGE_GAP, average_estimates, model_weights
from cathsense.shape.joint.model import (
    TWIST_MODELS,
    JointPriors,
    joint_grid,
    low_to_rich,
    planar_twist,
    rotate_curvature,
    twist_model,
)
from cathsense.shape.joint.solver import (
    POSE_DOF,
    ROBUST_LOSSES,
    Fit,
    FitSettings,
    Problem,
    condition,
    covariance,
    fit,
    point_sigma_mm,
    pose_start,
)
from cathsense.shape.methods import JOINT, JOINT_MODELS
from cathsense.shape.types import ShapeEstimate
from cathsense.status import STATUS_INCONSISTENT, STATUS_NOT_CONVERGED, STATUS_OK

__all__ = [
    "CONSISTENCY_THRESHOLD",
    "JUMP_FACTOR",
    "MODEL_CHOICES",
    "MODEL_GATE_P",
    "OUTLIER_PROBABILITY",
    "OUTLIER_SIGMA_FACTOR",
    "PLANAR_PRIOR_TERM",
    "RECHECK_FRAMES",
    "RECHECK_MARGIN",
    "JointOptions",
    "JointSolver",
    "reconstruct_joint",
    "reconstruct_joint_frames",
]

#: Default per-sensor consistency threshold: a sensor whose RMS normalised residual
#: z_j = sqrt(b_j / 5) exceeds it (about 4 sigma on each of its 5 pose components) makes the
#: frame "inconsistent" (a distorted or bumped sensor, a wrong calibration).
CONSISTENCY_THRESHOLD = 4.0
#: A warm-started frame whose EM chi-square exceeds this factor times the previous frame's
#: (and its chi-square gate) gets a global restart.
JUMP_FACTOR = 4.0
#: Upper tail probability of the chi-square test of the low-order model: below it the rich
#: twist model is tried as well.
MODEL_GATE_P = 0.01
#: Outlier hypothesis of the model choice: an outlying sensor's pose is modelled as this many
#: times noisier than its sigmas (5 mm / 3 deg at the defaults), with this prior probability.
OUTLIER_SIGMA_FACTOR = 10.0
OUTLIER_PROBABILITY = 0.01
#: Prior odds of the planar hypothesis (twist read off the fiber, shape in one plane) against
#: the twist models, as minus twice their log (1 : 4): a tie (no EM information) goes to the
#: twist models, whose limit is the classic shape.
PLANAR_PRIOR_TERM = 2.0 * np.log(4.0)
#: In a warm-started recording a hypothesis (rich twist, planar) that lost to the winner by
#: more than this (minus twice the log evidence: 6 is "strong" evidence against it, odds of
#: about 1 : 20) is refitted only every RECHECK_FRAMES frames (its evidence cannot catch up
#: within a few frames of a smooth motion), unless the low model fails its chi-square test on
#: the frame; a jump of the EM chi-square restarts everything. (20 before: the same estimates
#: on the whole tuning sweep, one LM fit more on most frames, ~0.35 ms.) The previous frame's
#: winner is not skipped on the frame after it first loses (it may have lost to noise).
RECHECK_MARGIN = 6.0
RECHECK_FRAMES = 8
#: Parameter blocks that the model reduction may drop (Savage-Dickey, ``_reduce``).
REDUCE_BLOCKS = ("twist", "offsets")
#: ``model`` option: ``"auto"`` chooses per frame (evidence), or a fixed twist model.
MODEL_CHOICES = JOINT_MODELS


@dataclass(frozen=True)
class JointOptions:
    """Options of the joint estimator (defaults: an NDI Aurora 5/6-DOF sensor, the bench fiber).

    Attributes
    ----------
    position_sigma_mm : float, mm
        EM position noise per axis (``[tracker] position_sigma_mm``).
    tangent_sigma_deg : float, deg
        EM tangent noise (``[tracker] tangent_sigma_deg``).
    model : {"auto", "none", "low", "rich"}
        Twist model; ``"auto"`` chooses per frame.
    twist_knots : int
        Knots of the rich twist spline (>= 6).
    twist_sigma_deg, twist_knot_sigma_deg, twist_smooth_deg : float, deg
        Priors of the low model's coefficients, the rich knot values and their second
        differences.
    gain_sigma : float
        Prior of the curvature gain (core radius ~1 %, strain sensitivity ~1 %).
    offset_sigma_mm, offset_bound_mm : float, mm
        Prior and bound of the sensor mounting offsets.
    correction_knots : int
        Knots of the smooth curvature correction per component (0: none).
    curvature_sigma_per_m : float, 1/m
        Prior of the correction's knot values and of their second differences at
        ``fiber_weight`` 1.
    fiber_weight : float
        Trust in the fiber's curvature: divides the correction's prior widths (-> 0: the
        correction is free and the shape interpolates the EM poses).
    robust : {"cauchy", "huber", "none"}
        Loss of each sensor's residual block.
    robust_scale : float
        RMS normalised residual z at which the loss starts to bend.
    consistency_threshold : float
        z above which a frame is "inconsistent".
    fit_step_mm : float, mm
        Integration step of the fit (the output uses ``step_mm``).
    multistart_step_deg : float, deg
        Spacing of the tip-twist starts over [-90, 90] deg at a global start.
    max_iter : int
        Levenberg-Marquardt iterations per fit.
    uncertainty : bool
        Compute the per-point 1-sigma uncertainty.
    model_average : bool
        Output the evidence-weighted mixture of the hypotheses within
        :data:`cathsense.shape.joint.average.MODEL_AVERAGE_GAP` of the best
        (:mod:`cathsense.shape.joint.average`) instead of the most probable one's shape.
    """

    position_sigma_mm: float = 0.5
    tangent_sigma_deg: float = 0.3
    model: str = "auto"
    twist_knots: int = 7
    twist_sigma_deg: float = 90.0
    twist_knot_sigma_deg: float = 120.0
    twist_smooth_deg: float = 45.0
    gain_sigma: float = 0.02
    offset_sigma_mm: float = 1.0
    offset_bound_mm: float = 3.0
    correction_knots: int = 0
    curvature_sigma_per_m: float = 0.5
    fiber_weight: float = 1.0
    robust: str = "cauchy"
    robust_scale: float = 3.0
    consistency_threshold: float = CONSISTENCY_THRESHOLD
    fit_step_mm: float = 2.0
    multistart_step_deg: float = 30.0
    max_iter: int = 100
    uncertainty: bool = True
    model_average: bool = True

    def __post_init__(self):
        for name in ("position_sigma_mm", "tangent_sigma_deg", "twist_sigma_deg",
                     "twist_knot_sigma_deg", "twist_smooth_deg", "gain_sigma",
                     "offset_sigma_mm", "curvature_sigma_per_m", "fiber_weight",
                     "robust_scale", "consistency_threshold", "fit_step_mm",
                     "multistart_step_deg"):
            check_positive(getattr(self, name), name)
        check_positive(self.offset_bound_mm, "offset_bound_mm", allow_zero=True)
        if self.model not in MODEL_CHOICES:
            raise InputError(f"expected model in {MODEL_CHOICES}, got {self.model!r}")
        if self.robust not in ROBUST_LOSSES:
            raise InputError(f"expected robust in {ROBUST_LOSSES}, got {self.robust!r}")
        if self.twist_knots < 6:
            raise InputError(f"expected twist_knots >= 6, got {self.twist_knots}")
        if self.correction_knots != 0 and self.correction_knots < 4:
            raise InputError(f"expected correction_knots 0 or >= 4, got {self.correction_knots}")
        if self.max_iter < 1:
            raise InputError(f"expected max_iter >= 1, got {self.max_iter}")

    def priors(self) -> JointPriors:
        kappa = self.curvature_sigma_per_m / 1000.0
        return JointPriors(
            twist_rad=np.deg2rad(self.twist_sigma_deg),
            twist_knot_rad=np.deg2rad(self.twist_knot_sigma_deg),
            twist_smooth_rad=np.deg2rad(self.twist_smooth_deg), gain=self.gain_sigma,
            offset_mm=self.offset_sigma_mm, curvature_per_mm=kappa / self.fiber_weight,
            curvature_smooth_per_mm=kappa / self.fiber_weight)

    def settings(self) -> FitSettings:
        return FitSettings(position_sigma_mm=self.position_sigma_mm,
                           tangent_sigma_rad=np.deg2rad(self.tangent_sigma_deg),
                           robust=self.robust, robust_scale=self.robust_scale,
                           offset_bound_mm=self.offset_bound_mm, max_iter=self.max_iter)


def _chi2_gate(dof: int, p: float) -> float:
    from scipy.stats import chi2

    return float(chi2.isf(p, max(dof, 1)))


class JointSolver:
    """The joint estimator opened for one fiber/sensor layout; carries warm starts.

    Parameters
    ----------
    grating_s_mm : array_like, shape (N,), mm
        Arc length of the gratings, increasing.
    sensor_s_mm : array_like, shape (m,), mm
        Arc length of the EM sensors (m >= 2); outside the gratings' range (up to 25 % of the
        sensed length) the grids extend to them, curvature held at the end value there.
    step_mm : float, mm
        Output spacing from the first to the last grating.
    **options
        :class:`JointOptions` fields.
    """

    def __init__(self, grating_s_mm, sensor_s_mm, *, step_mm: float = 1.0, **options):
        g = check_array(grating_s_mm, "grating_s_mm", (None,), min_len=2)
        check_increasing(g, "grating_s_mm")
        s = check_array(sensor_s_mm, "sensor_s_mm", (None,))
        if s.size < 2:
            raise InputError(f"expected at least 2 EM sensors for the joint method, got {s.size}")
        check_increasing(s, "sensor_s_mm")
        self.grating_s_mm = g
        # beyond the gratings (up to a limit): curvature held there (curves.sensor_extent)
        self.sensor_s_mm, _, _ = sensor_extent(g, s)
        self.step_mm = check_positive(step_mm, "step_mm")
        self.options = JointOptions(**options)
        opt = self.options
        self.grid = joint_grid(g.tobytes(), self.sensor_s_mm.tobytes(), self.step_mm,
                               float(opt.fit_step_mm))
        priors = opt.priors()
        m = s.size
        self.models = {name: twist_model(name, self.grid, g, m, priors,
                                         twist_knots=opt.twist_knots,
                                         correction_knots=opt.correction_knots)
                       for name in TWIST_MODELS}
        self.settings = opt.settings()
        self.n_obs = POSE_DOF * m
        self.dof = {name: max(self.n_obs - 6 - mod.n_free, 1)
                    for name, mod in self.models.items()}
        self.gate = {name: _chi2_gate(d, MODEL_GATE_P) for name, d in self.dof.items()}
        tips = np.arange(-90.0, 90.0 + 1e-9, opt.multistart_step_deg)
        self.start_twists_rad = np.deg2rad(tips)
        self.reset()

    def reset(self) -> None:
        """Forget the previous frame (the next frame gets a global start)."""
        self._state: dict[str, Fit] = {}
        self._chosen: str | None = None
        self._behind: dict[str, tuple[float, int]] = {}

    # ------------------------------------------------------------------ fits
    def _problem(self, name, kf, pos, tan) -> Problem:
        return Problem(self.models[name], self.grid, kf, pos, tan, self.settings)

    def _zero_q(self, name) -> np.ndarray:
        return np.zeros(self.models[name].n_q)

    def _multistart(self, problem: Problem) -> Fit:
        best = None
        for tip in self.start_twists_rad:
            q0 = self._zero_q("low")
            q0[0] = tip
            rot, trans = pose_start(problem, q0)
            f = fit(problem, q0, rot, trans)
            if best is None or f.cost < best.cost:
                best = f
        return best

    def _fit_low(self, kf, pos, tan):
        problem = self._problem("low", kf, pos, tan)
        prev = self._state.get("low")
        if prev is None:
            return self._multistart(problem), "cold"
        warm = fit(problem, prev.q, prev.rotation, prev.translation)
        jumped = warm.chi2 > max(JUMP_FACTOR * prev.chi2, self.gate["low"])
        if not jumped:
            return warm, "warm"
        cold = self._multistart(problem)
        return (cold if cold.cost < warm.cost else warm), "restart"

    def _fit_rich(self, kf, pos, tan, low: Fit) -> Fit:
        """The rich model, warm from its previous fit, else (first frame, after a reset or a
        restart) from the low-order fit of this frame (the same twist, exactly
        representable)."""
        problem = self._problem("rich", kf, pos, tan)
        prev = self._state.get("rich")
        if prev is not None:
            return fit(problem, prev.q, prev.rotation, prev.translation)
        rich, lowm = self.models["rich"], self.models["low"]
        th, gain, corr, off = lowm.split(low.q)
        q0 = np.concatenate([low_to_rich(th, rich, self.grid, self.grating_s_mm), [gain], corr,
                             off])
        return fit(problem, q0, low.rotation, low.translation)

    def _planar_curvature(self, k, nodes):
        """The fiber curvature at ``nodes`` rotated by the planar hypothesis' twist."""
        psi_g = planar_twist(k)
        kn = self.grid.fit_matrix if nodes is self.grid.fit_nodes else self.grid.out_matrix
        # rotate at the gratings, then interpolate the (smooth, planar) true curvature
        return (np.ascontiguousarray(kn @ rotate_curvature(k, psi_g)),
                np.interp(nodes, self.grating_s_mm, psi_g))

    def _fit_planar(self, k, pos, tan, low: Fit):
        """The planar hypothesis: twist from the fiber (:func:`model.planar_twist`), no free
        twist; gain, offsets and pose fitted (warm from its last fit, else a registration)."""
        kf_p, _ = self._planar_curvature(k, self.grid.fit_nodes)
        problem = self._problem("none", kf_p, pos, tan)
        prev = self._state.get("planar")
        if prev is not None:
            return fit(problem, prev.q, prev.rotation, prev.translation), kf_p
        p = self.models["low"].n_psi
        q0 = low.q[p:].copy()
        q0[-pos.shape[0]:] = 0.0
        rot, trans = pose_start(problem, q0)
        return fit(problem, q0, rot, trans), kf_p

    def _choose(self, k, kf, pos, tan, low: Fit):
        """Compare by Laplace evidence the low model, the rich twist model, the planar
        hypothesis and, when the low model fails its chi-square test, the low model leaving out
        one sensor as an outlier; then drop the blocks the winner's posterior does not
        support."""
        cands = [(low.log_evidence_term, "low", low, None)]
        kf_p = None
        low_fails = low.chi2 > self.gate["low"]  # then every alternative is refitted
        if self._due("rich") or low_fails:
            rich = self._fit_rich(kf, pos, tan, low)
            self._state["rich"] = rich
            cands.append((rich.log_evidence_term, "rich", rich, None))
        if self._due("planar") or low_fails:
            planar, kf_p = self._fit_planar(k, pos, tan, low)
            self._state["planar"] = planar
            cands.append((planar.log_evidence_term + PLANAR_PRIOR_TERM, "planar", planar,
                          None))
        m = pos.shape[0]
        if m >= 3 and low_fails:
            for j in range(m):
                w = np.ones(m)
                w[j] = 0.0
                problem = Problem(self.models["low"], self.grid, kf, pos, tan, self.settings,
                                  sensor_weight=w)
                f = fit(problem, low.q, low.rotation, low.translation)
                cands.append((f.log_evidence_term + self._outlier_term(f.block[j]), "low", f,
                              j))
        score, name, best, excluded = min(cands, key=lambda c: c[0])
        rivals = []  # (gap, name, fit) of the hypotheses averaged with the winner; the planar
        # one only as the winner: its prior odds break a no-information tie towards the twist
        # models (limit: the classic shape), which a mixture would not
        if self.options.model_average and excluded is None and np.isfinite(score):
            rivals = [(c[0] - score, c[1], c[2]) for c in cands
                      if c[3] is None and c[2] is not best and c[1] != "planar"
                      and c[0] - score < MODEL_AVERAGE_GAP]
        fitted = {c[1] for c in cands if c[3] is None}
        for c in cands:  # how far behind each alternative hypothesis is
            if c[1] in ("rich", "planar") and c[3] is None:
                gap = c[0] - score if np.isfinite(c[0]) and np.isfinite(score) else 0.0
                if c[1] == self._chosen:
                    # the previous frame's winner is refitted on the next frame even when it
                    # lost this one: one noisy frame (e.g. the planar twist read off a noisy
                    # fiber) must not drop the right model for RECHECK_FRAMES frames
                    gap = min(gap, RECHECK_MARGIN)
                # rechecks of the two alternatives fall on different frames (half a period
                # apart), so that no warm frame pays for both
                skipped = RECHECK_FRAMES // 2 if c[1] == "planar" and "rich" in fitted else 0
                self._behind[c[1]] = (gap, skipped)
        if excluded is None:
            name, best = self._reduce(kf_p if name == "planar" else kf, pos, tan, name, best)
        rivals = [(gap, *self._reduce(kf, pos, tan, h, f)) for gap, h, f in rivals]
        return name, best, excluded, rivals

    def _due(self, name: str) -> bool:
        """Whether hypothesis ``name`` is fitted on this frame: always, unless on the last
        frame it fitted it was behind the winner by more than :data:`RECHECK_MARGIN`; then
        once every :data:`RECHECK_FRAMES` frames (a warm-started recording only)."""
        behind, skipped = self._behind.get(name, (0.0, 0))
        if behind <= RECHECK_MARGIN or skipped + 1 >= RECHECK_FRAMES:
            return True
        self._behind[name] = (behind, skipped + 1)
        return False

    def _reduce(self, kf, pos, tan, name: str, f: Fit):
        """Drop the parameter blocks that the data do not support: the twist of the low model
        (-> ``"none"``), the curvature gain and the sensor offsets (:data:`REDUCE_BLOCKS`), by
        the Savage-Dickey density ratio (nested models at 0: the Laplace posterior density of
        the blocks at 0 over their prior's); every subset of the blocks is scored and the most
        probable reduced model kept (all dropped: the classic shape and registration)."""
        model, priors = self._model(name), self.options.priors()
        nq, m, p = model.n_q, pos.shape[0], model.n_psi
        blocks = []
        if name == "low" and "twist" in REDUCE_BLOCKS:
            blocks.append(("twist", list(range(p)), [priors.twist_rad**2] * p))
        if "gain" in REDUCE_BLOCKS:
            blocks.append(("gain", [p], [priors.gain**2]))
        if "offsets" in REDUCE_BLOCKS:
            blocks.append(("offsets", list(range(nq - m, nq)), [priors.offset_mm**2] * m))
        try:
            cov = covariance(f.information)
        except np.linalg.LinAlgError:
            return name, f
        best_b, best_set = 0.0, None
        for mask in range(1, 1 << len(blocks)):
            use = [b for i, b in enumerate(blocks) if mask >> i & 1]
            idx = [i for b in use for i in b[1]]
            var = np.array([v for b in use for v in b[2]])
            log_b = savage_dickey_at(cov, f.q, np.array(idx), var)
            if log_b > best_b:
                best_b, best_set = log_b, use
        if best_set is None:
            return name, f
        names = {b[0] for b in best_set}
        drop = [i for b in best_set for i in b[1]]
        removed = list(range(p)) if "twist" in names else []
        held = [i for b in best_set if b[0] != "twist" for i in b[1]]
        new_name = "none" if "twist" in names else name
        problem = Problem(self._model(new_name), self.grid, kf, pos, tan, self.settings)
        return new_name, self._condition(problem, f, drop, removed, held)

    @staticmethod
    def _condition(problem: Problem, f: Fit, drop, removed, held) -> Fit:
        """The reduced model's solution by Gaussian conditioning of the full fit on the dropped
        parameters being 0 (the Gauss-Newton step of the constrained problem, exact for a
        quadratic cost; no kernel Jacobian): ``x_R = x_R^ + I_RR^-1 I_RS x_S^`` with I the
        information, and the reduced information I_RR. ``removed`` parameters leave the model
        (the twist of "none"), ``held`` ones stay at 0 (sensor offsets)."""
        return condition(problem, f, drop, removed, held)  # compiled (solver.condition)

    def _model(self, name: str):
        """The twist model of a hypothesis (the planar one has no free twist)."""
        return self.models["none" if name == "planar" else name]

    def _fit_none(self, kf, pos, tan, low: Fit) -> Fit:
        p = self.models["low"].n_psi
        return fit(self._problem("none", kf, pos, tan), low.q[p:], low.rotation,
                   low.translation)

    @staticmethod
    def _outlier_term(block: float) -> float:
        """Minus twice the log likelihood of a sensor under the outlier hypothesis, relative
        to an inlier: a Gaussian OUTLIER_SIGMA_FACTOR times wider in all 5 pose components,
        with prior probability OUTLIER_PROBABILITY."""
        f2 = OUTLIER_SIGMA_FACTOR**2
        return (block / f2 + POSE_DOF * np.log(f2)
                + 2.0 * np.log((1.0 - OUTLIER_PROBABILITY) / OUTLIER_PROBABILITY))

    # ----------------------------------------------------------------- solve
    def solve(self, curvature, positions_mm, tangents) -> ShapeEstimate:
        """The joint shape of one frame.

        Parameters
        ----------
        curvature : array_like, shape (N, 2), 1/mm, fiber frame
            Curvature vector at the gratings.
        positions_mm : array_like, shape (m, 3), mm, tracker frame {em}
            EM sensor positions.
        tangents : array_like, shape (m, 3), tracker frame {em}
            EM sensor tangents (normalised here).

        Returns
        -------
        ShapeEstimate
            ``points_mm`` (n_s, 3) in {em} on the output grid, ``method="joint"``, status
            ``"ok"``, ``"inconsistent"`` or ``"not_converged"``; the 1-sigma uncertainty
            (n_s,) mm in ``sigma_mm`` (and ``info["sigma_mm"]``); ``info`` keys below.

        Notes
        -----
        ``info``: ``"twist_rad"`` (n_s,) the estimated twist profile at the output points,
        ``"gain"``, ``"sensor_offset_mm"`` (m,), ``"model"`` ("none"/"low"/"rich"/"planar"),
        ``"outlier_sensor"`` (index or None), ``"model_weights"`` (model name -> weight of
        its shape in the output; ``{model: 1.0}`` without ``model_average``), ``"start"``
        ("warm"/"cold"/"restart"), ``"chi2"`` (EM chi-square), ``"dof"``,
        ``"sensor_consistency"`` (m,) the z_j, ``"robust_weight"`` (m,),
        ``"em_from_fiber"`` (RigidTransform), ``"n_iter"``, ``"converged"``, ``"cost"``.
        """
        m = self.sensor_s_mm.size
        k = check_array(curvature, "curvature", (self.grating_s_mm.size, 2))
        pos = check_array(positions_mm, "positions_mm", (m, 3))
        tan = check_array(tangents, "tangents", (m, 3))
        norm = np.linalg.norm(tan, axis=1)
        if np.any(norm < 1e-9):
            raise InputError(f"expected non-zero tangents, got norms {norm}")
        tan = tan / norm[:, None]
        kf = np.ascontiguousarray(self.grid.fit_matrix @ k)
        mode = self.options.model
        excluded, rivals = None, []
        try:
            low, start = self._fit_low(kf, pos, tan)
            if start == "restart":  # the other hypotheses start again from this frame's fit
                self._state.pop("rich", None)
                self._state.pop("planar", None)
                self._behind.clear()
            chosen, best = "low", low
            if mode == "rich":
                chosen, best = "rich", self._fit_rich(kf, pos, tan, low)
                self._state["rich"] = best
            elif mode == "none":
                chosen, best = "none", self._fit_none(kf, pos, tan, low)
            elif mode == "auto":
                chosen, best, excluded, rivals = self._choose(k, kf, pos, tan, low)
        except Exception:
            self.reset()
            raise
        self._state["low"] = low
        self._chosen = chosen
        est = self._estimate(k, chosen, best, start, excluded)
        if not rivals:  # a clear win (most frames): the winner's shape, nothing to average
            est.info["model_weights"] = {chosen: 1.0}
            return est
        ests = [est] + [self._estimate(k, h, f, start, None) for _, h, f in rivals]
        weights = model_weights([0.0] + [gap for gap, _, _ in rivals])
        return average_estimates(ests, weights, [chosen] + [h for _, h, _ in rivals])

    def _estimate(self, k, name: str, f: Fit, start: str, excluded) -> ShapeEstimate:
        model, grid, opt = self._model(name), self.grid, self.options
        th, gain, corr, off = model.split(f.q)
        if name == "planar":
            kf_out, psi_fixed = self._planar_curvature(k, grid.out_nodes)
        else:
            kf_out, psi_fixed = np.ascontiguousarray(grid.out_matrix @ k), 0.0
        want = bool(opt.uncertainty)
        k_out, dk_out, psi = node_curvature(kf_out, model.psi_out, model.corr_out, th,
                                                    gain, corr, want)
        psi = psi + psi_fixed
        pos_f, dpos_f = curve_points(grid.out_steps, k_out, dk_out, want)
        if pos_f.shape[0] != grid.out_idx.size:
            pos_f, dpos_f = pos_f[grid.out_idx], dpos_f[grid.out_idx]
        rot, trans = f.rotation, f.translation
        pts = pos_f @ rot.T + trans
        dof = self.dof["none" if name == "planar" else name]
        sigma = None
        if want:
            sigma = self._sigma(f, rot, pts, dpos_f, dof)
            s_out = grid.out_nodes[grid.out_idx]
            if s_out[0] < self.grating_s_mm[0] or s_out[-1] > self.grating_s_mm[-1]:
                # beyond the gratings: the held end curvature's error (curves.interpolation)
                sigma = np.hypot(sigma, extrapolation_sigma_mm(
                    s_out, self.grating_s_mm, opt.curvature_sigma_per_m / 1000.0))
        z = np.sqrt(f.block / POSE_DOF)
        status = STATUS_OK
        if not f.converged:
            status = STATUS_NOT_CONVERGED
        if float(z.max()) > opt.consistency_threshold:
            status = STATUS_INCONSISTENT
        info = {
            "twist_rad": psi[grid.out_idx], "gain": 1.0 + gain,
            "sensor_offset_mm": off.copy(), "model": name, "start": start, "chi2": f.chi2,
            "dof": dof, "sensor_consistency": z, "robust_weight": f.weights,
            "em_from_fiber": RigidTransform(rot, trans), "n_iter": f.n_iter,
            "converged": f.converged, "cost": f.cost, "sigma_mm": sigma,
            "outlier_sensor": excluded,
        }
        return ShapeEstimate(s_mm=grid.out_nodes[grid.out_idx].copy(), points_mm=pts,
                             method=JOINT, status=status, info=info, sigma_mm=sigma)

    def _sigma(self, f: Fit, rot, pts, dpos_f, dof) -> np.ndarray:
        """sqrt(trace) of each point's 3x3 covariance, mm (Birge-scaled when chi2 > dof).

        The covariance is the inverse of the fit's information (its pseudo-inverse where a
        direction is unobservable, e.g. the roll of a straight catheter about its axis, which
        moves no point of the axis), restricted to the parameters the points depend on.
        """
        return point_sigma_mm(f, rot, pts - f.translation, dpos_f, max(1.0, f.chi2 / dof))


def reconstruct_joint(curvature, grating_s_mm, sensor_s_mm, sensor_positions_mm,
                      sensor_tangents, *, step_mm: float = 1.0, **options) -> ShapeEstimate:
    """Joint EM + FBG shape of one frame from a global (multi-start) solve.

    Parameters
    ----------
    curvature : array_like, shape (N, 2), 1/mm, fiber frame
    grating_s_mm : array_like, shape (N,), mm
    sensor_s_mm : array_like, shape (m,), mm
    sensor_positions_mm : array_like, shape (m, 3), mm, tracker frame {em}
    sensor_tangents : array_like, shape (m, 3), tracker frame {em}
    step_mm : float, mm
    **options
        :class:`JointOptions` fields.

    Returns
    -------
    ShapeEstimate
        See :meth:`JointSolver.solve`.
    """
    solver = JointSolver(grating_s_mm, sensor_s_mm, step_mm=step_mm, **options)
    return solver.solve(curvature, sensor_positions_mm, sensor_tangents)


def reconstruct_joint_frames(curvature, grating_s_mm, sensor_s_mm, sensor_positions_mm,
                             sensor_tangents, *, step_mm: float = 1.0,
                             **options) -> list[ShapeEstimate]:
    """Joint shapes of F frames in order, each warm-started from the previous one.

    Parameters
    ----------
    curvature : array_like, shape (F, N, 2), 1/mm, fiber frame
    sensor_positions_mm, sensor_tangents : array_like, shape (F, m, 3), tracker frame {em}
    grating_s_mm, sensor_s_mm, step_mm, **options
        As in :func:`reconstruct_joint`.

    Returns
    -------
    list of ShapeEstimate, length F
    """
    k = check_array(curvature, "curvature", (None, None, 2))
    solver = JointSolver(grating_s_mm, sensor_s_mm, step_mm=step_mm, **options)
    return [solver.solve(k[i], sensor_positions_mm[i], sensor_tangents[i])
            for i in range(k.shape[0])]
