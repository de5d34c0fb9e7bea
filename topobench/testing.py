"""Reusable conformance checks for plugin authors (``from topobench.testing import check_descriptor``).

Each check raises ``AssertionError`` with a message saying what is wrong. They run on any registered
descriptor, FF3D model or dataset, third-party ones included; the test suite applies them to the built-ins.
"""

from __future__ import annotations

import numpy as np

from topobench.harness.specs import Dataset, Descriptor, FF3DFailure, FF3DModel, FF3DOutput, Frame, Sequence

__all__ = ["check_descriptor", "check_ff3d", "check_dataset", "rendered_view_set"]


def check_descriptor(desc: Descriptor, images: list[np.ndarray], *, batch_invariant: bool = True,
                     atol: float = 1e-4) -> np.ndarray:
    """Shape/dtype, unit-norm rows, determinism, batch-size invariance (unless declared otherwise)."""
    assert isinstance(desc.dim, int) and desc.dim > 0, f"{desc.name}: dim must be a positive int"
    out = desc.describe(images)
    assert isinstance(out, np.ndarray) and out.dtype == np.float32, f"{desc.name}: must return float32"
    assert out.shape == (len(images), desc.dim), f"{desc.name}: shape {out.shape} != {(len(images), desc.dim)}"
    assert np.all(np.isfinite(out)), f"{desc.name}: non-finite values"
    np.testing.assert_allclose(np.linalg.norm(out, axis=1), 1.0, atol=1e-4, err_msg=f"{desc.name}: rows not unit-norm")
    again = desc.describe(images)
    np.testing.assert_allclose(again, out, atol=atol, err_msg=f"{desc.name}: not deterministic")
    if batch_invariant and len(images) > 1:
        single = np.concatenate([desc.describe([im]) for im in images])
        np.testing.assert_allclose(single, out, atol=atol, err_msg=f"{desc.name}: depends on the batch")
    fp = desc.fingerprint
    assert isinstance(fp, dict) and fp, f"{desc.name}: fingerprint must be a non-empty dict"
    import json

    json.dumps(fp)
    return out


def rendered_view_set(n: int = 6, seed: int = 0):
    """Images of the synthetic indoor world from ``n`` nearby poses, with their SE(2) poses and intrinsics."""
    from topobench.datasets.synthetic.renderer import Camera, render
    from topobench.datasets.synthetic.world import INDOOR, build_world

    world = build_world(INDOOR, seed)
    rng = np.random.default_rng(seed)
    base = np.array([9.0, 1.3, 0.0])
    poses = [base] + [base + [rng.uniform(-1.5, 1.5), rng.uniform(-0.4, 0.4), rng.uniform(-0.2, 0.2)]
                      for _ in range(n - 1)]
    poses = np.array(poses)
    return [render(world, p) for p in poses], poses, Camera().K


def check_ff3d(model: FF3DModel, images: list[np.ndarray], poses: np.ndarray, intrinsics: np.ndarray | None,
               *, max_position_error: float = 0.1, max_yaw_error_deg: float = 2.0) -> np.ndarray:
    """Valid rigid camera-to-world transforms; planar projection + Sim(2) alignment recover the query's pose
    from the other views' true poses."""
    from topobench.geometry import se2
    from topobench.localization.metric import align_query, planar_poses

    w, h = model.input_size
    assert w > 0 and h > 0, f"{model.name}: input_size must be positive"
    try:
        out = model.infer(images, intrinsics)
    except FF3DFailure as exc:
        raise AssertionError(f"{model.name} failed on an easy rendered view set: {exc}") from exc
    T = out.poses if isinstance(out, FF3DOutput) else out
    assert T.shape == (len(images), 4, 4) and T.dtype == np.float64, f"{model.name}: poses must be (N, 4, 4) float64"
    ok = np.all(np.isfinite(T.reshape(len(T), -1)), axis=1)
    assert ok[0] and ok.sum() >= 3, f"{model.name}: query or too many views not registered"
    for t in T[ok]:
        R = t[:3, :3]
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-5, err_msg=f"{model.name}: rotation not orthonormal")
        assert np.linalg.det(R) > 0.99, f"{model.name}: improper rotation"
        np.testing.assert_allclose(t[3], [0, 0, 0, 1], atol=1e-9)
    al = align_query(planar_poses(T), poses[1:])
    e_p = float(np.hypot(*(al.pose[:2] - poses[0, :2])))
    e_th = float(np.degrees(abs(se2.wrap(al.pose[2] - poses[0, 2]))))
    assert e_p <= max_position_error, f"{model.name}: aligned query position error {e_p:.3f} m"
    assert e_th <= max_yaw_error_deg, f"{model.name}: aligned query yaw error {e_th:.2f}°"
    return T


def check_dataset(ds: Dataset, *, images: str = "ends") -> None:
    """The dataset contract a run relies on: settings in range (tolerances > 0, motion noise ≥ 0, query stride ≥
    1, a JSON fingerprint); at least one map frame; per sequence frames indexed 0…n−1 with strictly increasing
    finite timestamps, finite planar poses with wrapped yaw, finite odometry increments starting at the identity,
    3×3 intrinsics with last row (0, 0, 1) when given; queries of at least 2 frames, found by :meth:`Dataset.query`;
    a second read gives the same frames; images decode to H×W×3 uint8 of one size (``images``: ``"ends"`` the
    first and last of each sequence, ``"all"`` every one, ``"none"``)."""
    import json

    name = getattr(ds, "name", type(ds).__name__)
    r, d = ds.tolerances
    assert r > 0 and d > 0, f"{name}: tolerances {ds.tolerances} must be positive (metres, degrees)"
    assert len(ds.motion_noise) == 3 and min(ds.motion_noise) >= 0, f"{name}: motion_noise must be 3 values ≥ 0"
    assert isinstance(ds.query_stride, int) and ds.query_stride >= 1, f"{name}: query_stride must be an int ≥ 1"
    fp = ds.fingerprint
    assert isinstance(fp, dict) and fp, f"{name}: fingerprint must be a non-empty dict"
    json.dumps(fp)
    maps, queries = ds.map_sequences(), ds.query_sequences()
    assert maps and sum(len(s) for s in maps) > 0, f"{name}: no map frames"
    sizes: set[tuple[int, ...]] = set()
    for role, seqs in (("map", maps), ("query", queries)):
        for seq in seqs:
            _check_sequence(name, role, seq, images, sizes)
    for q in queries:
        assert len(q) >= 2, f"{name}: query {q.name!r} has {len(q)} frame(s); a run needs at least 2"
        assert ds.query(q.name) is q or ds.query(q.name).name == q.name, f"{name}: query({q.name!r}) not found"
    assert len(sizes) <= 1, f"{name}: images of several sizes: {sorted(sizes)}"
    again = [(f.timestamp, tuple(f.pose)) for s in ds.map_sequences() for f in s.frames]
    assert again == [(f.timestamp, tuple(f.pose)) for s in maps for f in s.frames], f"{name}: a second read differs"


def _check_sequence(name: str, role: str, seq: Sequence, images: str, sizes: set) -> None:
    where = f"{name}: {role} sequence {seq.name!r}"
    assert isinstance(seq, Sequence) and seq.name, f"{where}: not a named Sequence"
    if seq.intrinsics is not None:
        K = np.asarray(seq.intrinsics)
        assert K.shape == (3, 3) and np.all(np.isfinite(K)), f"{where}: intrinsics must be a finite 3×3 matrix"
        np.testing.assert_array_equal(K[2], [0, 0, 1], err_msg=f"{where}: intrinsics' last row is not (0, 0, 1)")
        assert K[0, 0] > 0 and K[1, 1] > 0, f"{where}: focal lengths must be positive"
    t_prev = -np.inf
    for k, f in enumerate(seq.frames):
        at = f"{where}, frame {k}"
        assert isinstance(f, Frame), f"{at}: not a Frame"
        assert f.index == k, f"{at}: index {f.index} (frames are indexed 0…n−1 in order)"
        assert np.isfinite(f.timestamp) and f.timestamp > t_prev, \
            f"{at}: timestamp {f.timestamp!r} does not increase (previous {t_prev!r})"
        t_prev = f.timestamp
        pose, odo = np.asarray(f.pose), np.asarray(f.odometry)
        assert pose.shape == (3,) and np.all(np.isfinite(pose)), f"{at}: pose {pose} is not a finite (x, y, yaw)"
        assert -np.pi - 1e-9 <= pose[2] <= np.pi + 1e-9, f"{at}: yaw {pose[2]} not wrapped to [-π, π]"
        assert odo.shape == (3,) and np.all(np.isfinite(odo)), f"{at}: odometry {odo} is not a finite (dx, dy, dθ)"
        if k == 0:
            np.testing.assert_array_equal(odo, 0, err_msg=f"{at}: the first frame's odometry must be the identity")
    picks = {"ends": sorted({0, len(seq) - 1}) if len(seq) else [], "all": range(len(seq)), "none": []}[images]
    for k in picks:
        img = seq.frames[k].load_image()
        assert isinstance(img, np.ndarray) and img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3, \
            f"{where}, frame {k}: image must decode to H×W×3 uint8, got {getattr(img, 'shape', type(img))}"
        sizes.add(img.shape[:2])
