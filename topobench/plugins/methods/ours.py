"""Method ``ours``: HDBSCAN places + farthest-point representatives + the belief-conditioned FF3D particle
filter of the paper (``sec:description``). Presets: ``ours`` (the paper: positions-only Sim(2) rotation, Table 1's
thresholds), ``ours-headings`` (rotation from the references' heading offsets, DESIGN §6) and ``ours-calibrated``
(Table 1's descriptor-scale thresholds τ_div, d_min, d_max rescaled to the descriptor in use; see
:func:`~topobench.localization.topomap.calibrate_diversity`)."""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from typing import Any

import numpy as np

from topobench.harness.specs import (
    DeployableMap,
    Estimate,
    Method,
    MethodContext,
    QueryFrame,
)
from topobench.localization import filter as pf
from topobench.localization.images import encode_jpeg, query_image, resize_lazy, resize_with_intrinsics
from topobench.localization.metric import metric_observation, require_ff3d
from topobench.localization.topomap import (
    TopoMap,
    appearance_loglik,
    calibrate_diversity,
    cluster_places,
    place_members,
    place_models,
    select_representatives,
)

#: ``TopoMap`` lives in topobench.localization.topomap; re-exported for old imports
__all__ = ["Ours", "TopoMap"]


class Ours(Method):
    """The paper's system. ``rotation`` overrides ``alignment.rotation`` (the ``ours-headings`` preset).

    ``calibrate`` (the ``ours-calibrated`` preset; ``None`` = Table 1's thresholds): the representatives-per-map-
    image density the thresholds are calibrated to. τ_div, d_min and d_max are cosine distances in the
    descriptor's own scale; Table 1 gives them for the paper's descriptors. The map builder finds the τ_div at
    which ``alg:representative_selection`` keeps this fraction of the map, and scales d_min and d_max by the
    same factor τ_div / τ_div(Table 1); the thresholds used are stored in the map (``meta.json``, ``calibrated``).
    """

    name = "ours"
    uses_ff3d = True
    stochastic = True
    keeps_images = True
    map_type = TopoMap
    config_sections = ("map", "filter", "references", "appearance", "alignment")
    summary_keys = ("metric_failed",)
    default_conf: dict[str, Any] = {"rotation": None, "calibrate": None}

    def __init__(self, rotation: str | None = None, calibrate: float | None = None) -> None:
        if calibrate is not None and not 0.0 < float(calibrate) <= 1.0:
            raise ValueError(f"method.calibrate={calibrate!r}: expected a fraction of the map in (0, 1]")
        self.rotation = rotation
        self.calibrate = None if calibrate is None else float(calibrate)

    # ------------------------------------------------------------------------------------- offline
    def build_map(self, map_sequences, map_descriptors, context: MethodContext) -> TopoMap:
        """``sec:description:map``: places, place models, representatives, resized JPEG images."""
        cfg = context.config
        frames = [f for s in map_sequences for f in s.frames]
        Ks = [s.intrinsics for s in map_sequences for _ in s.frames]
        poses = np.array([f.pose for f in frames])
        desc = np.asarray(map_descriptors, np.float32)
        mc = cfg["map"]
        labels = cluster_places(poses, mc["min_cluster_size"], mc["min_samples"])
        places = place_models(poses, desc, labels, regularizer=cfg["filter"]["pose_regularizer"],
                              density=cfg["appearance"]["density"])
        size = context.ff3d.input_size if context.ff3d is not None else None
        tau, calibrated = mc["tau_diversity"], None
        if self.calibrate is not None:
            tau = calibrate_diversity(desc, labels, self.calibrate, mc["min_representatives"])
            scale = tau / mc["tau_diversity"]
            rc = cfg["references"]
            calibrated = {"fraction": self.calibrate, "scale": scale, "tau_diversity": tau,
                          "d_min": rc["d_min"] * scale, "d_max": min(2.0, rc["d_max"] * scale)}
        rep_idx, rep_place = [], []
        for j, members in enumerate(place_members(labels, places.n_places)):
            sel = select_representatives(desc[members], tau, mc["min_representatives"])
            rep_idx += members[sel].tolist()
            rep_place += [j] * len(sel)
        rep_idx_a = np.array(rep_idx, np.int64)
        images, rep_K = [], []
        for i in rep_idx:
            img = frames[i].load_image()
            img2, K2 = resize_with_intrinsics(img, Ks[i], size or (img.shape[1], img.shape[0]))
            images.append(encode_jpeg(img2, mc["jpeg_quality"]))
            rep_K.append(K2)
        K_arr = np.array(rep_K) if all(k is not None for k in rep_K) and rep_K else None
        return TopoMap(places, np.array(rep_place, np.int64), poses[rep_idx_a], desc[rep_idx_a], K_arr, rep_idx_a,
                       images=images, meta={"input_size": list(size) if size else None,
                                            "n_map_frames": len(frames),
                                            **({"calibrated": calibrated} if calibrated else {})})

    # -------------------------------------------------------------------------------------- online
    def _metric_observation(self, m: TopoMap, cand_places: np.ndarray, q: QueryFrame, q_img: np.ndarray,
                            q_K: np.ndarray | None, context: MethodContext, diag: dict[str, Any]):
        """References (``alg:reference_selection``) + FF3D (``eq:metric_model_call``) + Sim(2) alignment
        (:func:`~topobench.localization.metric.metric_observation`; at least 2 references)."""
        cfg = context.config
        rc = cfg["references"]
        lim = m.meta.get("calibrated") or rc
        with context.timer("references"):
            cands = m.reps_of(cand_places)
            sel = pf.select_references(m.unit_desc(cands), q.descriptor, rc["k"], lim["d_min"], lim["d_max"], unit=True)
            refs = cands[sel]
        with context.timer("decode"):   # lazy: decoded only if the FF3D model is called (not on a cache hit)
            ref_imgs = [m.lazy_image(int(r)) for r in refs]
        diag["n_candidates"] = len(cands)
        al = metric_observation(context, q_img, q_K, refs, ref_imgs, m.rep_pose, m.rep_K,
                                rotation=self.rotation_mode(cfg), diag=diag,
                                reference_ids=m.rep_index[refs].tolist(), min_references=2)
        if al is None:
            return None, refs
        diag["x_g"] = al.pose.round(4).tolist()
        return al.pose, refs

    def _appearance(self, m: TopoMap, q: QueryFrame) -> np.ndarray:
        """``log P(d_t^q | C_j)`` for every place (``eq:app_lik``)."""
        return appearance_loglik(q.descriptor, m.places)

    def rotation_mode(self, cfg) -> str:
        """The preset's rotation, else ``alignment.rotation``; ``auto`` is the paper's positions-only Sim(2)."""
        mode = self.rotation or cfg["alignment"]["rotation"]
        return "positions" if mode == "auto" else mode

    def localize(self, deployable_map: DeployableMap, query_stream: Iterable[QueryFrame],
                 context: MethodContext) -> Iterator[Estimate]:
        m: TopoMap = deployable_map  # type: ignore[assignment]
        ff3d = require_ff3d(context, "ours")
        cfg = context.config
        fc = cfg["filter"]
        rng = context.rng
        n_p = int(fc["n_particles"])
        sigma = np.asarray(context.dataset.motion_noise, float) * np.sqrt(context.dataset.query_stride)
        sigma_init = sigma * fc["init_noise_factor"]
        cell = fc["mode_cell"] * context.dataset.tolerances[0]
        size = ff3d.input_size
        x = w = c = None
        for t, q in enumerate(query_stream):
            diag: dict[str, Any] = {}
            with context.timer("decode"):
                q_img, q_K = resize_lazy(query_image(q), q.intrinsics, size)
            with context.timer("filter"):
                app_place = self._appearance(m, q)
            if t == 0:
                # hybrid initialisation (sec:description:particle_initialization)
                with context.timer("references"):
                    J0 = pf.vpr_candidates(app_place, fc["tau_vpr"])
                x_g, refs = self._metric_observation(m, J0, q, q_img, q_K, context, diag)
                with context.timer("filter"):
                    n_v = n_p if x_g is None else int(round(fc["beta"] * n_p))
                    if len(refs) == 0:
                        refs = m.reps_of(J0[:1])
                    sims = np.maximum(m.rep_desc[refs].astype(np.float64) @ np.asarray(q.descriptor, np.float64), 0)
                    pi = sims / sims.sum() if sims.sum() > 0 else np.full(len(refs), 1.0 / len(refs))
                    parts = [pf.sample_around(m.rep_pose[refs], pf.allocate_counts(pi, n_v), sigma_init, rng)]
                    if x_g is not None:
                        parts.append(pf.sample_around(x_g[None], np.array([n_p - n_v]), sigma_init, rng))
                    x = np.concatenate(parts)
                    w = np.full(n_p, 1.0 / n_p)
                    c = pf.assign_places(x, m.places)
                diag.update(n_candidate_places=len(J0), candidate_places=J0.tolist())
            else:
                with context.timer("filter"):
                    x = pf.propagate(x, q.odometry, sigma, rng)
                    c = pf.assign_places(x, m.places)
                with context.timer("references"):
                    belief = pf.place_belief(c, w, m.places.n_places)
                    J = pf.candidate_places(belief, fc["tau_cl"])
                diag.update(n_candidate_places=len(J), candidate_places=J.tolist())
                x_g, _ = self._metric_observation(m, J, q, q_img, q_K, context, diag)
                with context.timer("filter"):
                    l_app = app_place[c]
                    l_met = None if x_g is None else pf.metric_loglik(x, x_g, fc["sigma_g"])
                    w = pf.update_weights(w, pf.fuse_logliks(l_app, l_met, fc["alpha"]))
            with context.timer("filter"):
                pose, place, _ = pf.dominant_mode(x, w, c, cell=cell, scope=fc["mode"])
                n_eff = pf.effective_sample_size(w)
                resampled = n_eff < fc["resample_fraction"] * n_p
                if resampled:
                    idx = pf.multinomial_resample(w, rng)
                    x, c, w = x[idx], c[idx], np.full(n_p, 1.0 / n_p)
            diag.update(n_eff=round(n_eff, 2), resampled=bool(resampled), place=place,
                        metric_failed=int(diag.get("metric_status") != "ok"))
            yield Estimate(q.index, pose, diag)
