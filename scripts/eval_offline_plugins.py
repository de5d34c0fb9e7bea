"""Measure the offline plugins on a synthetic world (issue: offline plugins).

Recall@1 per query condition (nearest map frame within 2 m and 45° of the query's ground truth) for each
descriptor, and for one query + 9 nearby map views (within 3 m), the success rate and median planar position
and yaw error of ``opencv-sfm`` after robust Sim(2) alignment to the references' true poses.

    python scripts/eval_offline_plugins.py --dataset synthetic-indoor [--descriptors densevlad,effnet-gem]
        [--ff3d-set robust=ransac]
"""

import argparse
import time

import numpy as np

from topobench.geometry import DegenerateAlignment, se2
from topobench.harness.host.registry import get_registry
from topobench.harness.running.runner import bound_dataset, compute_descriptors, fit_descriptor
from topobench.harness.specs import FF3DFailure, FF3DOutput
from topobench.harness.store.cache import Cache
from topobench.localization.metric import align_query, planar_poses


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--dataset", default="synthetic-indoor")
    ap.add_argument("--descriptors", default="densevlad,effnet-gem")
    ap.add_argument("--sfm-frames", type=int, default=40)
    ap.add_argument("--set", action="append", default=[])
    ap.add_argument("--ff3d-set", action="append", default=[], help="KEY=VALUE for opencv-sfm, e.g. robust=ransac")
    args = ap.parse_args()
    reg = get_registry()
    cache = Cache()
    ds = bound_dataset(reg.get("dataset", args.dataset), {}, cache)
    maps = ds.map_sequences()
    mp = np.concatenate([s.poses for s in maps])
    mf = [f for s in maps for f in s.frames]
    tol_d = 2.0 if ds.tolerances[0] < 1 else 20.0
    for name in [n for n in args.descriptors.split(",") if n]:
        kw = {}
        for s in args.set:
            k, v = s.split("=")
            if k.startswith(name + "."):
                key = k.split(".", 1)[1]
                default = reg.get("descriptor", name).default_conf()[key]
                kw[key] = [int(x) for x in v.split(",")] if isinstance(default, list) else type(default)(v)
        d = reg.create("descriptor", name, **kw)
        t0 = time.perf_counter()
        fit_descriptor(d, maps, cache)
        md = np.concatenate([compute_descriptors(d, s, cache) for s in maps])
        for q in ds.query_sequences():
            qd = compute_descriptors(d, q, cache)
            nn = np.argmax(qd @ md.T, axis=1)
            dp = np.hypot(*(mp[nn, :2] - q.poses[:, :2]).T)
            dth = np.degrees(np.abs(se2.wrap(mp[nn, 2] - q.poses[:, 2])))
            print(f"{name:12s} {q.name:8s} Recall@1 {np.mean((dp <= tol_d) & (dth <= 45)):.3f}")
        print(f"{name:12s} descriptors {time.perf_counter() - t0:.1f} s")
    if args.sfm_frames <= 0:
        return
    ff3d = reg.create("ff3d", "opencv-sfm", **dict(kv.split("=", 1) for kv in args.ff3d_set))
    radius = 3.0 if ds.tolerances[0] < 1 else 30.0
    for q in ds.query_sequences()[:3] + [maps[1]]:
        others = [i for i, f in enumerate(mf) if f.image_path.parent != q.frames[0].image_path.parent]
        idx = np.linspace(1, len(q) - 1, args.sfm_frames).astype(int)
        errs, ok, times = [], 0, []
        rng = np.random.default_rng(0)
        for i in idx:
            f = q.frames[i]
            cand = [j for j in others if np.hypot(*(mp[j, :2] - f.pose[:2])) <= radius
                    and abs(se2.wrap(mp[j, 2] - f.pose[2])) < np.radians(60)]
            if len(cand) < 9:
                continue
            refs = rng.choice(cand, 9, replace=False)
            imgs = [f.load_image()] + [mf[j].load_image() for j in refs]
            t0 = time.perf_counter()
            try:
                out = ff3d.infer(imgs, q.intrinsics)
                poses = out.poses if isinstance(out, FF3DOutput) else out
                al = align_query(planar_poses(poses), mp[refs])
                ok += 1
                errs.append((np.hypot(*(al.pose[:2] - f.pose[:2])), np.degrees(abs(se2.wrap(al.pose[2] - f.pose[2])))))
            except (FF3DFailure, DegenerateAlignment):
                pass
            times.append(time.perf_counter() - t0)
        e = np.array(errs).reshape(-1, 2)
        print(f"opencv-sfm {q.name:8s} success {ok / len(idx):.2f}  median e_p {np.median(e[:, 0]):.3f} m  "
              f"median e_θ {np.median(e[:, 1]):.2f}°  P90 e_p {np.percentile(e[:, 0], 90):.3f}  "
              f"{1e3 * np.median(times):.0f} ms/call")


if __name__ == "__main__":
    main()
