"""Offline map building of the paper (``sec:description:map``): pose features, HDBSCAN places, place models,
farthest-point representatives, and the serialisable topometric map."""

from __future__ import annotations

import json
from collections import OrderedDict
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from topobench.geometry import se2
from topobench.harness.specs import DeployableMap
from topobench.localization.places import PlaceModels, pose_loglik
from topobench.localization.retrieval import unit_rows

__all__ = ["pose_features", "standardize", "cluster_places", "reassign_noise", "place_models",
           "select_representatives", "calibrate_diversity", "place_members", "PlaceModels", "appearance_loglik",
           "pose_loglik", "TopoMap"]


def pose_features(poses: NDArray[np.float64]) -> NDArray[np.float64]:
    """``f_i = [x_i, y_i, sin θ_i, cos θ_i]`` (``eq:pose_features``)."""
    p = np.asarray(poses, float)
    return np.stack([p[:, 0], p[:, 1], np.sin(p[:, 2]), np.cos(p[:, 2])], axis=1)


def standardize(f: NDArray[np.float64]) -> NDArray[np.float64]:
    """``(f − μ_f) / σ_f`` over the map (``eq:pose_feature_standardization``); constant columns are centred only."""
    sd = f.std(axis=0)
    return (f - f.mean(axis=0)) / np.where(sd > 1e-12, sd, 1.0)


def reassign_noise(features: NDArray[np.float64], labels: NDArray[np.int64]) -> NDArray[np.int64]:
    """Assign HDBSCAN noise (label −1) to the nearest non-noise cluster centroid in standardised space
    (``sec:description:map:hdbscan``). With no cluster at all, every sample forms one place."""
    labels = np.asarray(labels).copy()
    valid = np.unique(labels[labels >= 0])
    if valid.size == 0:
        return np.zeros_like(labels)
    cent = np.stack([features[labels == k].mean(axis=0) for k in valid])
    noise = labels < 0
    if noise.any():
        d2 = ((features[noise, None, :] - cent[None]) ** 2).sum(-1)
        labels[noise] = valid[np.argmin(d2, axis=1)]
    # relabel 0..M−1
    _, labels = np.unique(labels, return_inverse=True)
    return labels


def cluster_places(poses: NDArray[np.float64], min_cluster_size: int = 50, min_samples: int = 15
                   ) -> NDArray[np.int64]:
    """Topological places: scikit-learn HDBSCAN on standardised pose features, noise reassigned."""
    from sklearn.cluster import HDBSCAN

    f = standardize(pose_features(poses))
    if len(f) < max(min_cluster_size, 2):
        return np.zeros(len(f), dtype=np.int64)
    labels = HDBSCAN(min_cluster_size=min_cluster_size, min_samples=min_samples, copy=True).fit_predict(f)
    return reassign_noise(f, labels)


def place_members(labels: NDArray[np.int64], n_places: int | None = None) -> list[NDArray[np.int64]]:
    """Each place's member indices, ascending (``np.flatnonzero(labels == j)`` for every ``j``, in one stable
    sort: O(N log N) instead of O(N·M) for M places). Negative labels (noise) belong to no place."""
    labels = np.asarray(labels)
    m = (int(labels.max()) + 1 if labels.size else 0) if n_places is None else int(n_places)
    if m <= 0:
        return []
    order = np.argsort(labels, kind="stable")
    counts = np.bincount(labels[labels >= 0], minlength=m)[:m]
    start = int((labels < 0).sum())
    return np.split(order[start:start + int(counts.sum())], np.cumsum(counts)[:-1])


def _fps_steps(desc: NDArray[np.float32]) -> Iterator[tuple[int, float]]:
    """Farthest-point order in cosine distance: yields ``(index, δ)`` where δ is the new sample's distance to
    the samples yielded before it (``+inf`` for the first, the sample most similar to the normalised mean).
    The δ are non-increasing (the farthest distance to a growing set cannot grow)."""
    d = np.asarray(desc, np.float64)
    d = d / (np.linalg.norm(d, axis=1, keepdims=True) + 1e-12)
    n = len(d)
    if n == 0:
        return
    mean = d.mean(axis=0)
    mean /= np.linalg.norm(mean) + 1e-12
    first = int(np.argmax(d @ mean))
    yield first, float("inf")
    delta = 1.0 - d @ d[first]               # min cosine distance to the selected set
    delta[first] = -np.inf                   # selected: stays −∞ under np.minimum
    for _ in range(n - 1):
        i = int(np.argmax(delta))
        yield i, float(delta[i])
        np.minimum(delta, 1.0 - d @ d[i], out=delta)
        delta[i] = -np.inf


def select_representatives(desc: NDArray[np.float32], tau: float = 0.075, min_count: int = 2) -> list[int]:
    """Farthest-point sampling in cosine distance (``alg:representative_selection``).

    Starts from the sample most similar to the normalised mean descriptor; adds the sample farthest from the
    selected set until at least ``min_count`` are selected and the largest remaining distance is below
    ``tau``. Returns indices into ``desc`` in selection order.
    """
    selected: list[int] = []
    for i, delta in _fps_steps(desc):
        if len(selected) >= min_count and delta < tau:
            break
        selected.append(i)
    return selected


def calibrate_diversity(desc: NDArray[np.float32], labels: NDArray[np.int64], fraction: float,
                        min_count: int = 2) -> float:
    """The diversity threshold τ at which ``alg:representative_selection`` keeps ``fraction`` of the map.

    Table 1's τ_div (and d_min, d_max) are cosine distances in the paper's descriptors' own scale; the one
    statistic the paper reports about that scale on a built map is its density (representatives per map
    image: ``tab:overall_localization``'s map sizes). Per place the farthest-point order and its insertion
    distances δ do not depend on τ, and place j keeps ``max(min_count, #{δ_jk ≥ τ})`` samples (the first has
    δ = ∞), so the total is a non-increasing step function of τ: return the largest τ whose total reaches
    ``fraction · N`` (ties of δ included). Exact, no search over rebuilt maps.
    """
    labels = np.asarray(labels)
    n = int((labels >= 0).sum())
    per_place, floors = [], []
    for members in place_members(labels):
        if not len(members):
            continue
        deltas = np.array([dl for _, dl in _fps_steps(desc[members])])
        per_place.append(np.sort(deltas))             # ascending
        floors.append(min(min_count, len(deltas)))
    def total(tau: float) -> int:
        return sum(max(f, len(p) - int(np.searchsorted(p, tau, side="left")))
                   for p, f in zip(per_place, floors, strict=True))

    target = fraction * n
    cands = np.unique(np.concatenate([p[np.isfinite(p)] for p in per_place] + [np.zeros(1)]))  # ascending
    lo, hi = 0, len(cands) - 1          # total(cands[0] = 0) = n ≥ target; find the last index still ≥ target
    if total(float(np.nextafter(cands[hi], np.inf))) >= target:    # the min_count floor alone reaches it
        return float(np.nextafter(cands[hi], np.inf))
    if total(float(cands[hi])) >= target:
        return float(cands[hi])
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if total(float(cands[mid])) >= target:
            lo = mid
        else:
            hi = mid
    return float(cands[lo])


def place_models(poses: NDArray[np.float64], desc: NDArray[np.float32], labels: NDArray[np.int64], *,
                 regularizer: float = 1e-6, density: str = "distance1d") -> PlaceModels:
    """Fit every place's model from its member samples.

    ``σ²_{j,d}`` is the mean squared descriptor distance to ``μ_j^d`` (``distance1d``, ALLOM's form) or that
    divided by D (``isotropic``: ``Σ_j^d = σ² I_D``), DESIGN §6.
    """
    M = int(labels.max()) + 1
    D = desc.shape[1]
    mu_p = np.zeros((M, 3))
    cov = np.zeros((M, 3, 3))
    mu_d = np.zeros((M, D), np.float32)
    s2 = np.zeros(M)
    counts = np.bincount(labels, minlength=M)
    for j, m in enumerate(place_members(labels, M)):
        mu_p[j] = se2.weighted_mean(poses[m])
        cov[j] = se2.tangent_covariance(poses[m], None, mu_p[j]) + regularizer * np.eye(3)
        mu_d[j] = desc[m].mean(axis=0)
        sq = ((desc[m] - mu_d[j]) ** 2).sum(axis=1).mean()
        s2[j] = max(float(sq) / (D if density == "isotropic" else 1), 1e-8)
    return PlaceModels(mu_p, cov, mu_d, s2, counts, density)


def appearance_loglik(q: NDArray[np.float32], places: PlaceModels) -> NDArray[np.float64]:
    """``log P(d | C_j)`` for every place (``eq:app_lik``; DESIGN §6 appearance density).

    ``distance1d``: ``−½ (log 2π + log σ² + ‖d − μ‖² / σ²)``; ``isotropic``: ``−½ (D log 2πσ² + ‖d − μ‖² / σ²)``.
    """
    # ((μ − d)²).sum(axis=1) in a scratch buffer of the map (no fresh (M, D) temporaries: same numbers)
    buf = places.scratch_d
    np.subtract(places.mu_d64, np.asarray(q, np.float64)[None], out=buf)
    np.square(buf, out=buf)
    d2 = np.add.reduce(buf, axis=1)
    s2 = places.sigma2_d
    if places.density == "isotropic":
        D = places.mu_d.shape[1]
        return -0.5 * (D * np.log(2 * np.pi * s2) + d2 / s2)
    return -0.5 * (np.log(2 * np.pi) + np.log(s2) + d2 / s2)


def save_npz(path: Path, arrays: dict[str, Any]) -> None:
    np.savez(path, **{k: np.asarray(v) for k, v in arrays.items()})


def load_npz(path: Path) -> dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def write_json(path: Path, obj: Any) -> None:
    path.write_text(json.dumps(obj, indent=1, sort_keys=True))


class TopoMap(DeployableMap):
    """The deployable topometric map: place models + representatives (resized JPEG images, poses,
    descriptors, rescaled intrinsics). Serialised as npz/json/jpg (no pickle)."""

    def __init__(self, places: PlaceModels, rep_place: np.ndarray, rep_pose: np.ndarray, rep_desc: np.ndarray,
                 rep_K: np.ndarray | None, rep_index: np.ndarray, images: list[bytes] | None = None,
                 image_dir: Path | None = None, meta: dict[str, Any] | None = None) -> None:
        self.places = places
        self.rep_place = rep_place
        self.rep_pose = rep_pose
        self.rep_desc = rep_desc
        self.rep_K = rep_K
        self.rep_index = rep_index
        self._jpeg = images
        self._dir = image_dir
        self.meta = meta or {}
        self._decoded: OrderedDict[int, np.ndarray] = OrderedDict()
        order = np.argsort(rep_place, kind="stable")
        self._by_place = np.split(order, np.cumsum(np.bincount(rep_place, minlength=places.n_places))[:-1])
        # the representatives' unit rows, made when the map is built or loaded (offline), not on the first
        # query frame: at 100k representatives that is a second and a half of the first frame's latency
        self._unit = unit_rows(self.rep_desc)
        self._unit_buf = np.empty_like(self._unit)

    def unit_desc(self, reps: np.ndarray) -> np.ndarray:
        """The representatives' descriptors as float64 unit rows (:func:`~topobench.localization.retrieval.unit_rows`
        of the whole map, made with the map), gathered into a reused buffer: valid until the next call."""
        # mode="clip": numpy buffers ``out`` (a fresh allocation) under the default mode="raise"; the indices
        # come from reps_of and are in range
        return np.take(self._unit, reps, axis=0, out=self._unit_buf[:len(reps)], mode="clip")

    def reps_of(self, places: Iterable[int]) -> np.ndarray:
        """Representatives of the given places, in place order (the ordered candidate list)."""
        parts = [self._by_place[int(j)] for j in places]
        return np.concatenate(parts) if parts else np.zeros(0, np.int64)

    def image(self, r: int) -> np.ndarray:
        hit = self._decoded.get(r)
        if hit is None:
            if self._dir is not None:
                from topobench.localization.images import decode_image

                hit = decode_image(self._dir / f"{r:05d}.jpg")
            else:
                import cv2

                buf = np.frombuffer(self._jpeg[r], np.uint8)
                hit = cv2.cvtColor(cv2.imdecode(buf, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
            self._decoded[r] = hit
            if len(self._decoded) > 512:
                self._decoded.popitem(last=False)
        else:
            self._decoded.move_to_end(r)
        return hit

    def lazy_image(self, r: int):
        """Representative ``r``'s image decoded on first use (:meth:`image`), named by the sha256 of its JPEG:
        an FF3D cache hit needs no decode. One object per representative for the map's life (its source, and
        the pixel key the FF3D cache finds for it, are looked up once; its pixels are :meth:`image`'s memo)."""
        memo = self.__dict__.setdefault("_lazy", {})
        img = memo.get(r)
        if img is None:
            from topobench.localization.images import LazyImage, file_source

            source = (file_source(self._dir / f"{r:05d}.jpg") if self._dir is not None
                      else file_source(data=self._jpeg[r]))
            img = memo[r] = LazyImage(source, lambda: self.image(r))
        return img

    def save(self, directory: Path) -> None:
        directory = Path(directory)
        (directory / "images").mkdir(parents=True, exist_ok=True)
        save_npz(directory / "places.npz", self.places.arrays())
        reps = {"rep_place": self.rep_place, "rep_pose": self.rep_pose, "rep_desc": self.rep_desc,
                "rep_index": self.rep_index}
        if self.rep_K is not None:
            reps["rep_K"] = self.rep_K
        save_npz(directory / "representatives.npz", reps)
        write_json(directory / "meta.json", {**self.meta, "density": self.places.density, "n_places":
                                             self.places.n_places, "n_representatives": len(self.rep_place)})
        for r in range(len(self.rep_place)):
            data = self._jpeg[r] if self._jpeg is not None else (self._dir / f"{r:05d}.jpg").read_bytes()
            (directory / "images" / f"{r:05d}.jpg").write_bytes(data)

    @classmethod
    def load(cls, directory: Path) -> "TopoMap":
        import json

        directory = Path(directory)
        meta = json.loads((directory / "meta.json").read_text())
        p = load_npz(directory / "places.npz")
        places = PlaceModels(p["mu_p"], p["cov_p"], p["mu_d"], p["sigma2_d"], p["counts"], meta["density"])
        r = load_npz(directory / "representatives.npz")
        return cls(places, r["rep_place"], r["rep_pose"], r["rep_desc"], r.get("rep_K"), r["rep_index"],
                   image_dir=directory / "images", meta=meta)
