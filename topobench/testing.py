"""Reusable conformance checks for plugin authors (``from topobench.testing import check_descriptor``).

Each check raises ``AssertionError`` with a message saying what is wrong. They run on any registered
descriptor or FF3D model, third-party ones included; the test suite applies them to every built-in.
"""

from __future__ import annotations

import numpy as np

from topobench.harness.specs import Descriptor, FF3DFailure, FF3DModel, FF3DOutput

__all__ = ["check_descriptor", "check_ff3d", "rendered_view_set"]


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
