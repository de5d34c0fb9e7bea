"""Measure a synthetic world's own criteria (issue: synthetic world): for a sample of query frames, the
fraction whose nearest map frame (by ground truth) matches with SIFT + RANSAC (≥ 30 inliers), per condition.

    python scripts/world_matchability.py --kind indoor [--n 40]
"""

import argparse

import cv2
import numpy as np

from topobench.datasets.synthetic.dataset import SyntheticDataset
from topobench.geometry import se2
from topobench.harness.running.progress import current
from topobench.harness.specs import PluginContext
from topobench.harness.store.cache import Cache


def inliers(a, b, sift, K):
    ka, da = sift.detectAndCompute(cv2.cvtColor(a, cv2.COLOR_RGB2GRAY), None)
    kb, db = sift.detectAndCompute(cv2.cvtColor(b, cv2.COLOR_RGB2GRAY), None)
    if da is None or db is None or len(ka) < 8 or len(kb) < 8:
        return 0
    m = cv2.BFMatcher().knnMatch(da, db, k=2)
    good = [x[0] for x in m if len(x) == 2 and x[0].distance < 0.8 * x[1].distance]
    if len(good) < 8:
        return 0
    pa = np.float32([ka[g.queryIdx].pt for g in good])
    pb = np.float32([kb[g.trainIdx].pt for g in good])
    try:
        E, mask = cv2.findEssentialMat(pa, pb, K, cv2.RANSAC, 0.999, 1.0)
    except cv2.error:
        return 0
    return int(mask.sum()) if mask is not None else 0


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--kind", default="indoor")
    ap.add_argument("--n", type=int, default=40)
    args = ap.parse_args()
    ds = SyntheticDataset(args.kind).bind(PluginContext(current(), Cache()))   # as a run binds it
    cv2.setRNGSeed(0)
    sift = cv2.SIFT_create()
    maps = ds.map_sequences()
    mp = np.concatenate([s.poses for s in maps])
    mf = [f for s in maps for f in s.frames]
    K = maps[0].intrinsics
    seqs = [("base(map2 vs others)", maps[1])] + [(q.name, q) for q in ds.query_sequences()]
    for name, seq in seqs:
        idx = np.linspace(1, len(seq) - 1, args.n).astype(int)
        ok = []
        for i in idx:
            f = seq.frames[i]
            d = se2.distance(mp, f.pose)
            if seq in maps:
                d[[k for k, g in enumerate(mf) if g.image_path.parent == f.image_path.parent]] = np.inf
            j = int(np.argmin(d))
            ok.append(inliers(f.load_image(), mf[j].load_image(), sift, K) >= 30)
        print(f"{args.kind:8s} {name:22s} matchable {np.mean(ok):.2f} ({len(ok)} frames)")


if __name__ == "__main__":
    main()
