import cv2
import numpy as np
import pytest

from calibration.blobfit import disc_cover, fit_disc_centre, square_inside
from calibration.markers import _weighted_centre

FULL_SCALE = 65535.0
SUB = 24  # sub-samples per pixel side of the reference rendering


def _render(centre, radius, brightness, shape=(30, 30), hollow=0.0, background=800.0, rng=None):
    """A uniformly bright disc integrated over each pixel by SUB × SUB sub-samples, clipped at the full scale;
    ``hollow`` pixels of radius around the centre read dark (a saturated Kinect marker)."""
    h, w = shape
    s = (np.arange(SUB) + 0.5) / SUB - 0.5
    vv, uu = np.mgrid[0:h, 0:w].astype(np.float64)
    su = uu[..., None, None] + s[None, None, None, :]
    sv = vv[..., None, None] + s[None, None, :, None]
    d = np.hypot(su - centre[0], sv - centre[1])
    cover = (d <= radius).mean(axis=(2, 3))
    image = background + brightness * cover
    if hollow > 0:
        image[np.hypot(uu - centre[0], vv - centre[1]) < hollow] = 0.0
    if rng is not None:
        image += rng.normal(scale=30.0, size=image.shape)
    return np.clip(image, 0, FULL_SCALE).astype(np.uint16)


def _contour(image, threshold=40000):
    contours, _ = cv2.findContours((image > threshold).astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    return max(contours, key=cv2.contourArea)


def test_square_inside_is_the_area_of_the_cut_square():
    rng = np.random.default_rng(0)
    grid = (np.arange(400) + 0.5) / 400 - 0.5
    gx, gy = np.meshgrid(grid, grid)
    for _ in range(20):
        ang, s = rng.uniform(0, 2 * np.pi), rng.uniform(-0.8, 0.8)
        n = np.array([np.cos(ang), np.sin(ang)])
        expected = np.mean(gx * n[0] + gy * n[1] <= s)
        assert square_inside(np.array(s), np.array(n[0]), np.array(n[1]))[0] == pytest.approx(expected, abs=5e-3)
    assert disc_cover(np.array([10.0]), np.array([10.0]), np.array([10.2, 9.9]), 3.0)[0][0] == 1.0
    assert disc_cover(np.array([20.0]), np.array([10.0]), np.array([10.2, 9.9]), 3.0)[0][0] == 0.0


@pytest.mark.parametrize(("brightness", "hollow", "limit"), [(3.0, 0.0, 0.02), (20.0, 0.0, 0.045), (20.0, 1.5, 0.045)])
def test_a_saturated_disc_is_centred_far_better_than_by_its_centroid(brightness, hollow, limit):
    """A marker's return far above the full scale saturates every pixel it touches much: the weighted centroid is left
    with the pixel grid's quantisation; the clipped-disc fit reads the unsaturated edge pixels (at 20× the full scale
    hardly any are left, and a hollow centre takes some of the edge away)."""
    rng = np.random.default_rng(5)
    fit_err, centroid_err = [], []
    for _ in range(30):
        centre = np.array([15.0, 14.0]) + rng.uniform(-0.5, 0.5, size=2)
        radius = rng.uniform(2.5, 3.5)
        image = _render(centre, radius, brightness * FULL_SCALE, hollow=hollow, rng=rng)
        contour = _contour(image)
        start = _weighted_centre(image, contour, np.array([15.0, 14.0]))
        centroid_err.append(np.hypot(*(start - centre)))
        fit_err.append(np.hypot(*(fit_disc_centre(image, contour, start) - centre)))
    fit_rms, centroid_rms = np.sqrt(np.mean(np.square(fit_err))), np.sqrt(np.mean(np.square(centroid_err)))
    print(f"fit {fit_rms:.4f} px RMS, weighted centroid {centroid_rms:.4f} px")
    assert fit_rms < limit and fit_rms < 0.5 * centroid_rms


def test_a_neighbouring_blob_and_a_flat_patch_do_not_move_the_fit():
    centre = np.array([12.3, 14.6])
    image = _render(centre, 3.0, 20 * FULL_SCALE, shape=(30, 36))
    other = _render(np.array([21.0, 14.0]), 2.0, 20 * FULL_SCALE, shape=(30, 36), background=0.0)
    both = np.maximum(image, other)
    contours, _ = cv2.findContours((both > 40000).astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    mine = min(contours, key=lambda c: np.hypot(*(c.reshape(-1, 2).mean(axis=0) - centre)))
    start = _weighted_centre(both, mine, centre)
    assert np.hypot(*(fit_disc_centre(both, mine, start) - centre)) < 0.05
    flat = np.full((20, 20), 500, dtype=np.uint16)
    box = np.array([[[5, 5]], [[5, 8]], [[8, 8]], [[8, 5]]], dtype=np.int32)
    assert np.array_equal(fit_disc_centre(flat, box, np.array([6.5, 6.5])), [6.5, 6.5])
