"""Shape of the fiber from its material-frame curvature (seed paper II-B1, eq. 5).

The fiber's material frame R(s) has columns (x, y, z) with z = t the unit tangent; the fiber is
not twisted by the model (CONVENTIONS.md: twist is not observable), so the frame is
transported along s by the angular velocity, in material coordinates,

    omega(s) = (-ky(s), kx(s), 0),   dR/ds = R [omega]_x,   dc/ds = R e_z        (eq. 5)

which gives dt/ds = kx x + ky y = kappa u. Method ``"exponential"`` (default) takes one exact
rotation per step, R_{j+1} = R_j exp(h [omega_mid]_x) (Rodrigues), with omega_mid from the mean
curvature of the step's two nodes, and the closed-form position step of a circular arc,
c_{j+1} = c_j + h R_j V(h omega_mid) e_z with V the left Jacobian of SO(3). A circular arc
(constant curvature) is therefore reproduced exactly at any step; a general curvature profile
converges at second order in the step.

Method ``"frenet"`` is the paper's Frenet-Serret integration: kappa = |k| and the torsion
tau = d th_b / ds from the unwrapped bending-plane angle th_b = atan2(ky, kx) (zero twist:
the Frenet frame turns about t at d th_b/ds relative to the material frame). The Frenet
frame (n, b, t) moves with omega = (0, kappa, tau) and uses the same exact steps. It is exact
away from inflections, but where the curvature changes sign in one plane th_b jumps by pi
within a step, tau spikes to ~ pi / h and the frame is rolled by pi while still bending: the
curve leaves the plane (more so with the paper's interpolation of kappa and th_b, see
``interpolate_curvature(..., method="polar")``). Do not use it with curvature that crosses
zero; it is kept for comparison with the paper.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cathsense._checks import check_array, check_increasing

#: Integration methods of :func:`integrate_curvature`.
INTEGRATION_METHODS = ("exponential", "frenet")

#: Below this rotation angle per step (rad) the series of (theta - sin theta) / theta^3 is used.
_SERIES_ANGLE = 1e-3

#: Batches of at most this many curves use the parallel prefix product (few NumPy calls);
#: larger batches the sequential product (least arithmetic).
_SCAN_MAX_BATCH = 8


@dataclass(frozen=True)
class FrameCurve:
    """A framed space curve sampled at integration nodes.

    Attributes
    ----------
    s_mm : ndarray, shape (n_s,), mm
        Arc length of the nodes.
    points_mm : ndarray, shape (..., n_s, 3), mm
        Centreline points c(s_j), in the frame of the base pose (fiber frame {f} by default).
    rotations : ndarray, shape (..., n_s, 3, 3)
        Material frame R(s_j) at the nodes: columns (x, y, z = tangent), same frame as points.
    """

    s_mm: np.ndarray
    points_mm: np.ndarray
    rotations: np.ndarray

    @property
    def tangents(self) -> np.ndarray:
        """Unit tangents t(s_j) = R(s_j) e_z, shape (..., n_s, 3)."""
        return self.rotations[..., :, 2]


def _step_maps(h: np.ndarray, omega: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact rotation and displacement of steps with constant angular velocity.

    Parameters
    ----------
    h : ndarray, shape (n_steps,), mm
    omega : ndarray, shape (..., n_steps, 3), rad/mm, body (material or Frenet) coordinates

    Returns
    -------
    rot : ndarray, shape (..., n_steps, 3, 3)
        exp(h [omega]_x) (Rodrigues).
    disp : ndarray, shape (..., n_steps, 3), mm, body coordinates at the step's start
        h V(h omega) e_z = integral_0^h exp(sigma [omega]_x) e_z d sigma.
    """
    a = omega * h[:, None]
    ax, ay, az = a[..., 0], a[..., 1], a[..., 2]
    th2 = ax * ax + ay * ay + az * az
    th = np.sqrt(th2)
    sinc = np.sinc(th / np.pi)  # sin(th) / th
    half = np.sinc(th / (2.0 * np.pi))
    cosc = 0.5 * half * half  # (1 - cos th) / th^2
    small = th < _SERIES_ANGLE
    safe = np.where(small, 1.0, th)
    tsin = np.where(small, 1.0 / 6.0 - th2 / 120.0, (safe - np.sin(safe)) / safe**3)
    # Rodrigues: exp([a]) = I + sinc [a] + cosc [a]^2, [a]^2 = a a^T - th^2 I
    rot = np.empty(a.shape[:-1] + (3, 3))
    diag = 1.0 - cosc * th2
    rot[..., 0, 0] = diag + cosc * ax * ax
    rot[..., 1, 1] = diag + cosc * ay * ay
    rot[..., 2, 2] = diag + cosc * az * az
    cxy, cxz, cyz = cosc * ax * ay, cosc * ax * az, cosc * ay * az
    rot[..., 0, 1] = cxy - sinc * az
    rot[..., 1, 0] = cxy + sinc * az
    rot[..., 0, 2] = cxz + sinc * ay
    rot[..., 2, 0] = cxz - sinc * ay
    rot[..., 1, 2] = cyz - sinc * ax
    rot[..., 2, 1] = cyz + sinc * ax
    # V e_z = e_z + cosc (a x e_z) + tsin (a a_z - th^2 e_z), a x e_z = (ay, -ax, 0)
    disp = np.empty(a.shape)
    disp[..., 0] = cosc * ay + tsin * ax * az
    disp[..., 1] = -cosc * ax + tsin * ay * az
    disp[..., 2] = 1.0 - tsin * (th2 - az * az)
    disp *= h[:, None]
    return rot, disp


def cumulative_rotations(base: np.ndarray, steps: np.ndarray) -> np.ndarray:
    """Running products R_0 = base, R_{j+1} = R_j @ steps_j along the step axis.

    Parameters
    ----------
    base : ndarray, shape (..., 3, 3)
        Rotation at the first node.
    steps : ndarray, shape (..., n_steps, 3, 3)
        Rotation of each step in the moving (body) frame.

    Returns
    -------
    ndarray, shape (..., n_steps + 1, 3, 3)
    """
    batch = steps.shape[:-3]
    n = steps.shape[-3]
    size = int(np.prod(batch, dtype=np.int64)) if batch else 1
    base = np.broadcast_to(base, batch + (3, 3))
    if size <= _SCAN_MAX_BATCH:
        # Hillis-Steele inclusive scan: log2(n) batched products, no loop over the nodes.
        acc = steps.copy()
        shift = 1
        while shift < n:
            acc[..., shift:, :, :] = np.matmul(acc[..., :-shift, :, :], acc[..., shift:, :, :])
            shift *= 2
        out = np.empty(batch + (n + 1, 3, 3))
        out[..., 0, :, :] = base
        out[..., 1:, :, :] = np.matmul(base[..., None, :, :], acc)
        return out
    # Sequential product on a (n_steps, batch, 3, 3) layout: contiguous per step.
    st = np.moveaxis(steps.reshape((size, n, 3, 3)), 1, 0).copy()
    out = np.empty((n + 1, size, 3, 3))
    out[0] = base.reshape(size, 3, 3)
    for j in range(n):
        np.matmul(out[j], st[j], out=out[j + 1])
    return np.moveaxis(out, 0, 1).reshape(batch + (n + 1, 3, 3))


def _integrate_steps(base_p, base_r, h, omega):
    rot_step, disp = _step_maps(h, omega)
    rot = cumulative_rotations(base_r, rot_step)
    world = np.matmul(rot[..., :-1, :, :], disp[..., None])[..., 0]  # R_j d_j
    pts = np.empty(rot.shape[:-1])
    pts[..., 0, :] = base_p
    np.cumsum(world, axis=-2, out=pts[..., 1:, :])
    pts[..., 1:, :] += base_p[..., None, :]
    return pts, rot


def frenet_curvature_torsion(s_mm, curvature) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Curvature, bending angle and torsion of the Frenet-Serret description (paper II-B1).

    Parameters
    ----------
    s_mm : array_like, shape (n_s,), mm
        Node arc lengths, strictly increasing.
    curvature : array_like, shape (..., n_s, 2), 1/mm, material frame
        Curvature vector at the nodes.

    Returns
    -------
    kappa : ndarray, shape (..., n_s), 1/mm
        |k| at the nodes.
    bending_angle_rad : ndarray, shape (..., n_s), rad
        th_b unwrapped along s.
    torsion : ndarray, shape (..., n_s - 1), rad/mm
        tau = (th_b[j+1] - th_b[j]) / h_j on each step (zero twist). At an inflection in one
        plane th_b jumps by pi inside one step, so |tau| spikes to ~ pi / h there.
    """
    s = check_array(s_mm, "s_mm", (None,), min_len=2)
    check_increasing(s, "s_mm")
    k = check_array(curvature, "curvature", (s.size, 2), leading=True)
    kappa = np.hypot(k[..., 0], k[..., 1])
    theta = np.unwrap(np.arctan2(k[..., 1], k[..., 0]), axis=-1)
    return kappa, theta, np.diff(theta, axis=-1) / np.diff(s)


def _rot_z(theta: np.ndarray) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    out = np.zeros(theta.shape + (3, 3))
    out[..., 0, 0] = c
    out[..., 0, 1] = -s
    out[..., 1, 0] = s
    out[..., 1, 1] = c
    out[..., 2, 2] = 1.0
    return out


def integrate_curvature(
    s_mm, curvature, *, method: str = "exponential", base_position=None, base_rotation=None
) -> FrameCurve:
    """Integrate the material-frame curvature into a framed centreline (eq. 5).

    Parameters
    ----------
    s_mm : array_like, shape (n_s,), mm
        Arc length of the integration nodes, strictly increasing, n_s >= 2 (any spacing).
    curvature : array_like, shape (..., n_s, 2), 1/mm, material (fiber) frame
        Curvature vector (kx, ky) at the nodes; any leading (frame) axes.
    method : {"exponential", "frenet"}
        ``"exponential"`` (default): exact rotation per step with the mid-step curvature and
        the closed-form arc position step (exact for constant curvature, 2nd order otherwise).
        ``"frenet"``: the paper's Frenet-Serret integration with the torsion from the
        unwrapped bending angle; fails at inflections (module docstring).
    base_position : array_like, shape (3,) or (..., 3), mm, optional
        c(s_0); default the origin of {f}.
    base_rotation : array_like, shape (3, 3) or (..., 3, 3), optional
        R(s_0), columns (x, y, t); default identity (the fiber frame {f} is the material frame
        at the first node, tangent along +z).

    Returns
    -------
    FrameCurve
        Points (..., n_s, 3) and rotations (..., n_s, 3, 3) in the base frame.

    References
    ----------
    Seed paper eq. 5 and section II-B1.
    """
    if method not in INTEGRATION_METHODS:
        raise ValueError(f"expected method in {INTEGRATION_METHODS}, got {method!r}")
    s = check_array(s_mm, "s_mm", (None,), min_len=2)
    check_increasing(s, "s_mm")
    k = check_array(curvature, "curvature", (s.size, 2), leading=True)
    batch = k.shape[:-2]
    base_p, base_r = _check_base(base_position, base_rotation, batch)
    h = np.diff(s)
    if method == "exponential":
        k_mid = 0.5 * (k[..., 1:, :] + k[..., :-1, :])
        omega = np.stack([-k_mid[..., 1], k_mid[..., 0], np.zeros(k_mid.shape[:-1])], axis=-1)
        pts, rot = _integrate_steps(base_p, base_r, h, omega)
    else:
        kappa, theta, tau = frenet_curvature_torsion(s, k)
        kappa_mid = 0.5 * (kappa[..., 1:] + kappa[..., :-1])
        omega = np.stack([np.zeros_like(tau), kappa_mid, tau], axis=-1)  # Frenet (n, b, t)
        frenet_base = np.matmul(base_r, _rot_z(theta[..., 0]))
        pts, frenet = _integrate_steps(base_p, frenet_base, h, omega)
        rot = np.matmul(frenet, np.swapaxes(_rot_z(theta), -1, -2))  # back to (x, y, t)
    return FrameCurve(s_mm=s, points_mm=pts, rotations=rot)


def _check_base(base_position, base_rotation, batch):
    if base_position is None:
        p = np.zeros(batch + (3,))
    else:
        p = check_array(base_position, "base_position", (3,), leading=True)
        try:
            p = np.broadcast_to(p, batch + (3,))
        except ValueError as exc:
            raise ValueError(
                f"expected base_position of shape (3,) or {batch + (3,)}, got {p.shape}"
            ) from exc
    if base_rotation is None:
        r = np.broadcast_to(np.eye(3), batch + (3, 3))
    else:
        r = check_array(base_rotation, "base_rotation", (3, 3), leading=True)
        err = np.abs(np.matmul(np.swapaxes(r, -1, -2), r) - np.eye(3)).max(initial=0.0)
        if err > 1e-6 or np.any(np.linalg.det(r) <= 0):
            raise ValueError(
                f"expected base_rotation to be a rotation matrix (R^T R = I, det +1), "
                f"got orthogonality error {err:.2g}"
            )
        try:
            r = np.broadcast_to(r, batch + (3, 3))
        except ValueError as exc:
            raise ValueError(
                f"expected base_rotation of shape (3, 3) or {batch + (3, 3)}, got {r.shape}"
            ) from exc
    return p, r
