"""Procedural textures of the lab, crate and avatar (tileable images, generated in-house).

Each function returns an (H, W, 3) uint8 sRGB image, row 0 at the top, that
tiles seamlessly (noise is filtered with wrap-around).  Randomness comes from
the ``rng`` passed in, so a build is reproducible.  Used only by
``assets/build_assets.py``.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter


def _noise(rng: np.random.Generator, size: int, sigma: float) -> np.ndarray:
    """Tileable smooth noise in [0, 1], (size, size)."""
    n = gaussian_filter(rng.standard_normal((size, size)), sigma, mode="wrap")
    n -= n.min()
    return n / max(n.max(), 1e-12)


def _to_image(rgb: np.ndarray) -> np.ndarray:
    return (np.clip(rgb, 0, 1) * 255 + 0.5).astype(np.uint8)


def _palette(t: np.ndarray, a, b) -> np.ndarray:
    a, b = np.asarray(a, float), np.asarray(b, float)
    return a + (b - a) * t[..., None]


def wood(rng: np.random.Generator, size: int = 256) -> np.ndarray:
    """Light oak: growth rings bent by low-frequency noise, plus fine pores along the grain."""
    y, x = np.mgrid[0:size, 0:size] / size
    warp = _noise(rng, size, size / 8) * 0.9
    rings = 0.5 + 0.5 * np.sin(2 * np.pi * (9 * y + 3 * warp + 0.15 * np.sin(2 * np.pi * x)))
    pores = gaussian_filter(rng.standard_normal((size, size)), (0.6, 6), mode="wrap")
    pores = (pores - pores.min()) / np.ptp(pores)
    t = 0.65 * rings**3 + 0.35 * pores
    return _to_image(_palette(t, (0.78, 0.60, 0.40), (0.52, 0.34, 0.18)))


def floor_tiles(rng: np.random.Generator, size: int = 256, tiles: int = 4) -> np.ndarray:
    """Vinyl floor tiles (tiles × tiles per image) with grout lines, per-tile tint and speckle."""
    y, x = np.mgrid[0:size, 0:size]
    cell = size // tiles
    tint = rng.uniform(-0.04, 0.04, (tiles, tiles))[y // cell, x // cell]
    speck = _noise(rng, size, 0.8) - 0.5
    base = 0.72 + tint + 0.12 * speck
    rgb = np.stack([base * 0.93, base * 0.95, base], axis=-1)
    edge = np.minimum(np.minimum(x % cell, cell - 1 - x % cell), np.minimum(y % cell, cell - 1 - y % cell))
    grout = np.clip(1.5 - edge, 0, 1)[..., None]
    return _to_image(rgb * (1 - grout) + grout * np.array([0.42, 0.42, 0.44]))


def crate_plastic(rng: np.random.Generator, size: int = 256, color=(0.10, 0.28, 0.70)) -> np.ndarray:
    """Moulded crate plastic: a coloured base with a grid of slot openings and a slight mottling."""
    y, x = np.mgrid[0:size, 0:size] / size
    mottle = _noise(rng, size, 3) - 0.5
    base = np.asarray(color) * (1 + 0.15 * mottle[..., None])
    # slots: rounded rectangles on a 4 × 6 grid (darker, as the holes of a milk crate)
    gx, gy = (x * 4) % 1, (y * 6) % 1
    slot = (np.abs(gx - 0.5) < 0.32) & (np.abs(gy - 0.5) < 0.28)
    rim = ((np.abs(gx - 0.5) < 0.36) & (np.abs(gy - 0.5) < 0.33)) & ~slot
    out = base.copy()
    out[slot] *= 0.25
    out[rim] *= 1.25
    return _to_image(out)


def fabric(rng: np.random.Generator, size: int = 256, color=(0.20, 0.32, 0.42)) -> np.ndarray:
    """Woven cloth: alternating warp and weft threads with thread-to-thread variation."""
    y, x = np.mgrid[0:size, 0:size]
    period = 8
    warp = 0.5 + 0.5 * np.cos(2 * np.pi * x / period)
    weft = 0.5 + 0.5 * np.cos(2 * np.pi * y / period)
    over = ((x // period + y // period) % 2).astype(float)
    weave = over * warp + (1 - over) * weft
    var = gaussian_filter(rng.standard_normal((size, size)), (0.5, 3), mode="wrap")
    shade = 0.75 + 0.25 * weave + 0.05 * var
    return _to_image(np.asarray(color) * shade[..., None] * 1.3)


def wall_paint(rng: np.random.Generator, size: int = 256) -> np.ndarray:
    """Off-white painted plaster with a fine roller stipple."""
    stipple = _noise(rng, size, 1.2) - 0.5
    cloud = _noise(rng, size, 20) - 0.5
    v = 0.86 + 0.05 * stipple + 0.03 * cloud
    return _to_image(np.stack([v, v * 0.98, v * 0.93], axis=-1))


def brushed_metal(rng: np.random.Generator, size: int = 128) -> np.ndarray:
    """Brushed aluminium: streaks along the image rows."""
    streak = gaussian_filter(rng.standard_normal((size, size)), (0.4, 12), mode="wrap")
    streak = (streak - streak.min()) / np.ptp(streak)
    v = 0.62 + 0.2 * streak
    return _to_image(np.stack([v, v, v * 1.03], axis=-1))


def skin(rng: np.random.Generator, size: int = 64) -> np.ndarray:
    """Skin tone with faint blotches (hands and head of the avatar)."""
    v = _noise(rng, size, 4) - 0.5
    return _to_image(np.array([0.86, 0.66, 0.54]) * (1 + 0.06 * v[..., None]))
