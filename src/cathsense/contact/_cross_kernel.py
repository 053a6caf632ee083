"""Compiled primitives of the suffix pass over the training frames, shared by the separate
kernels (:mod:`cathsense.contact._kernels`) and the fused frame kernel
(:mod:`cathsense.contact._frame_kernel`): one grating's update of the cross suffix sums
zw = sum_g z_g conj(w_g), and the plain and rotated minima of the distances they give."""

from __future__ import annotations

import numpy as np

try:  # pragma: no cover - numba is a dependency
    from numba import njit
except ImportError:  # pragma: no cover
    njit = None


#: Training frames per block of the rotated minimum's branch-free pre-test (_rotated_argmin).
ROT_BLOCK = 64


def _cross_step(r_in, i_in, r_out, i_out, ax, ay, zzg, wx, wy, ww, dp, mag2):  # pragma: no cover
    # one grating of the cross suffix sums zw += z_g conj(w_g) over the training frames (out
    # may be in), with the plain distance zz + ww - 2 Re zw and |zw|^2 of the running sums
    for m in range(r_in.shape[0]):  # no branch: this loop vectorises
        r = r_in[m] + (ax * wx[m] + ay * wy[m])
        i = i_in[m] + (ay * wx[m] - ax * wy[m])
        r_out[m] = r
        i_out[m] = i
        dp[m] = (zzg + ww[m]) - 2.0 * r
        mag2[m] = r * r + i * i


def _plain_minimum(dp):  # pragma: no cover - compiled
    # min of the plain distances in four independent chains (one chain waits on every
    # comparison; a minimum does not depend on the order: the same value)
    m_train = dp.shape[0]
    m4 = m_train - m_train % 4
    lo0 = np.inf
    lo1 = np.inf
    lo2 = np.inf
    lo3 = np.inf
    for m in range(0, m4, 4):
        lo0 = min(lo0, dp[m])
        lo1 = min(lo1, dp[m + 1])
        lo2 = min(lo2, dp[m + 2])
        lo3 = min(lo3, dp[m + 3])
    for m in range(m4, m_train):
        lo0 = min(lo0, dp[m])
    return min(min(lo0, lo1), min(lo2, lo3))


def _rotated_argmin(zzg, wwt_g, mag2):  # pragma: no cover - compiled
    # the training frame of the least rotated distance zz + ww - 2 |zw| (|zw|^2 = mag2); the
    # caller evaluates its value again with hypot, as the reference computes |zw|
    m_train = mag2.shape[0]
    lo_rot = np.inf
    arg_rot = 0
    for b0 in range(0, m_train, ROT_BLOCK):
        b1 = min(b0 + ROT_BLOCK, m_train)
        # the test below with this block's starting lo_rot, branch-free (it vectorises); lo_rot
        # only decreases, so a block none passes now has none passing the loop after it
        hits = 0
        for m in range(b0, b1):
            gap = (zzg + wwt_g[m]) - lo_rot
            hits += (gap <= 0.0) | (4.0 * mag2[m] > gap * gap)
        if hits == 0:
            continue
        for m in range(b0, b1):
            # base - 2 |zw| < lo_rot needs 4 |zw|^2 > (base - lo_rot)^2 where base > lo_rot:
            # most training frames are rejected without a square root
            base = zzg + wwt_g[m]
            gap = base - lo_rot
            if gap <= 0.0 or 4.0 * mag2[m] > gap * gap:
                d = base - 2.0 * np.sqrt(mag2[m])
                if d < lo_rot:
                    lo_rot = d
                    arg_rot = m
    return arg_rot


if njit is not None:
    _cross_step = njit(cache=True, nogil=True)(_cross_step)
    _plain_minimum = njit(cache=True, nogil=True)(_plain_minimum)
    _rotated_argmin = njit(cache=True, nogil=True)(_rotated_argmin)

# plain names for the kernels of the other contact modules
cross_step_kernel = _cross_step
plain_minimum_kernel = _plain_minimum
rotated_argmin_kernel = _rotated_argmin
