"""Texture orientation of the synthetic renderer: printed text reads correctly from either side of a wall."""

from __future__ import annotations

import numpy as np
import pytest

from topobench.datasets.synthetic.generator import PRESETS
from topobench.datasets.synthetic.renderer import Camera, render
from topobench.datasets.synthetic.world import Segment, World, _pyramid, build_world

D, WALL_H, L = 96.0, 2.6, 6.0


def _one_panel_wall(blob_col: float | None, panels: bool) -> World:
    """A wall x = 5 from (5, −3) to (5, 3): one panel whose only mark is a blob at texel column ``blob_col``."""
    h, w = int(WALL_H * D), int(L * D)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    blob = 0.0 if blob_col is None else 180 * np.exp(-((xx - blob_col) ** 2 + (yy - 130.0) ** 2) / (2 * 3.0**2))
    tex = np.full((h, w), 60.0) + blob
    atlas = np.repeat(np.clip(tex, 0, 255).astype(np.uint8)[..., None], 3, axis=2)
    seg = Segment(np.array([5.0, -3.0]), np.array([5.0, 3.0]), WALL_H, 0, [(0, L, 0)])
    cols = np.array([[0, w]], np.int64) if panels else np.zeros((0, 2), np.int64)
    return World("indoor", [seg], D, {"base": atlas}, {"base": _pyramid(atlas)}, 0.5, 12.0, np.full((8, 3), 60.0),
                 True, 1.0, [np.zeros((2, 2))], panel_columns=cols)


def _blob_u(world: World, pose: np.ndarray, cam: Camera) -> float:
    """Image column of the mark: the intensity centroid of the render minus that of the same wall without it."""
    blank = _one_panel_wall(None, panels=False)
    g = np.clip(render(world, pose, "base", cam)[..., 0].astype(np.float64)
                - render(blank, pose, "base", cam)[..., 0], 0, None)
    return float((g.sum(axis=0) * np.arange(g.shape[1])).sum() / g.sum())


@pytest.mark.parametrize("blob_col", [150.0, 420.0])
def test_a_panel_reads_left_to_right_from_both_sides(blob_col):
    """Texel column j of a panel [0, 576) is seen, from either side, where the pinhole model puts the wall point
    of the panel's left-to-right reading: from the right of p0→p1 (at x = 10 looking −x) at s = j/d (no flip),
    from its left (at the origin looking +x) mirrored in place at s = (575 − j)/d. Either way a mark near the
    panel's left edge is in the image's left half."""
    cam = Camera(320, 240, 70.0)
    f, cx = cam.K[0, 0], cam.K[0, 2]
    world = _one_panel_wall(blob_col, panels=True)
    from_right = _blob_u(world, np.array([10.0, 0.0, np.pi]), cam)
    from_left = _blob_u(world, np.array([0.0, 0.0, 0.0]), cam)
    y_right = -3.0 + blob_col / D                 # seen from x = 10 facing −x: image right is +y
    y_left = -3.0 + (L * D - 1 - blob_col) / D    # seen from the origin facing +x: image right is −y
    assert from_right == pytest.approx(cx + f * y_right / 5.0, abs=0.15)
    assert from_left == pytest.approx(cx - f * y_left / 5.0, abs=0.15)
    assert (from_left < cx) == (from_right < cx) == (blob_col < L * D / 2)


def test_without_panel_columns_the_atlas_is_read_as_laid_out():
    """A world that declares no panels (hand-built test worlds) is rendered as before: no mirroring."""
    cam = Camera(320, 240, 70.0)
    f, cx = cam.K[0, 0], cam.K[0, 2]
    u = _blob_u(_one_panel_wall(150.0, panels=False), np.array([0.0, 0.0, 0.0]), cam)
    assert u == pytest.approx(cx - f * (-3.0 + 150.0 / D) / 5.0, abs=0.15)


def test_the_generated_world_declares_every_panel():
    """``panel_columns`` tiles each segment's atlas columns exactly, panel by panel, in atlas order."""
    world = build_world(PRESETS["indoor"].layout, PRESETS["indoor"].seed)
    cols = world.panel_columns
    assert len(cols) == sum(len(s.panels) for s in world.segments)
    assert np.all(cols[:, 1] > cols[:, 0]) and np.all(cols[1:, 0] >= cols[:-1, 1])
    k = 0
    for seg in world.segments:
        assert cols[k, 0] == seg.u0
        for _ in seg.panels[1:]:
            assert cols[k + 1, 0] == cols[k, 1]   # panels of a segment are contiguous
            k += 1
        k += 1
    assert cols[-1, 1] <= world.atlas["base"].shape[1]
