"""FF3D pose conversions against analytic poses (topobench.plugins.ff3d.convert): SE(3) inverse, w2c → c2w,
quaternion order, pose-encoding decode, re-anchoring, planar projection with a yaw-sign check that catches a
mirrored chart, and output validation."""

import numpy as np
import pytest

from tests.plugins.ff3d.stand_ins import camera_c2w, random_rigid, rot
from topobench.geometry import se2
from topobench.harness.specs import FF3DFailure
from topobench.localization.metric import align_query, planar_poses
from topobench.plugins.ff3d import convert as C


def test_se3_inverse_and_w2c_to_c2w_are_closed_form():
    T = random_rigid(np.random.default_rng(0), 6)
    np.testing.assert_allclose(C.se3_inverse(T), np.linalg.inv(T), atol=1e-12)
    np.testing.assert_allclose(C.se3_inverse(T[:, :3, :]), np.linalg.inv(T), atol=1e-12)   # 3 × 4 input
    c2w = C.w2c_to_c2w(T)
    np.testing.assert_allclose(c2w[:, :3, 3], -np.einsum("nji,nj->ni", T[:, :3, :3], T[:, :3, 3]), atol=1e-12)
    with pytest.raises(FF3DFailure):
        C.homogeneous(np.zeros((3, 3, 3)))


def test_reanchor_makes_the_query_the_origin_and_keeps_relative_poses():
    rng = np.random.default_rng(1)
    T = random_rigid(rng, 5)
    A = C.reanchor(T)
    np.testing.assert_allclose(A[0], np.eye(4), atol=1e-12)
    for i in range(5):
        for j in range(5):
            np.testing.assert_allclose(np.linalg.inv(A[i]) @ A[j], np.linalg.inv(T[i]) @ T[j], atol=1e-10)
    G = random_rigid(rng, 1)[0]   # a different world frame (what a model's own reference view gives)
    np.testing.assert_allclose(C.reanchor(G @ T), A, atol=1e-10)
    np.testing.assert_allclose(C.reanchor(T, ref=2)[2], np.eye(4), atol=1e-12)


def test_quaternions_are_xyzw_scalar_last():
    th = 0.7
    q = np.array([0.0, 0.0, np.sin(th / 2), np.cos(th / 2)])   # rotation about z by θ, scalar last
    np.testing.assert_allclose(C.quat_xyzw_to_matrix(q)[0], rot("z", th), atol=1e-12)
    q_wxyz_misread = np.array([np.cos(th / 2), 0.0, 0.0, np.sin(th / 2)])   # the same rotation written wxyz
    assert not np.allclose(C.quat_xyzw_to_matrix(q_wxyz_misread)[0], rot("z", th), atol=1e-3)
    R = C.quat_xyzw_to_matrix(np.random.default_rng(2).normal(size=(20, 4)) * 3)   # unnormalised input
    np.testing.assert_allclose(np.einsum("nij,nkj->nik", R, R), np.tile(np.eye(3), (20, 1, 1)), atol=1e-12)
    assert np.allclose(np.linalg.det(R), 1.0)


def test_pose_encoding_decode():
    H, W = 378, 504
    fx, fy = 400.0, 380.0
    enc = np.array([[0.1, -0.2, 0.3, 0.0, np.sin(0.25), 0.0, np.cos(0.25),
                     2 * np.arctan(H / 2 / fy), 2 * np.arctan(W / 2 / fx)]])
    Rt, K = C.decode_pose_encoding(enc, (H, W))
    np.testing.assert_allclose(Rt[0, :, :3], rot("y", 0.5), atol=1e-12)
    np.testing.assert_allclose(Rt[0, :, 3], [0.1, -0.2, 0.3])
    np.testing.assert_allclose(K[0], [[fx, 0, W / 2], [0, fy, H / 2], [0, 0, 1]], atol=1e-9)


def test_planar_projection_recovers_the_query_and_its_yaw_sign():
    # the robot turns left (θ grows, counter-clockwise from above) along an arc
    truth = np.array([[2.0, 1.0, 0.3], [2.5, 1.2, 0.45], [3.0, 1.6, 0.6], [1.5, 0.7, 0.1], [2.8, 2.0, 0.9]])
    c2w_world = np.stack([camera_c2w(p) for p in truth])
    # what a w2c model (DA3, VGGT) would return, in an arbitrary world frame and scale 0.37
    G = random_rigid(np.random.default_rng(3), 1)[0]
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
    ident[:, 0, 3] = [1e-3, 1.0, 2.0, 0.0]             # view 3 is exactly the identity: Fast3R's failed PnP
    ident[3] = np.eye(4)
    assert np.isnan(C.validate_c2w(ident, identity_is_failure=True)[3]).all()
    assert np.isfinite(C.validate_c2w(ident)[3]).all()
    # Fast3R estimates view 0 by PnP too: an exact identity there is a failed query, not the reference frame
    ident[0] = np.eye(4)
    with pytest.raises(FF3DFailure, match="query"):
        C.validate_c2w(ident, identity_is_failure=True)
    assert np.isfinite(C.validate_c2w(ident)[0]).all()
    q = T.copy()
    q[0, 0, 0] = np.inf
    with pytest.raises(FF3DFailure, match="query"):
        C.validate_c2w(q)
    # in the model's frame, before re-anchoring: the marker survives a w2c inverse, re-anchoring keeps NaN rows
    w2c = C.se3_inverse(random_rigid(np.random.default_rng(5), 4))
    w2c[2] = np.eye(4)
    out = C.to_query_frame(w2c, "w2c", identity_is_failure=True)
    assert np.isnan(out[2]).all() and np.allclose(out[0], np.eye(4))
    np.testing.assert_allclose(out[[1, 3]], C.reanchor(C.w2c_to_c2w(w2c))[[1, 3]], atol=1e-10)
