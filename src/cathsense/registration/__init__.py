"""Rigid registration (Horn 1987 / SVD) of shapes onto EM sensor poses; spatial calibration."""

from cathsense.registration.calibration import SensorCalibration, calibrate_sensor_arc_lengths
from cathsense.registration.rigid import (
    DEFAULT_LEVER_FRACTION,
    RigidTransform,
    RigidTransformBatch,
    register_points,
    register_poses,
    register_poses_batch,
    weighted_kabsch,
)

__all__ = [
    "DEFAULT_LEVER_FRACTION",
    "RigidTransform",
    "RigidTransformBatch",
    "SensorCalibration",
    "calibrate_sensor_arc_lengths",
    "register_points",
    "register_poses",
    "register_poses_batch",
    "weighted_kabsch",
]
