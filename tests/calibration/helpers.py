"""Small shared builders for the calibration tests."""

from __future__ import annotations

import numpy as np

from calibration.camera import CameraCalibration

KINECT_K = np.array([[365.2, 0.0, 257.1], [0.0, 364.8, 205.4], [0.0, 0.0, 1.0]])
KINECT_DIST = np.array([0.092, -0.271, 0.0006, -0.0004, 0.094])


def kinect(name="kinect_1", rvec=(0.0, 0.0, 0.0), tvec=(0.0, 0.0, 0.0), depth_offset=0.0, dist=KINECT_DIST):
    return CameraCalibration(name, (512, 424), KINECT_K, np.asarray(dist, dtype=float), np.asarray(rvec, dtype=float),
                             np.asarray(tvec, dtype=float), depth_offset=depth_offset)
