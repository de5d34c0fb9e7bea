"""Official FF3D adapters: every pose conversion against analytic poses (SE(3) inverse, w2c → c2w, quaternion
order, pose-encoding decode, re-anchoring, planar projection with a yaw-sign check that catches a mirrored
chart), output validation, and Depth Anything 3 end to end on a randomly initialised small model built from
its packaged configuration (contract checks only: random weights give meaningless poses)."""

import importlib.util
import sys

import numpy as np
import pytest

from topobench.geometry import se2
from topobench.harness.errors import UserError
from topobench.harness.specs import FF3DFailure
from topobench.localization.metric import align_query, planar_poses
from topobench.plugins.ff3d import convert as C

HAS_DA3 = importlib.util.find_spec("depth_anything_3") is not None


def _rot(axis, angle):
    c, s = np.cos(angle), np.sin(angle)
    return {"x": np.array([[1, 0, 0], [0, c, -s], [0, s, c]]), "y": np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]),
            "z": np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])}[axis]


def _random_rigid(rng, n):
    T = np.tile(np.eye(4), (n, 1, 1))
    for i in range(n):
        T[i, :3, :3] = _rot("z", rng.uniform(-3, 3)) @ _rot("y", rng.uniform(-3, 3)) @ _rot("x", rng.uniform(-3, 3))
        T[i, :3, 3] = rng.normal(size=3)
    return T


def camera_c2w(pose_se2, height=1.2):
    """A forward-looking ground-robot camera (OpenCV axes: x right, y down, z forward) at SE(2) pose
    (x, y, θ) in a world with z up: camera z = robot forward, camera x = −(robot left), camera y = −up."""
    x, y, th = pose_se2
    fwd, left, up = np.array([np.cos(th), np.sin(th), 0]), np.array([-np.sin(th), np.cos(th), 0]), np.array([0, 0, 1.0])
    T = np.eye(4)
    T[:3, :3] = np.stack([-left, -up, fwd], axis=1)
    T[:3, 3] = [x, y, height]
    return T


def test_se3_inverse_and_w2c_to_c2w_are_closed_form():
    T = _random_rigid(np.random.default_rng(0), 6)
    np.testing.assert_allclose(C.se3_inverse(T), np.linalg.inv(T), atol=1e-12)
    np.testing.assert_allclose(C.se3_inverse(T[:, :3, :]), np.linalg.inv(T), atol=1e-12)   # 3 × 4 input
    c2w = C.w2c_to_c2w(T)
    np.testing.assert_allclose(c2w[:, :3, 3], -np.einsum("nji,nj->ni", T[:, :3, :3], T[:, :3, 3]), atol=1e-12)
    with pytest.raises(FF3DFailure):
        C.homogeneous(np.zeros((3, 3, 3)))


def test_reanchor_makes_the_query_the_origin_and_keeps_relative_poses():
    rng = np.random.default_rng(1)
    T = _random_rigid(rng, 5)
    A = C.reanchor(T)
    np.testing.assert_allclose(A[0], np.eye(4), atol=1e-12)
    for i in range(5):
        for j in range(5):
            np.testing.assert_allclose(np.linalg.inv(A[i]) @ A[j], np.linalg.inv(T[i]) @ T[j], atol=1e-10)
    G = _random_rigid(rng, 1)[0]   # a different world frame (what a model's own reference view gives)
    np.testing.assert_allclose(C.reanchor(G @ T), A, atol=1e-10)
    np.testing.assert_allclose(C.reanchor(T, ref=2)[2], np.eye(4), atol=1e-12)


def test_quaternions_are_xyzw_scalar_last():
    th = 0.7
    q = np.array([0.0, 0.0, np.sin(th / 2), np.cos(th / 2)])   # rotation about z by θ, scalar last
    np.testing.assert_allclose(C.quat_xyzw_to_matrix(q)[0], _rot("z", th), atol=1e-12)
    q_wxyz_misread = np.array([np.cos(th / 2), 0.0, 0.0, np.sin(th / 2)])   # the same rotation written wxyz
    assert not np.allclose(C.quat_xyzw_to_matrix(q_wxyz_misread)[0], _rot("z", th), atol=1e-3)
    R = C.quat_xyzw_to_matrix(np.random.default_rng(2).normal(size=(20, 4)) * 3)   # unnormalised input
    np.testing.assert_allclose(np.einsum("nij,nkj->nik", R, R), np.tile(np.eye(3), (20, 1, 1)), atol=1e-12)
    assert np.allclose(np.linalg.det(R), 1.0)


def test_pose_encoding_decode():
    H, W = 378, 504
    fx, fy = 400.0, 380.0
    enc = np.array([[0.1, -0.2, 0.3, 0.0, np.sin(0.25), 0.0, np.cos(0.25),
                     2 * np.arctan(H / 2 / fy), 2 * np.arctan(W / 2 / fx)]])
    Rt, K = C.decode_pose_encoding(enc, (H, W))
    np.testing.assert_allclose(Rt[0, :, :3], _rot("y", 0.5), atol=1e-12)
    np.testing.assert_allclose(Rt[0, :, 3], [0.1, -0.2, 0.3])
    np.testing.assert_allclose(K[0], [[fx, 0, W / 2], [0, fy, H / 2], [0, 0, 1]], atol=1e-9)


def test_planar_projection_recovers_the_query_and_its_yaw_sign():
    # the robot turns left (θ grows, counter-clockwise from above) along an arc
    truth = np.array([[2.0, 1.0, 0.3], [2.5, 1.2, 0.45], [3.0, 1.6, 0.6], [1.5, 0.7, 0.1], [2.8, 2.0, 0.9]])
    c2w_world = np.stack([camera_c2w(p) for p in truth])
    # what a w2c model (DA3, VGGT) would return, in an arbitrary world frame and scale 0.37
    G = _random_rigid(np.random.default_rng(3), 1)[0]
    c2w_model = G @ c2w_world
    c2w_model[:, :3, 3] *= 0.37
    w2c = C.se3_inverse(c2w_model)
    T = C.validate_c2w(C.reanchor(C.w2c_to_c2w(w2c)))
    planar = planar_poses(T)
    # yaw in the query's frame = heading difference, left turns positive
    np.testing.assert_allclose(planar[:, 2], se2.wrap(truth[:, 2] - truth[0, 2]), atol=1e-9)
    assert planar[2, 2] > 0   # a left turn reads as positive yaw (a mirrored chart would flip it)
    al = align_query(planar, truth[1:])
    np.testing.assert_allclose(al.pose, truth[0], atol=1e-6)
    # the mirrored chart p = (z, x), yaw = atan2(f_x, f_z) is not a Sim(2) away: the fit cannot recover the query
    mirrored = planar * np.array([1.0, -1.0, -1.0])
    bad = align_query(mirrored, truth[1:])
    assert np.hypot(*(bad.pose[:2] - truth[0, :2])) > 0.05 or abs(se2.wrap(bad.pose[2] - truth[0, 2])) > 0.05


def test_validation_refuses_invalid_poses():
    T = np.tile(np.eye(4), (5, 1, 1))
    T[:, :3, 3] = np.arange(15).reshape(5, 3)
    T[2, 0, 0] = np.nan                                # non-finite
    T[3, :3, :3] = np.diag([1.0, 1.0, -1.0])           # a reflection, det −1
    T[4, :3, :3] *= 1.5                                # not orthonormal
    with pytest.raises(FF3DFailure, match="only 2 of 5"):
        C.validate_c2w(T)
    out = C.validate_c2w(T, min_views=2)
    assert np.isfinite(out[:2]).all() and np.isnan(out[2:]).all()
    ident = np.tile(np.eye(4), (4, 1, 1))
    ident[1:, 0, 3] = [1.0, 2.0, 0.0]                  # view 3 is exactly the identity: Fast3R's failed PnP
    ident[3] = np.eye(4)
    assert np.isnan(C.validate_c2w(ident, identity_is_failure=True)[3]).all()
    assert np.isfinite(C.validate_c2w(ident)[3]).all()
    q = T.copy()
    q[0, 0, 0] = np.inf
    with pytest.raises(FF3DFailure, match="query"):
        C.validate_c2w(q)


# ------------------------------------------------------------------------------------------------ DA3
def test_da3_without_its_package_is_a_clear_error(monkeypatch):
    from topobench.plugins.ff3d import da3

    monkeypatch.setitem(sys.modules, "depth_anything_3.cfg", None)
    with pytest.raises(UserError, match="pip install --no-deps depth-anything-3"):
        da3.DA3("da3-small", random_init=True)


def test_da3_input_size_rounds_to_multiples_of_14():
    from topobench.plugins.ff3d.da3 import da3_input_size

    assert da3_input_size(320, 240) == (504, 378) and da3_input_size(640, 480, 196) == (196, 154)  # 147 → tie → up
    assert da3_input_size(1920, 1080) == (504, 280)


@pytest.mark.skipif(not HAS_DA3, reason="depth-anything-3 is not installed (pip install --no-deps "
                    "depth-anything-3==0.1.1 && pip install 'topobench[da3]')")
def test_da3_small_end_to_end_on_random_weights(tmp_path, monkeypatch):
    import torch
    from safetensors.torch import save_file, save_model

    from topobench.plugins.ff3d.da3 import DA3, build_da3_network
    from topobench.testing import rendered_view_set

    monkeypatch.setenv("TOPOBENCH_WEIGHTS", str(tmp_path / "none"))
    with pytest.raises(UserError, match="da3-small needs its weights model.safetensors.*ff3d.weights"):
        DA3("da3-small")
    torch.manual_seed(0)
    net = build_da3_network("da3-small")
    assert sum(p.numel() for p in net.parameters()) == pytest.approx(34.30e6, abs=0.01e6)   # HF card: 34.3 M
    # the Hugging Face file holds the hub wrapper's state dict (keys under "model."), written by save_model,
    # which stores tied tensors (DA3's shared auxiliary head convolutions) under one name only
    wrapper = torch.nn.Module()
    wrapper.model = net
    save_model(wrapper, str(tmp_path / "model.safetensors"))
    model = DA3("da3-small", weights=str(tmp_path), device="cpu", process_res=196)
    images = rendered_view_set(3)[0]
    out = model.infer(images)
    T = out.poses
    assert T.shape == (3, 4, 4) and T.dtype == np.float64
    np.testing.assert_allclose(T[0], np.eye(4), atol=1e-5)   # re-anchored on the query
    for t in T[np.isfinite(T[:, 0, 0])]:
        np.testing.assert_allclose(t[:3, :3] @ t[:3, :3].T, np.eye(3), atol=1e-4)
    assert out.confidence.shape == (3,) and 0 <= out.confidence.min() and out.confidence.max() == pytest.approx(1.0)
    assert model.preprocess(images).shape == (1, 3, 3, 154, 196)
    assert len(model.fingerprint["weights_sha256"]) == 64 and model.dtype == "float32"
    # strict: a file with a missing tensor is refused, naming it
    state = {f"model.{k}": v.contiguous().clone() for k, v in net.state_dict().items()}
    state.pop(next(iter(state)))
    bad = tmp_path / "bad"
    bad.mkdir()
    save_file(state, str(bad / "model.safetensors"))
    with pytest.raises(UserError, match="missing"):
        DA3("da3-small", weights=str(bad), device="cpu").infer(images)
    with pytest.raises(FF3DFailure, match="at least 3"):
        model.infer(images[:2])


@pytest.mark.skipif(not HAS_DA3, reason="depth-anything-3 is not installed")
def test_da3_conformance_with_real_weights_when_present():
    from topobench.plugins.ff3d.da3 import weight_spec
    from topobench.plugins.weights import find_weights
    from topobench.testing import check_ff3d, rendered_view_set

    if find_weights(weight_spec("da3-small")) is None:
        pytest.skip("no DA3-SMALL weights here (model.safetensors from huggingface.co/depth-anything/DA3-SMALL)")
    from topobench.plugins.ff3d.da3 import DA3

    images, poses, K = rendered_view_set(8)
    check_ff3d(DA3("da3-small"), images, poses, np.repeat(K[None], len(images), 0))


def test_bench_perf_ff3d_reports_latency_with_device_and_dtype(tmp_path):
    import json

    from tests.conftest import run_bench

    proc = run_bench("perf", "ff3d", "--ff3d", "opencv-sfm", "--views", "4", "--repeat", "2", "--json",
                     tmp_path / "lat.json")
    assert proc.returncode == 0, proc.stderr
    (row,) = json.loads((tmp_path / "lat.json").read_text())
    assert row["model"] == "opencv-sfm" and row["views"] == 4 and row["repeat"] == 2
    assert row["device"] == "cpu" and row["dtype"] == "float32" and row["weights"] == "loaded"
    assert 0 < row["min_ms"] <= row["median_ms"] <= row["max_ms"]
    assert "median [ms]" in proc.stdout
    bad = run_bench("perf", "ff3d", "--set", "filter.alpha=0.5")   # not an FF3D key
    assert bad.returncode == 2 and "ff3d.KEY=VALUE" in bad.stderr
