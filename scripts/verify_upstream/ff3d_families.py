"""Run each GitHub-only FF3D family through OUR adapter (topobench/plugins/ff3d/<family>.py) against its REAL
package, and compare the adapter's reading of the outputs with what the package's own demo / inference code does.

Run it in a scratch environment that has the upstream packages (see README "Verified against upstream"):

    nice -n 10 python scripts/verify_upstream/ff3d_families.py vggt pi3 ... [--json out.json]

Random initialisation (``ff3d.random_init=true``) on CPU, three small rendered 4:3 views of a textured scene.
One forward pass per family: a forward hook records the tensor the adapter fed the network and what the network
returned; the script then (a) builds the input with the package's own loader from the same images (written as
PNG files, as the demos read them) and compares the pixels, and (b) applies the package's own post-processing to
the recorded output (pose decode, world frame, the demo's first-view alignment) and compares the poses with the
adapter's. The network itself is the package's, so equal inputs give equal outputs. Families whose adapter calls
the package end to end (Fast3R, DUSt3R, MapAnything's ``infer``) are compared on the package's own post-processing
of the recorded predictions. The rendered views and the pose helpers it shares with dust3r_nonfinite.py are in
upstream_common.py.

Nothing here is upstream code: it calls the packages' public functions.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from upstream_common import CONFIGS, anchor, make, pose_gap, se3_inv, views, write_pngs


def hom(P: np.ndarray) -> np.ndarray:
    P = np.asarray(P, np.float64)
    out = np.tile(np.eye(4), (len(P), 1, 1))
    out[:, :3, :4] = P[:, :3, :4]
    return out


class Recorder:
    def __init__(self, module):
        self.calls: list[tuple[Any, Any, Any]] = []
        self.h = module.register_forward_hook(self.hook, with_kwargs=True)

    def hook(self, mod, args, kwargs, out):
        self.calls.append((args, kwargs, out))

    def close(self):
        self.h.remove()


# ----------------------------------------------------------------------------------------- small networks
# The conventions under test (input pixels, output keys, pose decode, c2w/w2c, anchoring) do not depend on the
# network's depth, and VGGT-1B's forward took 28 min on this CPU. Where the package's constructor has no size
# argument, the built network is shortened in place: its block lists are cut (the same classes, fewer
# repetitions) and the adapter's cached network is replaced by it. Dense heads that read fixed intermediate
# layers (VGGT's and ZipMap's DPT heads read blocks 4, 11, 17, 23) are switched off by the constructor's own
# flags: the camera head, the one the adapter reads, takes the last block only.
def _cut(blocks, n: int) -> None:
    """Keep the first ``n`` blocks of a ModuleList (inside a DINOv2 BlockChunk where the list is chunked)."""
    import torch

    if len(blocks) == 1 and isinstance(blocks[0], torch.nn.ModuleList):
        blocks = blocks[0]
    del blocks[n:]


def shrink_pi3(model) -> None:
    """π³ / π³-X: DINOv2 ViT-L encoder 24 → 2 blocks, alternating decoder 36 → 4 (frame/global pairs; decode
    concatenates its last two outputs), each head decoder (point, conf, camera, π³-X's metric) 5 → 1."""
    _cut(model.encoder.blocks, 2)
    del model.decoder[4:]
    for name, sub in model.named_children():
        if name.endswith("_decoder") and hasattr(sub, "blocks"):
            del sub.blocks[1:]


def shrink_vggt(model) -> None:
    """VGGT / ZipMap aggregator: DINOv2 patch embed 24 → 2 blocks, frame/global attention 24 → 5 pairs (the
    aggregator keeps block 4's output, the first of the DPT layers, which the camera head reads as the last)."""
    agg = model.aggregator
    if hasattr(agg.patch_embed, "blocks"):
        _cut(agg.patch_embed.blocks, 2)
    del agg.frame_blocks[5:]
    del agg.global_blocks[5:]
    agg.depth, agg.aa_block_num = 5, 5 // agg.aa_block_size


def small(preset: str, **conf):
    """Our adapter with a shortened random network (see above)."""
    ad = make(preset, **conf)
    model = ad.model()
    {"pi3": shrink_pi3, "pi3x": shrink_pi3, "vggt": shrink_vggt, "zipmap": shrink_vggt,
     "zipmap-ref": shrink_vggt}[preset](model)
    ad._model = model
    return ad


def pixels(a, b) -> float:
    """Largest absolute difference in grey levels (0–255) of two [0, 1] image tensors."""
    import torch

    a, b = torch.as_tensor(a).float(), torch.as_tensor(b).float()
    if a.shape != b.shape:
        return float("inf")
    return float((a - b).abs().max() * 255)


# ------------------------------------------------------------------------------------------------- families
def _vggt_compare(ad, rec, T, imgs, loader, decode, cf_inv, dt, torch):
    (x_ours,), _, pred = rec.calls[-1][0], None, rec.calls[-1][2]
    with tempfile.TemporaryDirectory() as tmp:
        x_up = loader(write_pngs(imgs, Path(tmp)))
    extri, _ = decode(pred["pose_enc"], x_up.shape[-2:])
    E = hom(extri[0].float().numpy())
    aligned = E @ cf_inv(E[0:1])[0]                      # the ZipMap demo's align_first_view (w2c, first = I)
    up_c2w = se3_inv(aligned)
    return {"input_shape_ours": list(x_ours.shape), "input_shape_upstream": list(x_up[None].shape),
            "max_pixel_diff": pixels(x_ours[0], x_up), **pose_gap(T, up_c2w), "forward_s": round(dt, 1)}


def check_vggt(preset: str, imgs) -> dict[str, Any]:
    import torch
    from vggt.utils.geometry import closed_form_inverse_se3
    from vggt.utils.load_fn import load_and_preprocess_images
    from vggt.utils.pose_enc import pose_encoding_to_extri_intri

    ad = small(preset, config=str(CONFIGS / "vggt_small.json"))
    rec = Recorder(ad.model())
    t0 = time.time()
    out = ad.infer(imgs)
    dt = time.time() - t0
    rec.close()
    return _vggt_compare(ad, rec, out.poses, imgs, load_and_preprocess_images, pose_encoding_to_extri_intri,
                         closed_form_inverse_se3, dt, torch)


def check_zipmap(preset: str, imgs) -> dict[str, Any]:
    import torch
    from zipmap.utils.load_fn import load_and_preprocess_images
    from zipmap.utils.pose_enc import pose_encoding_to_extri_intri

    try:
        from zipmap.utils.geometry import closed_form_inverse_se3
    except ImportError:
        from vggt.utils.geometry import closed_form_inverse_se3
    cfg = CONFIGS / ("zipmap_ref_small.json" if preset == "zipmap-ref" else "zipmap_small.json")
    ad = small(preset, config=str(cfg))
    aff = bool(ad.model().aggregator.affine_invariant)
    rec = Recorder(ad.model())
    t0 = time.time()
    out = ad.infer(imgs)
    dt = time.time() - t0
    rec.close()
    return {**_vggt_compare(ad, rec, out.poses, imgs, load_and_preprocess_images, pose_encoding_to_extri_intri,
                            closed_form_inverse_se3, dt, torch), "affine_invariant": aff}


def check_pi3(preset: str, imgs) -> dict[str, Any]:
    """π³ / π³-X: the package's load_images_as_tensor (PIXEL_LIMIT 255,000, PIL LANCZOS) on a folder;
    ``camera_poses`` c2w, re-anchored on view 0 (π³ has no reference view)."""
    from pi3.utils.basic import load_images_as_tensor

    ad = small(preset)
    rec = Recorder(ad.model())
    t0 = time.time()
    out = ad.infer(imgs)
    dt = time.time() - t0
    rec.close()
    (x_ours,), _, pred = rec.calls[-1]
    with tempfile.TemporaryDirectory() as tmp:
        write_pngs(imgs, Path(tmp))
        x_up = load_images_as_tensor(tmp, verbose=False)
    P = pred["camera_poses"][0].float().numpy()
    # the adapter's input_size is a fixed point of π³'s rule: an image stored at it is not resized again
    from topobench.plugins.ff3d.base import pi3_size

    fixed = pi3_size(*ad.input_size) == tuple(ad.input_size)
    return {"input_shape_ours": list(x_ours.shape), "input_shape_upstream": list(x_up[None].shape),
            "max_pixel_diff": pixels(x_ours[0], x_up), **pose_gap(out.poses, anchor(hom(P))),
            "input_size": list(ad.input_size), "input_size_is_fixed_point": fixed, "forward_s": round(dt, 1)}


def check_mapanything(preset: str, imgs) -> dict[str, Any]:
    """MapAnything: built from the package's hydra ``model=mapanything`` composition, shrunk (see
    configs/mapanything_small.py), offline (torch_hub_pretrained=false, TORCH_HOME hub code). The README's
    ``load_images`` on files against the adapter's ``preprocess_inputs`` on arrays; ``infer``'s per-view
    ``camera_poses`` (c2w, view 0's frame)."""
    from mapanything.utils.image import load_images

    cfg = CONFIGS / "mapanything_small.json"
    ad = make(preset, config=str(cfg))
    model = ad.model()
    got: list[Any] = []
    calls: list[tuple[Any, Any]] = []
    infer = model.infer

    def recording_infer(*a, **k):   # the views the adapter hands to infer, and what infer returns
        calls.append((a, k))
        got.append(infer(*a, **k))
        return got[-1]

    model.infer = recording_infer
    t0 = time.time()
    try:
        out = ad.infer(imgs)
    finally:
        del model.infer
    dt = time.time() - t0
    args, kwargs = calls[-1]
    views_ours = args[0] if args else kwargs["views"]
    with tempfile.TemporaryDirectory() as tmp:
        views_up = load_images(write_pngs(imgs, Path(tmp)))
    diff = max(pixels(a["img"], b["img"]) for a, b in zip(views_ours, views_up, strict=True))
    P = np.stack([np.asarray(p["camera_poses"][0].float()) for p in got[-1]])
    enc = getattr(model, "encoder_config", {}) or {}
    return {"input_shape_ours": list(views_ours[0]["img"].shape), "input_shape_upstream":
            list(views_up[0]["img"].shape), "max_pixel_diff": diff, "forward_s": round(dt, 1),
            "torch_hub_pretrained": enc.get("torch_hub_pretrained"),
            "upstream_view0_rot_deg": pose_gap(P[:1], np.eye(4)[None])["rot_deg"],
            "upstream_view0_trans": float(np.abs(P[0, :3, 3]).max()), **pose_gap(out.poses, anchor(hom(P)))}


def check_fast3r(preset: str, imgs) -> dict[str, Any]:
    """Fast3R: runs at all on CPU (device object, "32" precision, dict return, view keys); the package's
    estimate_camera_poses on the recorded predictions → c2w, view 0's frame."""
    from fast3r.models.multiview_dust3r_module import MultiViewDUSt3RLitModule as M

    ad = make(preset, config=str(CONFIGS / "fast3r_tiny.json"))
    rec = Recorder(ad.model())
    t0 = time.time()
    out = ad.infer(imgs)
    dt = time.time() - t0
    rec.close()
    preds = rec.calls[-1][2]
    poses, _ = M.estimate_camera_poses(preds, niter_PnP=100,
                                       focal_length_estimation_method="first_view_from_global_head")
    P = np.stack([np.asarray(p, np.float64) for p in poses[0]])
    return {**pose_gap(out.poses, anchor(P)), "forward_s": round(dt, 1),
            "view0_exact_identity": bool(np.array_equal(P[0], np.eye(4)))}


def check_dust3r(preset: str, imgs) -> dict[str, Any]:
    """DUSt3R: random weights give pointmaps half behind their cameras, on which the demo's own MST
    initialisation estimates focals of ~0 and a NaN loss, so every pose is NaN (dust3r_nonfinite.py). The
    reading is therefore checked on exact pointmaps of the rendered plane (a stand-in network): our adapter and the
    demo's sequence (load_images 512, complete symmetrised pairs, PointCloudOptimizer, MST init, 300 iterations,
    cosine, lr 0.01; get_im_poses c2w) against the rendering's poses, up to DUSt3R's free scale. The tiny random
    network must then be refused by the adapter (FF3DFailure) exactly because upstream's initial loss is NaN."""
    import math

    import dust3r_nonfinite as D

    from topobench.harness.specs import FF3DFailure

    t0 = time.time()
    valid = D.valid_pointmaps(imgs)
    init = D.random_init(imgs)
    ad = make(preset, config=str(CONFIGS / "dust3r_tiny.json"))
    try:
        ad.infer(imgs)
        refused = False
    except FF3DFailure:
        refused = True
    truth = valid["ours_vs_truth"]
    return {**valid["ours_vs_upstream"], "vs_truth_rot_deg": truth["rot_deg"], "vs_truth_trans_rel":
            truth["trans_rel"], "vs_truth_scale": valid["ours_scale"], "upstream_vs_truth": valid["upstream_vs_truth"],
            "random_init_loss_nan": bool(math.isnan(init["init_loss"])), "random_init_focals": init["init_focals"],
            "random_share_behind_camera": init["share_behind_camera"],
            "random_refused": refused, "random_refused_iff_upstream_nan": refused == math.isnan(init["init_loss"]),
            "s": round(time.time() - t0, 1)}


CHECKS = {"vggt": check_vggt, "zipmap": check_zipmap, "zipmap-ref": check_zipmap, "pi3": check_pi3,
          "pi3x": check_pi3, "mapanything": check_mapanything, "fast3r": check_fast3r, "dust3r": check_dust3r}


def run(preset: str, n_views: int = 3) -> dict[str, Any]:
    import torch

    torch.set_num_threads(2)
    imgs = views(n_views)
    try:
        res = CHECKS[preset](preset, imgs)
        res["status"] = "ok"
    except Exception as exc:  # the report names the failure
        import traceback

        res = {"status": f"error: {type(exc).__name__}: {exc}", "trace": traceback.format_exc()[-3000:]}
    return res


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("presets", nargs="*", default=list(CHECKS))
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    out = {}
    for p in args.presets:
        out[p] = run(p)
        print(p, json.dumps({k: v for k, v in out[p].items() if k != "trace"}), flush=True)
        if "trace" in out[p]:
            print(out[p]["trace"], file=sys.stderr)
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))
    return 0 if all(v["status"] == "ok" for v in out.values()) else 1


if __name__ == "__main__":
    raise SystemExit(main())
