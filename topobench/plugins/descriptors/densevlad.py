"""``densevlad``: RootSIFT + VLAD with a vocabulary learned on the map images (Arandjelović & Zisserman,
"All about VLAD"; Torii et al., DenseVLAD).

Local features: RootSIFT on a dense multi-scale grid (``sampling: dense``, the DenseVLAD recipe; bin sizes
``scales`` px, every ``step`` px) or on the
strongest detected keypoints (``sampling: keypoints``). Aggregation: hard assignment to ``k`` k-means words,
residual sums, signed square root (power normalisation), per-word L2 (intra-normalisation), global L2.
Optional PCA-whitening (learned on the map VLADs) to ``dim`` (preset ``densevlad512``), then L2 again.
The vocabulary and the whitening are the descriptor's *state*: fitted on the map images of the dataset
(:meth:`fit`) and cached by content by the runner.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterable, Sequence
from typing import Any

import cv2
import numpy as np

from topobench.harness.specs import Descriptor

__all__ = ["DenseVLAD", "rootsift"]


def dense_sift(gray: np.ndarray, bin_sizes: list[int], step: int) -> np.ndarray:
    """Dense SIFT (vl_dsift-style, flat window): 4×4 spatial bins × 8 orientations on a regular grid.

    Gradient orientations are split linearly between the two nearest of 8 bins (computed once); each
    orientation channel is integrated over each spatial bin with a bilinear (triangular) window of every
    ``bin_size`` in ``bin_sizes``; descriptors are sampled every ``step`` pixels and normalised the SIFT way
    (L2, clip at 0.2, L2). Returns (n, 128).
    """
    g = cv2.GaussianBlur(gray.astype(np.float32), (0, 0), 0.8)
    gx = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=1)
    gy = cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=1)
    mag, ang = cv2.cartToPolar(gx, gy)
    ang *= 8 / (2 * np.pi)
    b0 = np.floor(ang)
    frac = ang - b0
    b0 = b0.astype(np.int64) % 8
    lo, hi = mag * (1 - frac), mag * frac
    b1 = (b0 + 1) % 8
    chans = [np.where(b0 == o, lo, 0).astype(np.float32) + np.where(b1 == o, hi, 0) for o in range(8)]
    h, w = g.shape
    out = []
    for bin_size in bin_sizes:
        k = np.concatenate([np.arange(1, bin_size + 1), np.arange(bin_size - 1, 0, -1)]).astype(np.float32)
        k /= k.sum()
        filt = np.stack([cv2.sepFilter2D(c, -1, k, k, borderType=cv2.BORDER_REFLECT) for c in chans])
        half = 2 * bin_size
        ys = np.arange(half, h - half + 1, step)
        xs = np.arange(half, w - half + 1, step)
        if len(ys) == 0 or len(xs) == 0:
            continue
        offs = (np.arange(4) - 1.5) * bin_size
        cy = (ys[:, None] + offs[None, :]).round().astype(np.int64)        # (ny, 4)
        cx = (xs[:, None] + offs[None, :]).round().astype(np.int64)        # (nx, 4)
        d = filt[:, cy[:, None, :, None], cx[None, :, None, :]]            # (8, ny, nx, 4, 4)
        out.append(d.transpose(1, 2, 3, 4, 0).reshape(-1, 128))
    if not out:
        return np.zeros((0, 128), np.float32)
    d = np.concatenate(out)
    d /= np.linalg.norm(d, axis=1, keepdims=True) + 1e-12
    d = np.minimum(d, 0.2)
    d /= np.linalg.norm(d, axis=1, keepdims=True) + 1e-12
    return d


def rootsift(desc: np.ndarray) -> np.ndarray:
    """RootSIFT: L1-normalise, element-wise square root (Arandjelović & Zisserman 2012)."""
    d = desc.astype(np.float32)
    d /= np.abs(d).sum(axis=1, keepdims=True) + 1e-12
    return np.sqrt(d)


class DenseVLAD(Descriptor):
    default_conf: dict[str, Any] = {"k": 64, "dim": 0, "sampling": "dense", "step": 12, "scales": [20, 32],
                                    "max_keypoints": 600, "train_images": 300, "train_features": 60000}
    needs_fit = True

    def __init__(self, k: int = 64, dim: int = 0, sampling: str = "dense", step: int = 12,
                 scales: Sequence[int] = (20, 32), max_keypoints: int = 600, train_images: int = 300,
                 train_features: int = 60000) -> None:
        if sampling not in ("dense", "keypoints"):
            raise ValueError(f"densevlad sampling must be 'dense' or 'keypoints', got {sampling!r}")
        self.k = int(k)
        self.pca_dim = int(dim)
        self.name = "densevlad" if not self.pca_dim else f"densevlad{self.pca_dim}"
        self.dim = self.pca_dim or self.k * 128
        self.sampling = sampling
        self.step = int(step)
        self.scales = [int(s) for s in (scales or self.default_conf["scales"])]
        self.max_keypoints = int(max_keypoints)
        self.train_images = int(train_images)
        self.train_features = int(train_features)
        self._sift = cv2.SIFT_create(nfeatures=self.max_keypoints if sampling == "keypoints" else 0,
                                     contrastThreshold=0.02)
        self.centers: np.ndarray | None = None
        self.pca_mean: np.ndarray | None = None
        self.pca_proj: np.ndarray | None = None

    # -------------------------------------------------------------------------------------- features
    def local_features(self, image: np.ndarray) -> np.ndarray:
        """RootSIFT descriptors (n, 128) of one RGB image."""
        gray = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
        if self.sampling == "dense":
            return rootsift(dense_sift(gray, self.scales, self.step))
        else:
            _, desc = self._sift.detectAndCompute(gray, None)
        if desc is None or len(desc) == 0:
            return np.zeros((0, 128), np.float32)
        return rootsift(desc)

    # --------------------------------------------------------------------------------------- fitting
    def fit(self, images: Iterable[np.ndarray], *, rng: np.random.Generator) -> None:
        """Learn the vocabulary (k-means on map features) and, with ``dim``, the PCA-whitening."""
        from sklearn.cluster import KMeans

        imgs = list(images)
        pick = rng.choice(len(imgs), size=min(self.train_images, len(imgs)), replace=False)
        feats = [self.local_features(imgs[i]) for i in sorted(pick)]
        allf = np.concatenate(feats) if feats else np.zeros((0, 128), np.float32)
        if len(allf) < self.k:
            raise ValueError(f"densevlad: only {len(allf)} local features in the map images, need ≥ {self.k}")
        if len(allf) > self.train_features:
            allf = allf[rng.choice(len(allf), self.train_features, replace=False)]
        km = KMeans(self.k, n_init=1, max_iter=50, random_state=int(rng.integers(2**31)))
        km.fit(allf)
        self.centers = km.cluster_centers_.astype(np.float32)
        if self.pca_dim:
            vlads = np.stack([self._vlad(self.local_features(im)) for im in imgs])
            n_comp = min(self.pca_dim, len(vlads) - 1)
            if n_comp < self.pca_dim:
                raise ValueError(f"densevlad{self.pca_dim}: PCA-whitening needs more than {self.pca_dim} map "
                                 f"images, the map has {len(vlads)}")
            mean = vlads.mean(axis=0)
            u, s, vt = np.linalg.svd(vlads - mean, full_matrices=False)
            eig = s[:n_comp] ** 2 / (len(vlads) - 1)
            self.pca_mean = mean.astype(np.float32)
            self.pca_proj = (vt[:n_comp].T / np.sqrt(eig + 1e-6 * eig[0])).astype(np.float32)

    def get_state(self) -> dict[str, np.ndarray]:
        state = {"centers": self.centers}
        if self.pca_proj is not None:
            state |= {"pca_mean": self.pca_mean, "pca_proj": self.pca_proj}
        return state

    def set_state(self, state: dict[str, np.ndarray]) -> None:
        self.centers = state["centers"].astype(np.float32)
        self.pca_mean = state.get("pca_mean")
        self.pca_proj = state.get("pca_proj")

    # ----------------------------------------------------------------------------------- aggregation
    def _vlad(self, feats: np.ndarray) -> np.ndarray:
        c = self.centers
        v = np.zeros((self.k, 128), np.float32)
        if len(feats):
            d2 = (feats**2).sum(1)[:, None] - 2 * feats @ c.T + (c**2).sum(1)[None]
            a = np.argmin(d2, axis=1)
            from scipy.sparse import csr_matrix  # here: opencv-sfm imports this module for rootsift alone

            onehot = csr_matrix((np.ones(len(a), np.float32), (a, np.arange(len(a)))), shape=(self.k, len(a)))
            v = np.asarray(onehot @ feats, np.float32) - np.bincount(a, minlength=self.k)[:, None] * c
        v = np.sign(v) * np.sqrt(np.abs(v))                                   # power normalisation
        v /= np.linalg.norm(v, axis=1, keepdims=True) + 1e-12                 # intra-normalisation
        v = v.ravel()
        return v / (np.linalg.norm(v) + 1e-12)

    def describe(self, images: list[np.ndarray]) -> np.ndarray:
        if self.centers is None:
            raise RuntimeError("densevlad must be fitted on the map images first (the runner does this)")
        out = np.stack([self._vlad(self.local_features(im)) for im in images]) if images else \
            np.zeros((0, self.k * 128), np.float32)
        if self.pca_proj is not None:
            out = (out - self.pca_mean) @ self.pca_proj
            out /= np.linalg.norm(out, axis=1, keepdims=True) + 1e-12
        return out.astype(np.float32)

    @property
    def fingerprint(self) -> dict[str, Any]:
        fp: dict[str, Any] = {"name": self.name, "k": self.k, "dim": self.dim, "sampling": self.sampling,
                              "step": self.step, "scales": self.scales, "max_keypoints": self.max_keypoints,
                              "train_images": self.train_images, "train_features": self.train_features, "code": 1}
        if self.centers is not None:
            h = hashlib.sha256(self.centers.tobytes())
            if self.pca_proj is not None:
                h.update(self.pca_proj.tobytes())
            fp["state"] = h.hexdigest()[:16]
        return fp
