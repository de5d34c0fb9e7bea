"""A vectorised numpy raycaster for :class:`~topobench.datasets.synthetic.world.World`.

Pinhole camera at a fixed height, looking along the robot's x axis, OpenCV pixel convention (pixel centres
at integer coordinates, ``u = f_x X/Z + c_x``). Geometry is exact: a wall point ``(s, h)`` (metres along the
segment, height) is drawn at the pixel where the pinhole model projects it. Textures are sampled bilinearly
from a mip-map pyramid (``cv2.pyrDown``: level-l texel j sits at level-0 coordinate 2^l·j) chosen by the
pixel footprint, against distance aliasing.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from topobench.datasets.synthetic.world import World

__all__ = ["Camera", "render", "CONDITIONS", "intersect"]

CONDITIONS = ("base", "night", "sunny", "blinds")


@dataclass(frozen=True)
class Camera:
    width: int = 320
    height: int = 240
    hfov_deg: float = 70.0

    @property
    def fx(self) -> float:
        return (self.width / 2.0) / np.tan(np.radians(self.hfov_deg) / 2.0)

    @property
    def K(self) -> NDArray[np.float64]:
        f = self.fx
        return np.array([[f, 0.0, (self.width - 1) / 2.0], [0.0, f, (self.height - 1) / 2.0], [0.0, 0.0, 1.0]])


def intersect(world: World, origin: NDArray[np.float64], dirs: NDArray[np.float64]):
    """Nearest wall hit of each ray ``origin + t·dir`` (dirs (W, 2), forward component = depth).

    Returns ``(t, segment index, s along segment [m])``; ``t = inf`` where nothing is hit.
    """
    p0, p1, _, _ = world.segment_arrays()
    e = p1 - p0                                        # (S, 2)
    w = p0 - origin                                    # (S, 2)
    den = dirs[:, None, 0] * e[None, :, 1] - dirs[:, None, 1] * e[None, :, 0]   # d × e, (W, S)
    wxe = w[None, :, 0] * e[None, :, 1] - w[None, :, 1] * e[None, :, 0]
    wxd = w[None, :, 0] * dirs[:, None, 1] - w[None, :, 1] * dirs[:, None, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = wxe / den
        tau = wxd / den
    valid = (np.abs(den) > 1e-12) & (t > 1e-3) & (tau >= 0) & (tau <= 1)
    t = np.where(valid, t, np.inf)
    idx = np.argmin(t, axis=1)
    cols = np.arange(len(dirs))
    tbest = t[cols, idx]
    lens = np.linalg.norm(e, axis=1)
    return tbest, idx, tau[cols, idx] * lens[idx]


def _bilinear(img: NDArray[np.float32], x: NDArray[np.float64], y: NDArray[np.float64]) -> NDArray[np.float32]:
    h, w = img.shape[:2]
    x = np.clip(x, 0, w - 1.001)
    y = np.clip(y, 0, h - 1.001)
    x0, y0 = np.floor(x).astype(np.int64), np.floor(y).astype(np.int64)
    fx, fy = (x - x0)[:, None].astype(np.float32), (y - y0)[:, None].astype(np.float32)
    a = img[y0, x0] * (1 - fx) + img[y0, x0 + 1] * fx
    b = img[y0 + 1, x0] * (1 - fx) + img[y0 + 1, x0 + 1] * fx
    return a * (1 - fy) + b * fy


def _hash2(ix: NDArray[np.int64], iy: NDArray[np.int64]) -> NDArray[np.int64]:
    h = (ix * 73856093) ^ (iy * 19349663)
    return (h ^ (h >> 13)) & 0x7FFFFFFF


def _read_correctly(world: World, px: NDArray[np.float64], seg: NDArray[np.int64], p0: NDArray[np.float64],
                    p1: NDArray[np.float64], origin: NDArray[np.float64]) -> NDArray[np.float64]:
    """Atlas columns ``px`` with every panel mirrored in place where its wall is seen from its left.

    The atlas runs along a segment from ``p0`` to ``p1``. A viewer on the right of that direction
    (``(p1 − p0) × (o − p0) < 0``) sees ``p0`` on the left of the image, so the texture reads left to right;
    from the other side it would read as its mirror image. There each panel's columns ``[a, b)`` are mirrored,
    texel centre ``j ↦ a + b − 1 − j``: the text reads correctly and every panel keeps its place on the wall
    (the aliasing stretches stay twins).
    """
    bounds = world.panel_columns
    if not len(bounds):
        return px
    e = p1 - p0
    w = origin[None, :] - p0
    seen_from_left = (e[:, 0] * w[:, 1] - e[:, 1] * w[:, 0]) > 0
    flip = seen_from_left[seg]
    if not flip.any():
        return px
    k = np.clip(np.searchsorted(bounds[:, 0], px[flip] + 0.5, side="right") - 1, 0, len(bounds) - 1)
    out = px.copy()
    out[flip] = bounds[k, 0] + bounds[k, 1] - 1.0 - px[flip]
    return out


def render(world: World, pose: NDArray[np.float64], condition: str = "base", cam: Camera = Camera(),
           rng: np.random.Generator | None = None) -> NDArray[np.uint8]:
    """Render the RGB image seen from SE(2) ``pose`` (x, y, yaw) under ``condition``."""
    if condition not in CONDITIONS:
        raise ValueError(f"unknown condition {condition!r}; known: {', '.join(CONDITIONS)}")
    W, H = cam.width, cam.height
    K = cam.K
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    c, s = np.cos(pose[2]), np.sin(pose[2])
    u = np.arange(W, dtype=np.float64)
    lat = -(u - cx) / fx                                   # left component for depth 1
    dirs = np.stack([c - s * lat, s + c * lat], axis=1)    # world direction with unit forward depth
    origin = np.asarray(pose[:2], dtype=np.float64)
    t, seg_idx, along = intersect(world, origin, dirs)
    seg_p0, seg_p1, heights, u0s = world.segment_arrays()
    cam_h = world.cam_height

    v = np.arange(H, dtype=np.float64)[:, None]            # (H, 1)
    dv = v - cy
    T = t[None, :]                                         # (1, W)
    # world height of the wall point seen by each pixel; floor / ceiling depths
    with np.errstate(divide="ignore", invalid="ignore"):
        hgt = cam_h - dv * T / fy
        wall_top = heights[seg_idx][None, :]
        is_wall = np.isfinite(T) & (hgt >= 0) & (hgt <= wall_top)
        t_floor = np.where(dv > 0, cam_h * fy / dv, np.inf)
        t_ceil = np.where(dv < 0, (wall_top - cam_h) * fy / (-dv), np.inf) if world.ceiling else np.inf
    is_floor = ~is_wall & (dv > 0)
    is_ceil = ~is_wall & (dv <= 0) & world.ceiling & np.isfinite(np.broadcast_to(t_ceil, (H, W)))
    is_sky = ~is_wall & ~is_floor & ~is_ceil

    out = np.zeros((H, W, 3), np.float32)
    lit = condition in ("night", "sunny")  # only these need the world coordinates of every pixel
    X = np.zeros((H, W))
    Y = np.zeros((H, W))
    Z = np.zeros((H, W))
    variant = "blinds" if condition == "blinds" else "base"
    pyr = world.pyramids[variant]
    d = world.density

    # ---- walls
    vv, uu = np.nonzero(is_wall)
    if vv.size:
        seg = seg_idx[uu]
        depth = t[uu]
        px = u0s[seg] + along[uu] * d
        px = _read_correctly(world, px, seg, seg_p0, seg_p1, origin)
        py = (heights[seg] - hgt[vv, uu]) * d
        # footprint in texels: depth/fx metres per pixel, stretched by the incidence angle
        e = (seg_p1 - seg_p0)[seg]
        e /= np.linalg.norm(e, axis=1, keepdims=True)
        dd = dirs[uu] / np.linalg.norm(dirs[uu], axis=1, keepdims=True)
        cos_inc = np.abs(dd[:, 0] * e[:, 1] - dd[:, 1] * e[:, 0])
        # geometric mean of the vertical (depth/fx) and the incidence-stretched horizontal footprint
        fp = depth / fx * d / np.sqrt(np.maximum(cos_inc, 0.25))
        level = np.clip(np.floor(np.log2(np.maximum(fp, 1e-9))), 0, len(pyr) - 1).astype(int)
        col = np.empty((vv.size, 3), np.float32)
        for lvl in np.unique(level):
            m = level == lvl
            scale = 2.0 ** lvl
            col[m] = _bilinear(pyr[lvl], px[m] / scale, py[m] / scale)
        out[vv, uu] = col
        if lit:
            X[vv, uu] = origin[0] + depth * dirs[uu, 0]
            Y[vv, uu] = origin[1] + depth * dirs[uu, 1]
            Z[vv, uu] = hgt[vv, uu]

    # ---- floor (tiles with grout lines, per-tile colour jitter, faded with distance)
    vv, uu = np.nonzero(is_floor)
    if vv.size:
        tf = t_floor[vv, 0]
        fxw = origin[0] + tf * dirs[uu, 0]
        fyw = origin[1] + tf * dirs[uu, 1]
        tile = world.floor_tile
        ix, iy = np.floor(fxw / tile).astype(np.int64), np.floor(fyw / tile).astype(np.int64)
        ix = ix % max(1, int(round(world.floor_period / tile)))  # periodic floor: aliasing stretches match
        base = world.floor_colors[_hash2(ix, iy) % len(world.floor_colors)].astype(np.float32)
        fpm = tf / fx * 2.0                                  # metres per pixel on the ground (oblique)
        gx = np.abs(fxw / tile - np.round(fxw / tile)) * tile
        gy = np.abs(fyw / tile - np.round(fyw / tile)) * tile
        line_w = 0.02 * tile
        grout = np.minimum(gx, gy) < line_w
        fade = np.clip(1.0 - fpm / (4.0 * line_w), 0.0, 1.0)[:, None]
        mean = world.floor_colors.mean(axis=0).astype(np.float32)
        col = base * fade + mean * (1 - fade)
        col = np.where(grout[:, None], col * (1 - 0.45 * fade), col)
        out[vv, uu] = col
        if lit:
            X[vv, uu], Y[vv, uu] = fxw, fyw

    # ---- ceiling / sky
    vv, uu = np.nonzero(is_ceil)
    if vv.size:
        out[vv, uu] = np.array([215, 215, 210], np.float32) * (0.85 + 0.15 * (vv / cy))[:, None]
        if lit:
            tc = np.broadcast_to(t_ceil, (H, W))[vv, uu]
            X[vv, uu] = origin[0] + tc * dirs[uu, 0]
            Y[vv, uu] = origin[1] + tc * dirs[uu, 1]
            Z[vv, uu] = heights[seg_idx[uu]]
    vv, uu = np.nonzero(is_sky)
    if vv.size:
        g = (vv / max(cy, 1))[:, None]
        out[vv, uu] = np.array([120, 160, 220], np.float32) * (1 - g) + np.array([225, 230, 240], np.float32) * g
        Z[vv, uu] = 1e3

    out = _lighting(world, out, X, Y, Z, is_sky, condition, rng)
    return np.clip(out + 0.5, 0, 255).astype(np.uint8)


def _lighting(world: World, img: NDArray[np.float32], X, Y, Z, sky, condition: str,
              rng: np.random.Generator | None) -> NDArray[np.float32]:
    if condition in ("base",):
        return img
    if condition == "blinds":
        return img * 0.92
    if condition == "night":
        sigma = 1.0 if world.kind == "indoor" else 9.0
        light = np.full(X.shape, 0.22, np.float32)
        for lx, ly in world.lamps:
            d2 = (X - lx) ** 2 + (Y - ly) ** 2
            light += 0.4 * np.exp(-d2 / (2 * sigma**2)).astype(np.float32)
        light = np.where(sky, 0.08, light)
        out = img * light[..., None] * np.array([1.0, 0.95, 0.8], np.float32)
        gen = rng if rng is not None else np.random.default_rng(0)
        return out + gen.normal(0, 4.0, size=img.shape).astype(np.float32)
    # sunny: over-exposure and hard light patches (sun through windows / between buildings) and shadows
    out = img * 1.8 + 40.0
    lit = np.zeros(X.shape, bool)
    for px, py, r, ang in world.sun_patches:
        ca, sa = np.cos(ang), np.sin(ang)
        dx, dy = X - px, Y - py
        a = (ca * dx + sa * dy) / r
        b = (-sa * dx + ca * dy) / (0.4 * r)
        lit |= (a**2 + b**2 < 1.0) & (Z < 2.0 if world.kind == "indoor" else Z < 30.0)
    stripes = (np.floor((X + Y) * (3.0 if world.kind == "indoor" else 0.4)) % 2 == 0)
    # hard cast shadows (window frames / buildings) darken bands outside the patches
    shadow = ~lit & (np.floor(X * (0.8 if world.kind == "indoor" else 0.08)) % 3 == 0) & (Z < 1e3)
    factor = np.where(lit, np.where(stripes, 2.2, 1.6), np.where(shadow, 0.45, 1.0)).astype(np.float32)
    return out * factor[..., None]
