"""The embedded synthetic world: exact geometry, determinism, odometry, conditions, aliasing."""

import json
from dataclasses import replace

import numpy as np
import pytest

from topobench.datasets.synthetic.generator import PRESETS, generate, make_traversals
from topobench.datasets.synthetic.renderer import CONDITIONS, Camera, render
from topobench.datasets.synthetic.world import INDOOR, OUTDOOR, Segment, World, _pyramid, build_world
from topobench.geometry import se2

# Frozen by the world's own criteria (matchability per condition, aliasing), before any method ran on it.
# Changing the world changes these; that needs a reason other than a method's score.
PINNED = {"indoor": "4ddb97746bcde518", "outdoor": "323b72707d9c0af4"}


def _marker_world(blobs, density=96.0, wall_h=2.6):
    """A single wall at x = 5 facing the camera, grey, with Gaussian blobs at texel coordinates."""
    L = 6.0
    h, w = int(wall_h * density), int(L * density)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    tex = np.full((h, w), 60.0)
    for cx, cy in blobs:
        tex += 180 * np.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / (2 * 3.0**2))
    atlas = np.repeat(np.clip(tex, 0, 255).astype(np.uint8)[..., None], 3, axis=2)
    seg = Segment(np.array([5.0, -3.0]), np.array([5.0, 3.0]), wall_h, 0, [(0, L, 0)])
    return World("indoor", [seg], density, {"base": atlas}, {"base": _pyramid(atlas)}, 0.5, 12.0,
                 np.full((8, 3), 60.0), True, 1.0, [np.zeros((2, 2))])


def test_projection_is_exact():
    cam = Camera(320, 240, 70.0)
    K = cam.K
    d = 96.0
    blobs = [(cx, cy) for cx in (150.5, 288.0, 420.25) for cy in (60.0, 130.5, 200.0)]
    world = _marker_world(blobs, d)
    img = render(world, np.array([0.0, 0.0, 0.0]), "base", cam).astype(np.float64)[..., 0] - 60.0
    errs = []
    for cx, cy in blobs:
        s, hgt = cx / d, 2.6 - cy / d                  # metres along the wall, height
        Xw, Yw = 5.0, -3.0 + s
        Xc, Yc, Zc = -Yw, world.cam_height - hgt, Xw    # OpenCV camera: x right, y down, z forward
        u = K[0, 0] * Xc / Zc + K[0, 2]
        v = K[1, 1] * Yc / Zc + K[1, 2]
        r = 6
        u0, v0 = int(round(u)), int(round(v))
        patch = np.clip(img[v0 - r:v0 + r + 1, u0 - r:u0 + r + 1], 0, None)
        gy, gx = np.mgrid[-r:r + 1, -r:r + 1]
        cu = u0 + (patch * gx).sum() / patch.sum()
        cv = v0 + (patch * gy).sum() / patch.sum()
        errs.append(np.hypot(cu - u, cv - v))
    assert np.mean(errs) < 0.1, errs


@pytest.mark.parametrize("kind", ["indoor", "outdoor"])
def test_noise_free_odometry_reproduces_trajectory(kind):
    for t in make_traversals(PRESETS[kind]):
        pose = t.poses[0]
        for k in range(1, len(t.poses)):
            pose = se2.compose(pose, t.odometry_true[k])
        np.testing.assert_allclose(se2.wrap(pose - t.poses[-1]), 0, atol=1e-8)
        # the noisy odometry is not the truth (and not merely Gaussian noise: it drifts)
        assert np.abs(t.odometry[1:] - t.odometry_true[1:]).mean() > 1e-4


@pytest.mark.parametrize("kind", ["indoor", "outdoor"])
def test_conditions_differ_photometrically(kind):
    world = build_world(INDOOR if kind == "indoor" else OUTDOOR, 0)
    pose = np.array([*np.asarray(world.paths[0][0]) + [3.0, 0.0], 0.0])
    imgs = {c: render(world, pose, c, rng=np.random.default_rng(0)).astype(float) for c in CONDITIONS}
    for c in CONDITIONS[1:]:
        assert np.abs(imgs[c] - imgs["base"]).mean() > 8.0, c
    # and rendering is a pure function of its inputs
    np.testing.assert_array_equal(render(world, pose, "night", rng=np.random.default_rng(0)), imgs["night"])


@pytest.mark.parametrize("kind", ["indoor", "outdoor"])
def test_aliasing_pair_is_near_duplicate(kind):
    layout = INDOOR if kind == "indoor" else OUTDOOR
    world = build_world(layout, 0)
    assert world.aliasing
    for al in world.aliasing:
        a, b = np.array(al["a"]), np.array(al["b"])
        assert np.linalg.norm(a - b) >= 5.0
        # looking at the south wall from the middle of each stretch
        ia = render(world, np.array([a[0], a[1], -np.pi / 2])).astype(float)
        ib = render(world, np.array([b[0], b[1], -np.pi / 2])).astype(float)
        other = render(world, np.array([(a[0] + b[0]) / 2, a[1], -np.pi / 2])).astype(float)

        def ncc(x, y):
            x, y = x - x.mean(), y - y.mean()
            return (x * y).sum() / np.sqrt((x * x).sum() * (y * y).sum())

        assert ncc(ia, ib) > 0.95 > ncc(ia, other)


def test_generation_is_deterministic(tmp_path):
    cfg = replace(PRESETS["indoor"], route_fraction=0.12, map_traversals=1, conditions=("night",))
    d1 = generate(cfg, tmp_path / "one", workers=1)
    d2 = generate(cfg, tmp_path / "two", workers=2)
    m1, m2 = (json.loads((d / "manifest.json").read_text()) for d in (d1, d2))
    assert m1["content_sha256"] == m2["content_sha256"]
    for s in m1["sequences"]:
        for f in s["frames"]:
            assert (d1 / f["file"]).read_bytes() == (d2 / f["file"]).read_bytes()
    assert m1["aliasing"] and m1["intrinsics"][0][0] == pytest.approx(Camera().fx)
    # reused when present: no second generation
    assert generate(cfg, tmp_path / "one") == d1


def test_default_world_fingerprint_is_pinned():
    assert {k: v.fingerprint for k, v in PRESETS.items()} == PINNED


def test_aliasing_really_fools_retrieval():
    """With an offline descriptor, top-1 retrieval of some query frames inside one aliased stretch returns a
    map frame of the other stretch (≥ 5 m away), while frames elsewhere retrieve their own place. Map and
    queries look half-left along the corridor (yaw 0.5 rad); the queries are at night, 0.2 m to the side."""
    from topobench.plugins.descriptors.densevlad import DenseVLAD

    world = build_world(INDOOR, 0)
    al = world.aliasing[0]
    y, yaw = al["a"][1], 0.5
    map_x = np.arange(0.5, 21.0, 0.5)
    map_imgs = [render(world, np.array([x, y, yaw])) for x in map_x]
    d = DenseVLAD()
    d.fit(map_imgs, rng=np.random.default_rng(0))
    md = d.describe(map_imgs)

    def top1(xs):
        imgs = [render(world, np.array([x, y + 0.2, yaw + 0.05]), "night", rng=np.random.default_rng(1))
                for x in xs]
        return map_x[np.argmax(d.describe(imgs) @ md.T, axis=1)]

    half = al["extent_m"] / 2
    q_x = np.linspace(al["a"][0] - half + 0.3, al["a"][0] + half - 0.3, 8)
    top = top1(q_x)
    shift = al["b"][0] - al["a"][0]
    assert shift >= 5.0
    assert np.any(np.abs(top - (q_x + shift)) < 1.0), top   # fooled: retrieved the aliased twin
    c_x = np.linspace(8.0, 12.0, 6)                          # control, outside the aliased stretches
    assert np.mean(np.abs(top1(c_x) - c_x) < 1.0) >= 0.8
