"""Procedural worlds: vertical wall segments with textured panels, a floor, a ceiling or sky, and paths.

A world is a deterministic function of its parameters (and seed). Textures carry real image structure
(bricks, posters, text labels, doors, windows, per-texel noise) so that local features and global
descriptors work on the rendered pixels; deliberate *aliasing pairs* reuse the same panels at two distant
places, and the ``blinds`` condition repaints a subset of panels.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import NDArray

__all__ = ["Segment", "World", "build_world", "INDOOR", "OUTDOOR"]

GENERATOR_VERSION = 1


@dataclass
class Segment:
    """A vertical wall from ``p0`` to ``p1`` (metres), ``height`` high, textured from atlas column ``u0``."""

    p0: NDArray[np.float64]
    p1: NDArray[np.float64]
    height: float
    u0: int = 0  # first atlas column (level 0)
    panels: list[tuple[float, float, int]] = field(default_factory=list)  # (start m, end m, panel id)

    @property
    def length(self) -> float:
        return float(np.linalg.norm(self.p1 - self.p0))


@dataclass
class World:
    """Geometry, texture atlases (one per appearance variant) and the traversal paths."""

    kind: str
    segments: list[Segment]
    density: float                        # texels per metre
    atlas: dict[str, NDArray[np.uint8]]   # variant → H×W×3 (RGB) atlas
    pyramids: dict[str, list[NDArray[np.float32]]]
    floor_tile: float
    floor_period: float
    floor_colors: NDArray[np.float64]
    ceiling: bool
    cam_height: float
    paths: list[NDArray[np.float64]]      # waypoint polylines, (n, 2) each
    aliasing: list[dict] = field(default_factory=list)
    lamps: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 2)))
    sun_patches: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 4)))
    #: atlas columns ``[a, b)`` of every panel (level 0), in atlas order: the renderer mirrors a panel in place
    #: when its wall is seen from the side on which the atlas runs right to left, so that text reads correctly
    panel_columns: NDArray[np.int64] = field(default_factory=lambda: np.zeros((0, 2), np.int64))

    def segment_arrays(self) -> tuple[NDArray[np.float64], ...]:
        p0 = np.array([s.p0 for s in self.segments])
        p1 = np.array([s.p1 for s in self.segments])
        h = np.array([s.height for s in self.segments])
        u0 = np.array([s.u0 for s in self.segments], dtype=np.float64)
        return p0, p1, h, u0


# ------------------------------------------------------------------------------------------------ layouts
#: Office floor: a long corridor, a turn into a second corridor, an office room with a doorway.
INDOOR = {
    "kind": "indoor",
    "density": 96.0,
    "wall_height": 2.6,
    "cam_height": 1.0,
    "floor_tile": 0.5,
    "ceiling": True,
    # closed wall polylines (metres)
    "walls": [
        [(0.0, 0.0), (26.0, 0.0), (26.0, 12.0), (23.4, 12.0), (23.4, 2.6), (9.8, 2.6)],
        [(8.2, 2.6), (0.0, 2.6), (0.0, 0.0)],
        # office room north of the corridor, entered through the door gap between x = 8.2 and 9.8
        [(8.2, 2.6), (8.2, 7.6), (3.0, 7.6), (3.0, 2.6)],
        [(9.8, 2.6), (9.8, 7.6), (14.0, 7.6), (14.0, 2.6)],
    ],
    # pillars along the corridor: (x, y, half size)
    "pillars": [(5.5, 0.25, 0.2), (17.5, 0.25, 0.2), (11.0, 2.35, 0.2), (25.75, 6.0, 0.2)],
    # the route: corridor east, into the second corridor north, back, into the room and out
    "path": [(0.9, 1.3), (22.0, 1.3), (24.7, 2.2), (24.7, 10.8)],
    # two stretches of corridor with identical panels (perceptual aliasing): (x0, x1) on both long walls
    "aliasing": [((1.0, 7.0), (13.0, 19.0))],
    "floor_period": 12.0,
    "lamp_spacing": 3.0,
}

#: A few hundred metres of streets between building facades.
OUTDOOR = {
    "kind": "outdoor",
    "density": 24.0,
    "wall_height": 14.0,
    "cam_height": 1.6,
    "floor_tile": 2.0,
    "ceiling": False,
    "walls": [
        # south side of an east-west street (y = 0), north side at y = 14; a cross street at x = 180–194
        [(-10.0, 0.0), (180.0, 0.0), (180.0, -120.0)],
        [(194.0, -120.0), (194.0, 0.0), (260.0, 0.0)],
        [(-10.0, 14.0), (260.0, 14.0)],
        [(-10.0, 0.0), (-10.0, 14.0)],
        [(260.0, 0.0), (260.0, 14.0)],
        [(180.0, -120.0), (194.0, -120.0)],
    ],
    "pillars": [],
    "path": [(-4.0, 4.5), (183.0, 4.5), (184.5, 3.0), (184.5, -115.0)],
    "aliasing": [((20.0, 50.0), (110.0, 140.0))],
    "floor_period": 90.0,
    "lamp_spacing": 25.0,
}


def _polyline_segments(points: list[tuple[float, float]]) -> list[tuple[NDArray, NDArray]]:
    pts = [np.array(p, dtype=np.float64) for p in points]
    return [(a, b) for a, b in zip(pts[:-1], pts[1:], strict=False) if np.linalg.norm(b - a) > 1e-9]


# ------------------------------------------------------------------------------------------------ textures
_WORDS = ["EXIT", "LAB", "ROOM", "OFFICE", "PRINTER", "KITCHEN", "STAIRS", "LIFT", "MEETING", "ARCHIVE",
          "SERVER", "LIBRARY", "CAFE", "BANK", "HOTEL", "PHARMACY", "BAKERY", "GARAGE", "MARKET", "SHOP"]


def _noise(rng: np.random.Generator, h: int, w: int, amp: float) -> NDArray[np.float32]:
    return rng.normal(0.0, amp, size=(h, w, 1)).astype(np.float32)


def _panel(rng: np.random.Generator, h: int, w: int, kind: str, density: float) -> NDArray[np.uint8]:
    """One textured panel of ``h × w`` texels with unique, matchable content."""
    base = rng.uniform(70, 200, size=3)
    img = np.empty((h, w, 3), np.float32)
    img[:] = base
    img += _noise(rng, h, w, 6.0)
    choice = rng.choice(["brick", "poster", "door", "plain", "window", "sign"],
                        p=[0.2, 0.3, 0.12, 0.13, 0.13, 0.12] if kind == "indoor" else
                        [0.25, 0.15, 0.1, 0.05, 0.35, 0.1])
    d = density
    if choice == "brick":
        bh, bw = int(0.075 * d * (1 if kind == "indoor" else 3)), int(0.22 * d * (1 if kind == "indoor" else 3))
        bh, bw = max(bh, 3), max(bw, 6)
        for r, y in enumerate(range(0, h, bh)):
            off = (r % 2) * bw // 2
            for x in range(-off, w, bw):
                col = base * rng.uniform(0.75, 1.2) + rng.normal(0, 8, 3)
                img[y:y + bh - 1, max(x, 0):max(x + bw - 1, 0)] = col
        img += _noise(rng, h, w, 5.0)
    if choice in ("poster", "sign", "plain", "brick"):
        n_items = {"poster": 2, "sign": 2, "plain": 1, "brick": 1}[choice]
        for _ in range(n_items):
            ph = int(rng.uniform(0.25, 0.45) * h)
            pw = int(min(w - 4, rng.uniform(0.3, 0.8) * w))
            if pw < 8 or ph < 8:
                continue
            y0 = int(rng.uniform(0.1, 0.9) * (h - ph))
            x0 = int(rng.uniform(0, 1) * (w - pw))
            poster = np.empty((ph, pw, 3), np.uint8)
            poster[:] = rng.uniform(0, 255, 3).astype(np.uint8)
            for _ in range(int(rng.integers(3, 9))):  # shapes with hard edges: corners for features
                c = tuple(float(v) for v in rng.uniform(0, 255, 3))
                cx, cy = int(rng.integers(0, pw)), int(rng.integers(0, ph))
                r = int(rng.integers(max(2, ph // 12), max(3, ph // 3)))
                if rng.random() < 0.5:
                    cv2.circle(poster, (cx, cy), r, c, -1, lineType=cv2.LINE_AA)
                else:
                    cv2.rectangle(poster, (cx - r, cy - r // 2), (cx + r, cy + r), c, -1)
            word = _WORDS[int(rng.integers(len(_WORDS)))] + f" {int(rng.integers(10, 999))}"
            scale = max(0.3, ph / 70.0)
            cv2.putText(poster, word, (2, int(ph * 0.85)), cv2.FONT_HERSHEY_SIMPLEX, scale,
                        tuple(float(v) for v in rng.uniform(0, 255, 3)), max(1, int(scale * 2)), cv2.LINE_AA)
            cv2.rectangle(poster, (0, 0), (pw - 1, ph - 1), (20, 20, 20), max(1, int(d * 0.01)))
            img[y0:y0 + ph, x0:x0 + pw] = poster.astype(np.float32)
    if choice == "door":
        dw, dh = int(min(w - 2, 0.9 * d)), int(min(h - 1, (2.05 if kind == "indoor" else 2.6) * d))
        x0 = int(rng.integers(0, max(1, w - dw)))
        col = rng.uniform(30, 160, 3)
        img[h - dh:, x0:x0 + dw] = col + _noise(rng, dh, dw, 3.0)[..., :1]
        cv2.rectangle(img, (x0, h - dh), (x0 + dw - 1, h - 1), (25, 25, 25), max(1, int(d * 0.02)))
        cv2.circle(img, (x0 + int(dw * 0.85), h - int(dh * 0.5)), max(2, int(d * 0.03)), (220, 210, 90), -1)
        label = f"{_WORDS[int(rng.integers(len(_WORDS)))][:4]} {int(rng.integers(100, 999))}"
        img = np.clip(img, 0, 255).astype(np.uint8)
        cv2.putText(img, label, (x0 + 2, h - dh - 4), cv2.FONT_HERSHEY_SIMPLEX, max(0.3, d / 240.0),
                    (15, 15, 15), 1, cv2.LINE_AA)
        img = img.astype(np.float32)
    if choice == "window":
        rows = max(1, int(h / (1.6 * d if kind == "indoor" else 3.2 * d)))
        cols = max(1, int(w / (1.4 * d if kind == "indoor" else 2.8 * d)))
        glass = rng.uniform(40, 120, 3)
        for r in range(rows):
            for c in range(cols):
                cw, ch = int(w / cols), int(h / rows)
                x0, y0 = c * cw + cw // 5, r * ch + ch // 5
                cv2.rectangle(img, (x0, y0), (x0 + 3 * cw // 5, y0 + 3 * ch // 5),
                              tuple(float(v) for v in glass * rng.uniform(0.7, 1.3)), -1)
                cv2.rectangle(img, (x0, y0), (x0 + 3 * cw // 5, y0 + 3 * ch // 5), (230, 230, 230),
                              max(1, int(d * 0.015)))
    # skirting / plinth and a little dirt gradient give every wall a bottom edge
    sk = max(2, int((0.08 if kind == "indoor" else 0.5) * d))
    img[h - sk:] = img[h - sk:] * 0.55
    grad = np.linspace(1.05, 0.9, h, dtype=np.float32)[:, None, None]
    img = img * grad + _noise(rng, h, w, 3.0)
    return np.clip(img, 0, 255).astype(np.uint8)


def _pyramid(atlas: NDArray[np.uint8], levels: int = 6) -> list[NDArray[np.float32]]:
    pyr = [atlas.astype(np.float32)]
    for _ in range(levels - 1):
        if min(pyr[-1].shape[:2]) < 4:
            break
        pyr.append(cv2.pyrDown(pyr[-1]))
    return pyr


def build_world(params: dict, seed: int) -> World:
    """Build the world of ``params`` (:data:`INDOOR` / :data:`OUTDOOR`) deterministically from ``seed``."""
    rng = np.random.default_rng([seed, GENERATOR_VERSION, 7])
    kind, d, wall_h = params["kind"], float(params["density"]), float(params["wall_height"])
    raw: list[tuple[NDArray, NDArray, float]] = []
    for poly in params["walls"]:
        raw += [(a, b, wall_h) for a, b in _polyline_segments(poly)]
    for (px, py, r) in params.get("pillars", []):
        c = [(px - r, py - r), (px + r, py - r), (px + r, py + r), (px - r, py + r), (px - r, py - r)]
        raw += [(a, b, wall_h) for a, b in _polyline_segments(c)]
    tex_h = int(round(wall_h * d))
    panel_len = (1.0, 2.6) if kind == "indoor" else (6.0, 14.0)

    # aliasing stretches (x0, x1) along walls parallel to x: both stretches get the same panel ids
    alias_ids: list[list[int]] = []
    for (x0a, x1a), _ in params.get("aliasing", []):
        n_alias = max(1, int(round((x1a - x0a) / panel_len[0])))
        alias_ids.append([])
        for _k in range(n_alias):
            alias_ids[-1].append(-1)  # placeholder, filled per wall below
    panel_specs: list[tuple[int, float]] = []  # panel id → (seed, width in metres)

    def new_panel(width: float) -> int:
        panel_specs.append((int(rng.integers(2**31)), width))
        return len(panel_specs) - 1

    segments: list[Segment] = []
    aliasing = []
    alias_segments: list[list[int]] = [[] for _ in alias_ids]
    alias_ids_by_wall: dict[tuple, list[int]] = {}
    for a, b, h in raw:
        seg = Segment(a, b, h)
        L = seg.length
        fixed: list[tuple[float, float, int]] = []
        if abs(a[1] - b[1]) < 1e-9:  # parallel to x: aliasing stretches may lie on it
            direction = float(np.sign(b[0] - a[0]))
            lo, hi = sorted([a[0], b[0]])
            for k, stretches in enumerate(params.get("aliasing", [])):
                for (x0, x1) in stretches:
                    if not (lo <= x0 and hi >= x1):
                        continue
                    key = (k, round(float(a[1]), 3), direction)
                    if key not in alias_ids_by_wall:
                        n_alias = len(alias_ids[k])
                        alias_ids_by_wall[key] = [new_panel((x1 - x0) / n_alias) for _ in range(n_alias)]
                    ids = alias_ids_by_wall[key]
                    s0, s1 = sorted([(x0 - a[0]) * direction, (x1 - a[0]) * direction])
                    w = (s1 - s0) / len(ids)
                    fixed += [(s0 + i * w, s0 + (i + 1) * w, pid) for i, pid in enumerate(ids)]
                    if len(segments) not in alias_segments[k]:
                        alias_segments[k].append(len(segments))
        fixed.sort()
        cursor = 0.0
        for (fs, fe, pid) in fixed + [(L, L, -1)]:
            while cursor < fs - 1e-9:  # random panels up to the next fixed one
                e = min(fs, cursor + rng.uniform(*panel_len))
                if fs - e < panel_len[0] * 0.5:
                    e = fs
                seg.panels.append((cursor, e, new_panel(e - cursor)))
                cursor = e
            if pid >= 0:
                seg.panels.append((fs, fe, pid))
                cursor = fe
        segments.append(seg)
    y_path = float(params["path"][0][1])
    for k, ((x0a, x1a), (x0b, x1b)) in enumerate(params.get("aliasing", [])):
        aliasing.append({"a": [(x0a + x1a) / 2, y_path], "b": [(x0b + x1b) / 2, y_path],
                         "extent_m": x1a - x0a, "segments": alias_segments[k]})

    # atlas: every segment's panels laid out left to right, 8 texels of padding between segments
    repaint = rng.random(len(panel_specs)) < 0.85
    variants = {"base": {}, "blinds": {}}
    for pid, (pseed, width) in enumerate(panel_specs):
        prng = np.random.default_rng(pseed)
        wpx = max(2, int(round(width * d)))
        variants["base"][pid] = _panel(prng, tex_h, wpx, kind, d)
        variants["blinds"][pid] = (_panel(np.random.default_rng(pseed + 1), tex_h, wpx, kind, d)
                                   if repaint[pid] else variants["base"][pid])
    atlases = {}
    bounds: list[tuple[int, int]] = []
    for var, panels in variants.items():
        cols = []
        u = 0
        bounds = []
        for seg in segments:
            seg.u0 = u
            for (s, e, pid) in seg.panels:
                tex = panels[pid]
                want = int(round(e * d)) - int(round(s * d))
                tex = cv2.resize(tex, (max(want, 1), tex_h), interpolation=cv2.INTER_AREA) if tex.shape[1] != want \
                    else tex
                cols.append(tex)
                bounds.append((u, u + tex.shape[1]))
                u += tex.shape[1]
            pad = np.full((tex_h, 8, 3), 90, np.uint8)
            cols.append(pad)
            u += 8
        atlases[var] = np.concatenate(cols, axis=1)
    pyramids = {k: _pyramid(v) for k, v in atlases.items()}

    path = np.array(params["path"], dtype=np.float64)
    L = np.sum(np.linalg.norm(np.diff(path, axis=0), axis=1))
    lamps = np.array([p for p in _resample(path, params["lamp_spacing"])]) if L > 0 else np.zeros((0, 2))
    sun = []
    for _ in range(int(L / (4.0 if kind == "indoor" else 30.0))):
        c = _resample(path, 0.5)[int(rng.integers(len(_resample(path, 0.5))))]
        sun.append([c[0] + rng.normal(0, 1.0), c[1] + rng.normal(0, 0.5), rng.uniform(0.6, 1.5) *
                    (1 if kind == "indoor" else 8), rng.uniform(0, np.pi)])
    floor_colors = rng.uniform(90, 170, size=(8, 3)) if kind == "indoor" else \
        np.array([[95, 95, 100], [105, 104, 108], [88, 90, 92], [112, 110, 105]] * 2, float)
    return World(kind, segments, d, atlases, pyramids, float(params["floor_tile"]), float(params["floor_period"]),
                 floor_colors,
                 bool(params["ceiling"]), float(params["cam_height"]), [path], aliasing, lamps,
                 np.array(sun).reshape(-1, 4), np.array(bounds, np.int64).reshape(-1, 2))


def _resample(path: NDArray[np.float64], step: float) -> NDArray[np.float64]:
    """Points every ``step`` metres along a polyline."""
    seg = np.diff(path, axis=0)
    lens = np.linalg.norm(seg, axis=1)
    cum = np.concatenate([[0], np.cumsum(lens)])
    s = np.arange(0, cum[-1] + 1e-9, step)
    i = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg) - 1)
    t = (s - cum[i]) / np.maximum(lens[i], 1e-12)
    return path[i] + seg[i] * t[:, None]
