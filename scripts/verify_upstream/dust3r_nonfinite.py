"""DUSt3R on random weights returned a non-finite query pose: is it our adapter, the tiny configuration, or what
DUSt3R's global alignment does with meaningless pointmaps? Run in the scratch environment with dust3r:

    nice -n 5 python scripts/verify_upstream/dust3r_nonfinite.py [--json out.json]

(1) The tiny random network (configs/dust3r_tiny.json) through the package's own demo sequence, step by step:
    are the pairwise pointmaps finite, how many points lie behind their camera, which focals and poses the MST
    initialisation gives, and what is left after the 300 optimisation steps. The same network through our
    adapter must give the same poses, finite or not.
(2) The adapter's reading of the alignment on **valid** pointmaps: a stand-in network returns, for each pair,
    the exact pointmaps of the rendered scene (the textured plane z = 2 of upstream_common.views, seen by pinhole
    cameras at the loader's 512 × 384) and confidence 10. Our adapter and the package's demo sequence then must
    both recover the rendering's relative camera poses (rotation exactly, translation up to DUSt3R's free
    scale), re-anchored on view 0.

Nothing here is upstream code: it calls the package's public functions.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import upstream_common as V  # noqa: E402

N_VIEWS = 3


def rendering_w2c(n: int = N_VIEWS) -> np.ndarray:
    """The world-to-camera poses of upstream_common.views (world = the first camera): yaw 4°·i, x-shift 0.15·i."""
    out = np.tile(np.eye(4), (n, 1, 1))
    for i in range(n):
        yaw = np.deg2rad(4.0 * i)
        out[i, :3, :3] = [[np.cos(yaw), 0, np.sin(yaw)], [0, 1, 0], [-np.sin(yaw), 0, np.cos(yaw)]]
        out[i, :3, 3] = [-0.15 * i, 0.0, 0.0]
    return out


class PlaneOracle:
    """Stands in for AsymmetricCroCo3DStereo: ``(view1, view2) ↦ (pred1, pred2)`` with the exact pointmaps of the
    plane z = 2 (world frame) — view 1's points in its own frame, view 2's points in view 1's frame."""

    def __init__(self, w2c: np.ndarray, W: int = 512, H: int = 384, f: float = 400.0) -> None:
        import torch

        self.torch, self.w2c, self.W, self.H = torch, w2c, W, H
        u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
        self.rays = np.stack([(u - W / 2) / f, (v - H / 2) / f, np.ones_like(u)], -1)

    def points_in_own_frame(self, i: int) -> np.ndarray:
        R, t = self.w2c[i, :3, :3], self.w2c[i, :3, 3]
        n = R @ np.array([0.0, 0.0, 1.0])       # the plane's normal in camera i; n·X = 2 + n·t
        lam = (2.0 + n @ t) / (self.rays @ n)
        return self.rays * lam[..., None]

    def to_frame(self, X: np.ndarray, src: int, dst: int) -> np.ndarray:
        T = self.w2c[dst] @ V.se3_inv(self.w2c[src:src + 1])[0]
        return X @ T[:3, :3].T + T[:3, 3]

    @staticmethod
    def index(view) -> int:
        inst = view["instance"]
        return int(inst[0] if isinstance(inst, (list, tuple)) else inst)

    def __call__(self, view1, view2):
        torch = self.torch
        i, j = self.index(view1), self.index(view2)
        Xi = self.points_in_own_frame(i)
        Xj = self.to_frame(self.points_in_own_frame(j), j, i)
        conf = torch.full((1, self.H, self.W), 10.0)
        return ({"pts3d": torch.from_numpy(Xi[None]).float(), "conf": conf},
                {"pts3d_in_other_view": torch.from_numpy(Xj[None]).float(), "conf": conf.clone()})

    # what the adapter and inference may ask of a network
    def eval(self):
        return self

    def to(self, *_a, **_k):
        return self


def demo_sequence(model, imgs, stop_after_init: bool = False):
    """The package's demo: load_images 512, complete symmetrised pairs, inference, PointCloudOptimizer, MST."""
    import torch
    from dust3r.cloud_opt import GlobalAlignerMode, global_aligner
    from dust3r.image_pairs import make_pairs
    from dust3r.inference import inference
    from dust3r.utils.image import load_images

    with tempfile.TemporaryDirectory() as tmp:
        v = load_images(V.write_pngs(imgs, Path(tmp)), size=512, verbose=False)
    pairs = make_pairs(v, scene_graph="complete", prefilter=None, symmetrize=True)
    with torch.no_grad():
        o = inference(pairs, model, "cpu", batch_size=1, verbose=False)
    scene = global_aligner(o, device="cpu", mode=GlobalAlignerMode.PointCloudOptimizer, verbose=False)
    loss = scene.compute_global_alignment(init="mst", niter=0 if stop_after_init else 300, schedule="cosine",
                                          lr=0.01)
    return o, scene, loss


def random_init(imgs) -> dict[str, Any]:
    """The tiny random network's pairwise pointmaps and the MST initialisation (no optimisation step yet)."""
    import torch

    model = V.make("dust3r", config=str(V.CONFIGS / "dust3r_tiny.json")).model()
    o, scene, _ = demo_sequence(model, imgs, stop_after_init=True)
    p1, p2 = o["pred1"], o["pred2"]
    pts = torch.cat([p1["pts3d"], p2["pts3d_in_other_view"]])
    return {"pointmaps_finite": bool(torch.isfinite(pts).all()),
            "share_behind_camera": float((p1["pts3d"][..., 2] <= 0).float().mean()),
            "median_abs_point": float(pts.abs().median()),
            "conf_range": [float(p1["conf"].min()), float(p1["conf"].max())],
            "init_focals": [float(f) for f in scene.get_focals().detach().ravel()],
            "init_poses_finite": [bool(np.isfinite(P).all()) for P in scene.get_im_poses().detach().numpy()],
            "init_loss": float(scene())}


def random_full(imgs) -> dict[str, Any]:
    """The same network through the 300 steps, by the package's demo sequence and by our adapter."""
    from topobench.harness.specs import FF3DFailure

    ad = V.make("dust3r", config=str(V.CONFIGS / "dust3r_tiny.json"))
    _, scene, loss = demo_sequence(ad.model(), imgs)
    P = scene.get_im_poses().detach().numpy()
    try:
        ours: Any = ad.infer(imgs).poses
        ours_ok = bool(np.allclose(ours, V.anchor(P), atol=1e-5))
    except FF3DFailure as exc:
        ours, ours_ok = f"FF3DFailure: {exc}", not np.isfinite(P[0]).all()   # refused exactly when upstream is NaN
    return {"final_loss": float(loss) if loss is not None else None,
            "final_focals": [float(f) for f in scene.get_focals().detach().ravel()],
            "upstream_poses_finite": [bool(np.isfinite(p).all()) for p in P],
            "ours": ours if isinstance(ours, str) else "poses", "ours_consistent_with_upstream": ours_ok}


def valid_pointmaps(imgs) -> dict[str, Any]:
    w2c = rendering_w2c(len(imgs))
    truth = V.anchor(V.se3_inv(w2c))               # c2w, view 0 = I
    oracle = PlaneOracle(w2c)
    ad = V.make("dust3r", config=str(V.CONFIGS / "dust3r_tiny.json"))
    ad._model = oracle                              # the adapter's cached network
    ours = ad.infer(imgs).poses
    _, scene, loss = demo_sequence(oracle, imgs)
    up = V.anchor(scene.get_im_poses().detach().numpy().astype(np.float64))

    def up_to_scale(A, T):
        s = float(np.sum(A[:, :3, 3] * T[:, :3, 3]) / max(np.sum(A[:, :3, 3] ** 2), 1e-12))
        B = A.copy()
        B[:, :3, 3] *= s
        return V.pose_gap(B, T), s

    g_ours, s_ours = up_to_scale(ours, truth)
    g_up, _ = up_to_scale(up, truth)
    return {"final_loss": float(loss) if loss is not None else None,
            "ours_vs_truth": g_ours, "ours_scale": s_ours, "upstream_vs_truth": g_up,
            "ours_vs_upstream": V.pose_gap(ours, up),
            "truth_translations": [list(np.round(T[:3, 3], 4)) for T in truth]}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", default=None)
    ap.add_argument("--only", choices=["random_init", "valid_pointmaps", "random_full"], default=None)
    args = ap.parse_args()
    import torch

    torch.set_num_threads(2)
    imgs = V.views(N_VIEWS)
    out: dict[str, Any] = {}
    for key, fn in (("random_init", random_init), ("valid_pointmaps", valid_pointmaps), ("random_full", random_full)):
        if args.only in (None, key):
            out[key] = fn(imgs)
            print(key, json.dumps(out[key]), flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
