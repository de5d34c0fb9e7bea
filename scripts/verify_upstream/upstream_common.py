"""What the upstream checks share (ff3d_families.py, dust3r_nonfinite.py): the rendered views and their PNG files,
the SE(3) helpers and pose comparison, and our adapter built with random initialisation on CPU. Its own module
so that dust3r_nonfinite.py, which ff3d_families.py calls for DUSt3R, does not import ff3d_families.py back.

Nothing here is upstream code.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
CONFIGS = HERE / "configs"


def views(n: int = 3, w: int = 320, h: int = 240, seed: int = 0) -> list[np.ndarray]:
    """``n`` 4:3 renderings of one textured plane seen from a camera that slides and yaws (a homography per
    view): enough structure for PnP and pairwise matching, no dataset needed."""
    import cv2

    rng = np.random.default_rng(seed)
    tex = (rng.random((60, 80, 3)) * 255).astype(np.uint8)
    tex = cv2.resize(tex, (800, 600), interpolation=cv2.INTER_NEAREST)
    tex = cv2.GaussianBlur(tex, (0, 0), 2.0)
    for _ in range(40):
        c = tuple(int(v) for v in rng.integers(0, 255, 3))
        cv2.circle(tex, tuple(int(v) for v in rng.integers(0, [800, 600])), int(rng.integers(8, 40)), c, -1)
    K = np.array([[250.0, 0, w / 2], [0, 250.0, h / 2], [0, 0, 1]])
    out = []
    for i in range(n):
        yaw, tx = np.deg2rad(4.0 * i), 0.15 * i
        R = np.array([[np.cos(yaw), 0, np.sin(yaw)], [0, 1, 0], [-np.sin(yaw), 0, np.cos(yaw)]])
        t = np.array([-tx, 0.0, 0.0])
        # plane z = 2 in the first camera, texture coordinates (u, v) ↦ X = ((u − 400)/200, (v − 300)/200, 2)
        A = np.array([[1 / 200, 0, -2.0], [0, 1 / 200, -1.5], [0, 0, 2.0]])   # (u, v, 1) ↦ X
        Hm = K @ (R @ A + np.outer(t, [0, 0, 1]))
        out.append(cv2.warpPerspective(tex, Hm, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT))
    return [cv2.cvtColor(im, cv2.COLOR_BGR2RGB) for im in out]


def write_pngs(images: list[np.ndarray], d: Path) -> list[str]:
    from PIL import Image

    paths = []
    for i, im in enumerate(images):
        p = d / f"{i:04d}.png"
        Image.fromarray(im).save(p)
        paths.append(str(p))
    return paths


def se3_inv(T: np.ndarray) -> np.ndarray:
    T = np.asarray(T, np.float64)
    out = np.tile(np.eye(4), (len(T), 1, 1))
    R = T[:, :3, :3]
    out[:, :3, :3] = np.transpose(R, (0, 2, 1))
    out[:, :3, 3] = -np.einsum("nji,nj->ni", R, T[:, :3, 3])
    return out


def pose_gap(A: np.ndarray, B: np.ndarray) -> dict[str, float]:
    """Largest rotation angle [deg] and translation difference (relative to the largest translation) between
    two sets of c2w poses, and the same against the *inverted* convention (a w2c/c2w mix-up shows there)."""
    def gaps(X, Y):
        # ‖R₁ − R₂‖_F = 2√2 sin(θ/2): exact at small angles, where arccos((tr − 1)/2) of float32 rotations
        # floors at ~0.03°
        fro = np.linalg.norm(X[:, :3, :3] - Y[:, :3, :3], axis=(1, 2))
        ang = np.degrees(2 * np.arcsin(np.clip(fro / (2 * np.sqrt(2)), 0, 1)))
        scale = max(np.abs(Y[:, :3, 3]).max(), 1e-9)
        return float(ang.max()), float(np.abs(X[:, :3, 3] - Y[:, :3, 3]).max() / scale)

    a, t = gaps(A, B)
    ai, ti = gaps(A, anchor(se3_inv(B)))
    return {"rot_deg": a, "trans_rel": t, "rot_deg_if_inverted": ai, "trans_rel_if_inverted": ti}


def anchor(c2w: np.ndarray) -> np.ndarray:
    return np.einsum("ij,njk->nik", se3_inv(c2w[:1])[0], c2w)


def make(preset: str, **conf):
    from topobench.plugins.ff3d.catalog import create

    return create(preset, device="cpu", random_init=True, min_views=2, **conf)
