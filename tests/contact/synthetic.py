"""Synthetic curvature of a tendon-driven catheter, for the contact tests (no simulator).

Planar free-space family: the tendon tension decays proximally by friction (capstan law,
T(s) = T_tip exp(-mu (L - s))), so the actuation curvature is k_act(s; a) = a k0 exp(-mu (L - s))
(1 + 0.3 a^2) along the bending-plane direction u (a in [-1, 1]: left/right bending). A point
force at s_c adds a moment growing linearly proximal of it (Euler-Bernoulli, small deflection):
k_ext(s) = f (s_c - s)_+ along its own direction. The bending-plane angle of the fiber frame is
random per catheter (fixtures must not be centred/planar in the fiber frame).
"""

from __future__ import annotations

import numpy as np

N_GRATINGS = 38
SPACING_MM = 10.0
TIP_MM = 400.0  # tendon anchor beyond the last grating


def grating_s() -> np.ndarray:
    return np.arange(N_GRATINGS) * SPACING_MM


def actuation(s, a, *, k0=0.008, mu=0.006, angle=0.3):
    """k_act (F, N, 2) for actuation values a (F,) along bending-plane angle ``angle``."""
    a = np.atleast_1d(np.asarray(a, dtype=float))
    mag = a[:, None] * k0 * np.exp(-mu * (TIP_MM - s))[None] * (1 + 0.3 * a[:, None] ** 2)
    u = np.array([np.cos(angle), np.sin(angle)])
    return mag[..., None] * u


def contact(s, s_c, f, *, angle):
    """k_ext (N, 2) of a point force at s_c of strength f (1/mm per mm) along ``angle``."""
    u = np.array([np.cos(angle), np.sin(angle)])
    return (f * np.clip(s_c - s, 0.0, None))[:, None] * u


def free_space(n_frames, *, rng, noise=2e-5, angle=0.3, cycles=3.0):
    """A free-space sweep of actuation a(t) = sin(2 pi cycles t / T) with jitter, (F, N, 2)."""
    s = grating_s()
    t = np.arange(n_frames) / n_frames
    a = np.sin(2 * np.pi * cycles * t + rng.uniform(0, 2 * np.pi)) * 1.05
    a = a + rng.normal(0, 0.01, n_frames)
    return actuation(s, a, angle=angle) + rng.normal(0, noise, (n_frames, s.size, 2)), a


def contact_frame(a, contacts, *, rng, noise=2e-5, angle=0.3):
    """One measured frame (N, 2) at actuation a with contacts [(s_c, f, direction angle)]."""
    s = grating_s()
    k = actuation(s, [a], angle=angle)[0]
    for s_c, f, ang in contacts:
        k = k + contact(s, s_c, f, angle=ang)
    return k + rng.normal(0, noise, k.shape)
