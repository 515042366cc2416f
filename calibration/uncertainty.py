"""Pose uncertainty: sampling poses from a covariance and turning sampled poses into 95 % error bounds.

A pose covariance here is the (6, 6) covariance of a small world-frame
correction δ = (ω, t) — rotation vector in radians, then translation in metres
— applied on the left: ``T_true ≈ exp(δ) · T_estimated``.  Cameras keep theirs
in their ``[cam_N]`` table (``pose_covariance``), written by whichever step set
the pose, so later steps (robot, check) can carry it into their own bounds; ``ray_pose_covariance`` and
``pose_lens_response`` split it into the pose's response to the camera's own lens error and the rest, for steps
that cast rays through that lens (where the two errors cancel).
World metres, radians inside, millimetres and degrees in reports.
"""

from __future__ import annotations

import numpy as np

from calibration.camera import CameraCalibration
from calibration.frames import invert_pose, make_pose, matrix_to_rodrigues, rodrigues_to_matrix
from calibration.rigid import pose_difference

#: The share of samples an error bound covers.
COVERAGE = 0.95


#: ``extra`` keys: the camera's pose covariance once its response to its own lens error is taken out, and that
#: response, (6, 4) pose correction per pixel of (δfx, δfy, δcx, δcy) — for rays cast through that same lens.
RAY_COVARIANCE = "ray_pose_covariance"
LENS_RESPONSE = "pose_lens_response"


def pose_covariance(camera: CameraCalibration, key: str = "pose_covariance") -> np.ndarray | None:
    """The camera's stored (6, 6) pose covariance (``key`` of its ``extra``), or None when no step stored one."""
    cov = camera.extra.get(key)
    if cov is None:
        return None
    cov = np.asarray(cov, dtype=np.float64)
    shape = (6, 4) if key == LENS_RESPONSE else (6, 6)
    return cov if cov.shape == shape and np.isfinite(cov).all() else None


def with_covariance(camera: CameraCalibration, covariance: np.ndarray | None, key: str = "pose_covariance") -> CameraCalibration:
    """``camera`` with its pose covariance ``key`` replaced (None removes it)."""
    from dataclasses import replace

    extra = {k: v for k, v in camera.extra.items() if k != key}
    if covariance is not None:
        extra[key] = np.asarray(covariance, dtype=np.float64).tolist()
    return replace(camera, extra=extra)


def perturb(pose: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """exp(δ) · pose for a (6,) δ = (ω rad, t m), world frame on the left."""
    return make_pose(rodrigues_to_matrix(delta[:3]), delta[3:]) @ pose


def sample_pose(pose: np.ndarray, covariance: np.ndarray | None, rng: np.random.Generator) -> np.ndarray:
    """One pose drawn around ``pose`` (4, 4) from a (6, 6) covariance (None: the pose itself)."""
    if covariance is None:
        return pose
    return perturb(pose, rng.multivariate_normal(np.zeros(6), covariance))


def sample_camera(camera: CameraCalibration, rng: np.random.Generator) -> CameraCalibration:
    """The camera with its extrinsics drawn from its stored pose covariance (unchanged when it has none)."""
    from dataclasses import replace

    cov = pose_covariance(camera)
    if cov is None:
        return camera
    t_cw = invert_pose(sample_pose(camera.T_world_camera, cov, rng))
    return replace(camera, rotation=matrix_to_rodrigues(t_cw[:3, :3]), translation=t_cw[:3, 3])


def error_bounds(nominal: np.ndarray, samples: list[np.ndarray]) -> tuple[float, float]:
    """95 % bounds (metres, degrees) of the distance between ``nominal`` (4, 4) and poses sampled around it."""
    if not samples:
        return float("nan"), float("nan")
    diffs = np.array([pose_difference(nominal, s) for s in samples])
    return float(np.quantile(diffs[:, 0], COVERAGE)), float(np.quantile(diffs[:, 1], COVERAGE))


def covariance_bounds(pose: np.ndarray, covariance: np.ndarray | None, rng: np.random.Generator, samples: int = 400) -> tuple[float, float]:
    """95 % bounds (metres, degrees) of the error of ``pose`` (4, 4) that a (6, 6) covariance predicts (NaN without one).

    The position error is that of the pose's translation (a camera's centre), so a rotation about the world
    origin counts with its lever arm.
    """
    if covariance is None:
        return float("nan"), float("nan")
    return error_bounds(pose, [sample_pose(pose, covariance, rng) for _ in range(samples)])


def pose_deltas(nominal: np.ndarray, samples: list[np.ndarray]) -> np.ndarray:
    """(S, 6) left corrections δ that carry ``nominal`` onto each sampled pose."""
    out = []
    for s in samples:
        d = s @ invert_pose(nominal)
        out.append(np.concatenate([matrix_to_rodrigues(d[:3, :3]), d[:3, 3]]))
    return np.array(out).reshape(-1, 6)


def covariance_from_samples(nominal: np.ndarray, samples: list[np.ndarray]) -> np.ndarray:
    """(6, 6) covariance of the left corrections δ that carry ``nominal`` onto each sampled pose."""
    deltas = pose_deltas(nominal, samples)
    return np.cov(deltas.T) if len(deltas) > 1 else np.zeros((6, 6))
