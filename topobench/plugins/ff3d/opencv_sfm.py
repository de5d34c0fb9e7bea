"""``opencv-sfm``: a classical multi-view pose estimator with exactly the FF3D contract.

Per image: Gaussian blur (σ ≈ 1) and a 1–99 % percentile contrast stretch, RootSIFT (contrast threshold
0.02, the strongest ``max_features``). The query (image 0) is matched to every other view (dense
descriptor-matrix matching, ratio 0.8 + mutual check); the initial pair is the query and the view whose
essential-matrix inliers (USAC: SPRT-verified sampling with local optimisation, 1 px; classical RANSAC
with ``robust="ransac"``) give the best support × median triangulation angle among the
``init_candidates`` views with the most matches; its inliers are triangulated; every other view is
registered by PnP (SQPNP-RANSAC, 3 px, ≥ 15 inliers) against those points, found through its matches to
either view of the initial pair.
Unregistered views get NaN poses and zero confidence; fewer than ``min_views`` registered views raise
:class:`FF3DFailure`. OpenCV's RANSAC generator is process-global, so it is re-seeded from a hash of each
call's inputs: a call's result never depends on call order or cache hits (DESIGN §6).
"""

from __future__ import annotations

import hashlib
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from topobench.harness.specs import FF3DFailure, FF3DModel, FF3DOutput
from topobench.plugins.descriptors.densevlad import rootsift

__all__ = ["OpenCVSfM", "default_intrinsics"]


def default_intrinsics(width: int, height: int, hfov_deg: float = 70.0) -> np.ndarray:
    """Documented prior when a dataset has no calibration: a 70° horizontal field of view, centred."""
    f = (width / 2.0) / np.tan(np.radians(hfov_deg) / 2.0)
    return np.array([[f, 0, (width - 1) / 2.0], [0, f, (height - 1) / 2.0], [0, 0, 1.0]])


@dataclass
class _Features:
    pts: np.ndarray    # (n, 2) float64 pixel coordinates
    desc: np.ndarray   # (n, 128) float32 RootSIFT (unit L2 norm)


class OpenCVSfM(FF3DModel):
    default_conf: dict[str, Any] = {"max_features": 1000, "ratio": 0.8, "essential_px": 1.0, "pnp_px": 3.0,
                                    "min_inliers": 15, "min_views": 3, "min_angle_deg": 1.0,
                                    "init_candidates": 4, "input_size": [320, 240], "cache_size": 4096,
                                    "robust": "usac"}
    #: essential-matrix estimators. USAC (OpenCV's ``USAC_DEFAULT``: SPRT model verification and
    #: local optimisation) is ≈ 8× faster than the classical 1000-iteration RANSAC on this plugin's
    #: calls (median 43 correspondences) and finds as many inliers on average; see the note on issue 6.
    ROBUST = {"usac": cv2.USAC_DEFAULT, "ransac": cv2.RANSAC}

    def __init__(self, max_features: int = 1000, ratio: float = 0.8, essential_px: float = 1.0,
                 pnp_px: float = 3.0, min_inliers: int = 15, min_views: int = 3, min_angle_deg: float = 1.0,
                 init_candidates: int = 4, input_size: Sequence[int] = (320, 240), cache_size: int = 4096,
                 robust: str = "usac") -> None:
        self.name = "opencv-sfm"
        self.max_features = int(max_features)
        self.ratio = float(ratio)
        self.essential_px = float(essential_px)
        self.pnp_px = float(pnp_px)
        self.min_inliers = int(min_inliers)
        self.min_views = int(min_views)
        self.min_angle = np.radians(min_angle_deg)
        self.init_candidates = int(init_candidates)
        self.input_size = tuple(input_size or self.default_conf["input_size"])
        if robust not in self.ROBUST:
            raise ValueError(f"opencv-sfm: robust must be one of {sorted(self.ROBUST)}, got {robust!r}")
        self.robust = robust
        self._sift = cv2.SIFT_create(nfeatures=self.max_features, contrastThreshold=0.02)
        self._cache: OrderedDict[str, _Features] = OrderedDict()
        self._cache_size = int(cache_size)

    @property
    def fingerprint(self) -> dict[str, Any]:
        return {"name": self.name, "input_size": list(self.input_size), "max_features": self.max_features,
                "ratio": self.ratio, "essential_px": self.essential_px, "pnp_px": self.pnp_px,
                "min_inliers": self.min_inliers, "min_views": self.min_views,
                "init_candidates": self.init_candidates, "robust": self.robust, "code": 1}

    # ---------------------------------------------------------------------------------------- features
    def clear_cache(self) -> None:
        """Forget memoised features (``bench perf ff3d`` times every call with its full feature cost)."""
        self._cache.clear()

    def features(self, image: np.ndarray, key: str | None = None) -> _Features:
        """RootSIFT features of one image, memoised by content."""
        key = key or hashlib.sha1(np.ascontiguousarray(image).view(np.uint8)).hexdigest()
        hit = self._cache.get(key)
        if hit is not None:
            self._cache.move_to_end(key)
            return hit
        gray = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY) if image.ndim == 3 else image
        gray = cv2.GaussianBlur(gray, (0, 0), 1.0)
        lo, hi = np.percentile(gray, (1, 99))
        if hi - lo < 1e-6:
            feats = _Features(np.zeros((0, 2)), np.zeros((0, 128), np.float32))
        else:
            g = np.clip((gray.astype(np.float32) - lo) * (255.0 / (hi - lo)), 0, 255).astype(np.uint8)
            kps, desc = self._sift.detectAndCompute(g, None)
            if desc is None or not kps:
                feats = _Features(np.zeros((0, 2)), np.zeros((0, 128), np.float32))
            else:
                d = rootsift(desc)
                d /= np.linalg.norm(d, axis=1, keepdims=True) + 1e-12
                feats = _Features(np.array([k.pt for k in kps], np.float64), d)
        self._cache[key] = feats
        if len(self._cache) > self._cache_size:
            self._cache.popitem(last=False)
        return feats

    def match(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Mutual nearest neighbours passing the ratio test: (m, 2) index pairs into ``a`` and ``b``."""
        if len(a) < 2 or len(b) < 2:
            return np.zeros((0, 2), np.int64)
        sim = a @ b.T
        d2 = np.maximum(2.0 - 2.0 * sim, 0.0)
        nn = np.argpartition(d2, 1, axis=1)[:, :2]
        rows = np.arange(len(a))
        d_nn = d2[rows[:, None], nn]
        order = np.argsort(d_nn, axis=1)
        best = nn[rows, order[:, 0]]
        ratio_ok = np.sqrt(d_nn[rows, order[:, 0]]) < self.ratio * np.sqrt(d_nn[rows, order[:, 1]])
        back = np.argmin(d2, axis=0)
        ok = ratio_ok & (back[best] == rows)
        return np.stack([rows[ok], best[ok]], axis=1)

    # ------------------------------------------------------------------------------------------- infer
    def infer(self, images: list[np.ndarray], intrinsics: np.ndarray | None = None) -> FF3DOutput:
        n = len(images)
        if n < self.min_views:
            raise FF3DFailure(f"opencv-sfm needs at least {self.min_views} images, got {n}")
        shapes = {im.shape for im in images}
        if len(shapes) != 1:
            raise FF3DFailure(f"opencv-sfm needs images of one size, got {sorted(shapes)}")
        h, w = images[0].shape[:2]
        Ks = (np.repeat(default_intrinsics(w, h)[None], n, axis=0) if intrinsics is None
              else np.broadcast_to(np.asarray(intrinsics, np.float64), (n, 3, 3)))
        keys = [hashlib.sha1(np.ascontiguousarray(im).view(np.uint8)).hexdigest() for im in images]
        cv2.setRNGSeed(int(hashlib.sha1("".join(keys).encode()).hexdigest()[:7], 16))
        feats = [self.features(im, k) for im, k in zip(images, keys, strict=True)]
        if len(feats[0].pts) < self.min_inliers:
            raise FF3DFailure(f"query image has {len(feats[0].pts)} features (empty, flat or dark image)")

        # 1. query ↔ each view: matches; for the best-supported views, essential matrix, relative pose and
        #    triangulation angle
        best = None
        q_matches = {i: self.match(feats[0].desc, feats[i].desc) for i in range(1, n)}
        order = sorted(q_matches, key=lambda i: -len(q_matches[i]))[:self.init_candidates]
        for i in order:
            m = q_matches[i]
            if len(m) < self.min_inliers:
                continue
            pair = self._two_view(feats[0].pts[m[:, 0]], feats[i].pts[m[:, 1]], Ks[0], Ks[i])
            if pair is None:
                continue
            R, t, inl, X, angle = pair
            score = (angle >= self.min_angle, int(inl.sum()) * min(angle, 5 * self.min_angle))
            if best is None or score > best[0]:
                best = (score, i, R, t, m[inl], X)
        if best is None:
            raise FF3DFailure("no view shares enough geometry with the query to initialise")
        _, r0, R0, t0, m0, X0 = best

        poses_w2c = np.full((n, 3, 4), np.nan)
        conf = np.zeros(n)
        poses_w2c[0] = np.hstack([np.eye(3), np.zeros((3, 1))])
        poses_w2c[r0] = np.hstack([R0, t0.reshape(3, 1)])
        conf[0] = conf[r0] = len(m0)
        # 3-D points with the descriptors of both initial views
        idx_q, idx_r = m0[:, 0], m0[:, 1]
        point_of_q = dict(zip(idx_q.tolist(), range(len(X0)), strict=True))
        desc_r = feats[r0].desc[idx_r]

        # 2. register every other view by PnP against the initial points
        for j in range(1, n):
            if j == r0:
                continue
            corr: dict[int, int] = {}   # 3-D point → keypoint of view j
            for a, b in q_matches[j]:
                p = point_of_q.get(int(a))
                if p is not None:
                    corr.setdefault(p, int(b))
            m = self.match(desc_r, feats[j].desc)
            for p, b in m:
                corr.setdefault(int(p), int(b))
            if len(corr) < self.min_inliers:
                continue
            pid = np.fromiter(corr.keys(), np.int64)
            kid = np.fromiter(corr.values(), np.int64)
            try:
                ok, rvec, tvec, inl = cv2.solvePnPRansac(X0[pid], feats[j].pts[kid], Ks[j], None,
                                                         reprojectionError=self.pnp_px, iterationsCount=200,
                                                         confidence=0.999, flags=cv2.SOLVEPNP_SQPNP)
            except cv2.error:
                continue
            if not ok or inl is None or len(inl) < self.min_inliers:
                continue
            poses_w2c[j] = np.hstack([cv2.Rodrigues(rvec)[0], tvec.reshape(3, 1)])
            conf[j] = len(inl)
        registered = np.isfinite(poses_w2c[:, 0, 0])
        if registered.sum() < self.min_views:
            raise FF3DFailure(f"only {int(registered.sum())} of {n} views registered (need {self.min_views})")
        c2w = np.full((n, 4, 4), np.nan)
        for i in np.nonzero(registered)[0]:
            R, t = poses_w2c[i, :, :3], poses_w2c[i, :, 3]
            c2w[i] = np.eye(4)
            c2w[i, :3, :3] = R.T
            c2w[i, :3, 3] = -R.T @ t
        return FF3DOutput(c2w, conf / max(conf.max(), 1.0))

    def _two_view(self, pa: np.ndarray, pb: np.ndarray, Ka: np.ndarray, Kb: np.ndarray):
        """Essential matrix, relative pose (b w.r.t. a), triangulated inliers and their median angle."""
        na = cv2.undistortPoints(pa.reshape(-1, 1, 2), Ka, None).reshape(-1, 2)
        nb = cv2.undistortPoints(pb.reshape(-1, 1, 2), Kb, None).reshape(-1, 2)
        f = 0.5 * (Ka[0, 0] + Kb[0, 0])
        try:
            E, mask = cv2.findEssentialMat(na, nb, np.eye(3), self.ROBUST[self.robust], 0.999,
                                           self.essential_px / f, maxIters=1000)
        except cv2.error:
            return None
        if E is None or E.shape != (3, 3) or mask is None or mask.sum() < self.min_inliers:
            return None
        _, R, t, mask2 = cv2.recoverPose(E, na, nb, np.eye(3), mask=mask.copy())
        inl = (mask2.ravel() > 0)
        if inl.sum() < self.min_inliers:
            return None
        P0 = np.hstack([np.eye(3), np.zeros((3, 1))])
        P1 = np.hstack([R, t])
        Xh = cv2.triangulatePoints(P0, P1, na[inl].T, nb[inl].T)
        X = (Xh[:3] / Xh[3]).T
        c1 = -R.T @ t.ravel()
        r0 = X / np.linalg.norm(X, axis=1, keepdims=True)
        r1 = X - c1
        r1 /= np.linalg.norm(r1, axis=1, keepdims=True)
        ang = np.arccos(np.clip((r0 * r1).sum(1), -1, 1))
        front = (X[:, 2] > 0) & ((X @ R[2]) + t.ravel()[2] > 0)
        keep = np.nonzero(inl)[0][front]
        mask_out = np.zeros(len(pa), bool)
        mask_out[keep] = True
        return R, t.ravel(), mask_out, X[front], float(np.median(ang[front])) if front.any() else 0.0
