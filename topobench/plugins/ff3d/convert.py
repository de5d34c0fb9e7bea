"""Pose conversions shared by the FF3D adapters (``reference/ff3d.md`` §1, §9).

Every adapter turns its model's native output into camera-to-world 4 × 4 poses with OpenCV axes (x right,
y down, z forward), re-anchored on image 0 (the query), and refuses invalid output with :class:`FF3DFailure`
(non-finite values, non-rigid rotations, the identity a model returns for a view it could not place).
Native conventions: DA3, VGGT and ZipMap return world-to-camera; π³/π³-X, MapAnything, DUSt3R and Fast3R
camera-to-world. Scale is never fixed here: the harness's Sim(2) fit absorbs it (eq:ff3d, sec:description:metric).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from topobench.harness.specs import FF3DFailure

__all__ = ["to_query_frame", "homogeneous", "se3_inverse", "w2c_to_c2w", "reanchor", "quat_xyzw_to_matrix",
           "decode_pose_encoding",
           "validate_c2w", "NATIVE_CONVENTION"]

#: what each family's native pose output is (``reference/ff3d.md`` §9)
NATIVE_CONVENTION = {"da3": "w2c", "vggt": "w2c", "zipmap": "w2c", "pi3": "c2w", "pi3x": "c2w",
                     "mapanything": "c2w", "dust3r": "c2w", "fast3r": "c2w"}


def homogeneous(P: NDArray) -> NDArray[np.float64]:
    """(N, 3, 4) or (N, 4, 4) → (N, 4, 4) float64 with the bottom row [0, 0, 0, 1]."""
    P = np.asarray(P, np.float64)
    if P.ndim != 3 or P.shape[1:] not in ((3, 4), (4, 4)):
        raise FF3DFailure(f"expected (N, 3, 4) or (N, 4, 4) poses, got {P.shape}")
    out = np.zeros((len(P), 4, 4))
    out[:, :3, :] = P[:, :3, :]
    out[:, 3, 3] = 1.0
    return out


def se3_inverse(T: NDArray) -> NDArray[np.float64]:
    """Closed-form inverse of rigid transforms: [R | t]⁻¹ = [Rᵀ | −Rᵀ t] (N, 4, 4)."""
    T = homogeneous(T)
    R, t = T[:, :3, :3], T[:, :3, 3]
    out = np.zeros_like(T)
    out[:, :3, :3] = np.transpose(R, (0, 2, 1))
    out[:, :3, 3] = -np.einsum("nji,nj->ni", R, t)
    out[:, 3, 3] = 1.0
    return out


def w2c_to_c2w(w2c: NDArray) -> NDArray[np.float64]:
    """World-to-camera extrinsics (DA3, VGGT, ZipMap, COLMAP) → camera-to-world."""
    return se3_inverse(w2c)


def reanchor(c2w: NDArray, ref: int = 0) -> NDArray[np.float64]:
    """Express every pose in the frame of view ``ref``: ``T_i = inv(c2w_ref) · c2w_i`` (view ``ref`` becomes the
    identity). Needed because several models pick their own reference view or have none."""
    T = homogeneous(c2w)
    return np.einsum("ij,njk->nik", se3_inverse(T[ref:ref + 1])[0], T)


def quat_xyzw_to_matrix(q: NDArray) -> NDArray[np.float64]:
    """Unit quaternions in (x, y, z, w) order — the scalar **last**, as VGGT's and DA3's pose encodings and
    scipy — to rotation matrices (N, 3, 3). Normalised first."""
    q = np.asarray(q, np.float64).reshape(-1, 4)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    x, y, z, w = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1)], axis=1)


def decode_pose_encoding(enc: NDArray, image_hw: tuple[int, int]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The 9-d "absT_quaR_FoV" camera encoding of VGGT and DA3's camera decoder — translation (3), quaternion
    xyzw (4), vertical and horizontal field of view (2, radians) — to ``[R | t]`` (N, 3, 4) and pinhole
    intrinsics (N, 3, 3) with the principal point at the image centre: ``f_y = (H/2) / tan(fov_h/2)``,
    ``f_x = (W/2) / tan(fov_w/2)``. Which frame ``[R | t]`` maps is the model's convention (VGGT: w2c; DA3's
    decoder: c2w, inverted by DA3 itself)."""
    enc = np.asarray(enc, np.float64).reshape(-1, 9)
    H, W = image_hw
    Rt = np.concatenate([quat_xyzw_to_matrix(enc[:, 3:7]), enc[:, :3, None]], axis=2)
    K = np.zeros((len(enc), 3, 3))
    K[:, 0, 0] = (W / 2.0) / np.tan(enc[:, 8] / 2.0)
    K[:, 1, 1] = (H / 2.0) / np.tan(enc[:, 7] / 2.0)
    K[:, 0, 2], K[:, 1, 2], K[:, 2, 2] = W / 2.0, H / 2.0, 1.0
    return Rt, K


def validate_c2w(c2w: NDArray, *, min_views: int = 3, identity_is_failure: bool = False, atol: float = 1e-3,
                 model: str = "ff3d") -> NDArray[np.float64]:
    """Camera-to-world poses with invalid views set to NaN; raise :class:`FF3DFailure` when the query (view 0)
    is invalid or fewer than ``min_views`` views remain. Invalid: non-finite, a rotation that is not
    orthonormal with det +1 (within ``atol``), and — with ``identity_is_failure`` — any view returned as the
    exact identity (Fast3R's marker for a failed PnP; its view 0 is PnP-estimated too, so an exact identity
    there is a failed query, not the reference frame)."""
    T = homogeneous(c2w).copy()
    R = T[:, :3, :3]
    finite = np.all(np.isfinite(T.reshape(len(T), -1)), axis=1)
    with np.errstate(invalid="ignore"):
        ortho = np.all(np.abs(np.einsum("nij,nkj->nik", R, R) - np.eye(3)) < atol, axis=(1, 2))
        proper = np.abs(np.linalg.det(np.nan_to_num(R)) - 1.0) < atol
    ok = finite & ortho & proper
    if identity_is_failure:
        ok &= ~np.all(T == np.eye(4), axis=(1, 2))
    if not ok[0]:
        raise FF3DFailure(f"{model}: the query's pose is invalid (non-finite, not a rotation"
                          + (", or the exact identity of a failed PnP)" if identity_is_failure else ")"))
    if ok.sum() < min_views:
        raise FF3DFailure(f"{model}: only {int(ok.sum())} of {len(T)} views have a valid pose (need {min_views})")
    T[~ok] = np.nan
    return T


def to_query_frame(native: NDArray, convention: str, *, min_views: int = 3, identity_is_failure: bool = False,
                   model: str = "ff3d") -> NDArray[np.float64]:
    """A model's native poses (``"w2c"`` or ``"c2w"``) → validated camera-to-world poses re-anchored on the
    query. Validation runs in the model's own frame, **before** re-anchoring: an identity marker (Fast3R) is
    only recognisable there."""
    if convention not in ("w2c", "c2w"):
        raise ValueError(f"convention must be 'w2c' or 'c2w', got {convention!r}")
    T = homogeneous(native)
    if convention == "w2c":
        ident = np.all(T == np.eye(4), axis=(1, 2))
        with np.errstate(invalid="ignore"):
            T = w2c_to_c2w(T)
        T[ident] = np.eye(4)   # keep the marker exact through the inverse
    T = validate_c2w(T, min_views=min_views, identity_is_failure=identity_is_failure, model=model)
    return reanchor(T)
