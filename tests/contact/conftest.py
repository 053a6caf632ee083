"""Shared fixtures: a synthetic free-space model of a tendon-driven catheter (tests/contact/
synthetic.py), trained on a sweep with a random bending-plane angle in the fiber frame."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))

import synthetic  # noqa: E402

from cathsense.contact import calibrate_model, train_free_space_model  # noqa: E402

CORE_ANGLES = np.deg2rad([0.0, 120.0, 240.0])


@pytest.fixture(scope="session")
def plane_angle():
    return float(np.random.default_rng(11).uniform(0, 2 * np.pi))


@pytest.fixture(scope="session")
def model(plane_angle):
    rng = np.random.default_rng(1)
    train, _ = synthetic.free_space(1200, rng=rng, angle=plane_angle)
    return calibrate_model(train_free_space_model(train, synthetic.grating_s(), CORE_ANGLES))


@pytest.fixture()
def syn():
    return synthetic
