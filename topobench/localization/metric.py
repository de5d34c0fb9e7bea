"""The metric observation: FF3D poses → planar poses → robust Sim(2) alignment to the references' map poses
(paper ``sec:description:metric_pose_estimation``, ``eq:metric_model_call``; DESIGN §6)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from topobench.geometry import DegenerateAlignment, Sim2, se2, sim2
from topobench.harness.specs import FF3DFailure, FF3DModel, FF3DOutput, MethodContext

__all__ = ["planar_poses", "align_query", "observe", "metric_observation", "require_ff3d", "Alignment",
           "ROTATION_MODES"]

ROTATION_MODES = ("positions", "headings", "joint")


def planar_poses(c2w: NDArray[np.float64]) -> NDArray[np.float64]:
    """Camera-to-world (N, 4, 4), OpenCV axes → SE(2) (N, 3), re-anchored on image 0 (``reference/ff3d.md`` §1).

    Ground plane = x–z plane of camera 0; position ``(z, −x)``, yaw ``atan2(−f_x, f_z)`` of the forward axis
    (chart B: 0 = camera-0 heading, counter-clockwise positive). Never ``(z, x)``: that is a mirror image.
    Rows of non-finite input stay NaN.
    """
    T = np.asarray(c2w, dtype=np.float64)
    if T.ndim != 3 or T.shape[1:] != (4, 4):
        raise ValueError(f"expected (N, 4, 4) poses, got {T.shape}")
    if not np.all(np.isfinite(T[0])):
        raise DegenerateAlignment("the first (query) pose is not finite")
    R0, t0 = T[0, :3, :3], T[0, :3, 3]
    f = np.einsum("ji,nj->ni", R0, T[:, :3, 2])                   # (R0ᵀ R_i)[:, 2]: the forward axis
    rel_t = np.einsum("ji,nj->ni", R0, T[:, :3, 3] - t0)          # R0ᵀ (t_i − t0)
    return np.stack([rel_t[:, 2], -rel_t[:, 0], np.arctan2(-f[:, 0], f[:, 2])], axis=1)


@dataclass
class Alignment:
    """The aligned query pose in the map frame and what the fit saw."""

    pose: NDArray[np.float64]
    transform: Sim2
    inliers: NDArray[np.bool_]
    residual: float      # RMS position residual of the inlier references [m]


def _circmean(a: NDArray[np.float64]) -> float:
    return float(np.arctan2(np.sin(a).mean(), np.cos(a).mean()))


def align_query(est: NDArray[np.float64], map_poses: NDArray[np.float64], *, rotation: str = "positions",
                inlier_sigmas: float = 3.0, prior_scale: float = 0.034,
                rng: np.random.Generator | None = None) -> Alignment:
    """Fit Sim(2) from the references' estimated planar poses ``est[1:]`` to their map poses and apply it to the
    query ``est[0]``.

    The position fit is :func:`~topobench.geometry.sim2.robust_fit` (LMedS from 7 references, below that the
    least-squares fit of the largest set within ``inlier_sigmas · prior_scale`` metres).
    ``rotation``: ``positions`` (the paper: the robust fit of positions only), ``headings`` (rotation
    = circular mean of map yaw − estimated yaw over the position inliers, then scale and translation by least
    squares), ``joint`` (circular mean of both rotations). References with non-finite estimates are ignored.
    """
    if rotation not in ROTATION_MODES:
        raise ValueError(f"alignment rotation must be one of {ROTATION_MODES}, got {rotation!r}")
    est = np.asarray(est, float)
    map_poses = np.asarray(map_poses, float)
    if not np.all(np.isfinite(est[0])):
        raise DegenerateAlignment("the query was not registered")
    ok = np.all(np.isfinite(est[1:]), axis=1)
    if ok.sum() < 2:
        raise DegenerateAlignment(f"{int(ok.sum())} usable references; at least 2 are needed")
    src, dst = est[1:][ok], map_poses[ok]
    t, inl = sim2.robust_fit(src[:, :2], dst[:, :2], prior_scale=prior_scale, inlier_sigmas=inlier_sigmas, rng=rng)
    if rotation != "positions":
        phi_h = _circmean(se2.wrap(dst[inl, 2] - src[inl, 2]))
        phi = phi_h if rotation == "headings" else _circmean(np.array([phi_h, t.rotation]))
        c, s = np.cos(phi), np.sin(phi)
        p = src[inl, :2] @ np.array([[c, s], [-s, c]])            # R(φ) p
        pm, qm = p.mean(0), dst[inl, :2].mean(0)
        den = ((p - pm) ** 2).sum()
        if den < 1e-18:
            raise DegenerateAlignment("reference estimates coincide")
        scale = float(((p - pm) * (dst[inl, :2] - qm)).sum() / den)
        if scale <= 0:
            raise DegenerateAlignment("negative scale: the references' estimates are inconsistent")
        t = Sim2(scale, phi, qm - scale * pm)
    if not (0 < t.scale < np.inf):
        raise DegenerateAlignment("degenerate scale")
    res = t.apply(src[inl, :2]) - dst[inl, :2]
    full = np.zeros(len(ok), bool)
    full[np.nonzero(ok)[0][inl]] = True
    return Alignment(t.apply_pose(est[0]), t, full, float(np.sqrt((res**2).sum(1).mean())))


def observe(ff3d, images: list, intrinsics: NDArray[np.float64] | None,
            ref_map_poses: NDArray[np.float64], *, rotation: str, inlier_sigmas: float, timer,
            prior_scale: float = 0.034) -> Alignment:
    """The metric observation of one step: the FF3D call on query + references (``eq:metric_model_call``),
    planar projection and robust Sim(2) alignment to the references' map poses. Raises ``FF3DFailure`` or
    :class:`DegenerateAlignment` when there is none. ``timer`` times the stages ``ff3d`` and ``alignment``.

    ``images`` are arrays or :class:`~topobench.localization.images.LazyImage`s; the latter are decoded here
    (stage ``decode``) unless ``ff3d`` takes them itself (``accepts_lazy_images``: the runner's FF3D cache,
    which decodes them only when the model is called)."""
    from topobench.localization.images import as_array

    if not getattr(ff3d, "accepts_lazy_images", False):
        with timer("decode"):
            images = [as_array(im) for im in images]
    with timer("ff3d"):
        out = ff3d.infer(images, intrinsics)
    poses = out.poses if isinstance(out, FF3DOutput) else np.asarray(out)
    with timer("alignment"):
        return align_query(planar_poses(poses), ref_map_poses, rotation=rotation, inlier_sigmas=inlier_sigmas,
                           prior_scale=prior_scale)


def require_ff3d(context: MethodContext, method: str) -> FF3DModel:
    """The FF3D model ``g`` of ``eq:metric_model_call`` for a method that needs one (``ours``, ``vpr-ff3d``);
    a ``ValueError`` naming ``method`` when the run has none."""
    if context.ff3d is None:
        raise ValueError(f"method {method!r} needs an FF3D model")
    return context.ff3d


def metric_observation(context: MethodContext, query_image: Any, query_K: NDArray[np.float64] | None,
                       refs: NDArray[np.int64], ref_images: Sequence[Any], map_poses: NDArray[np.float64],
                       map_K: NDArray[np.float64] | None, *, rotation: str, diag: dict[str, Any],
                       reference_ids: list[int] | None = None, min_references: int = 0) -> Alignment | None:
    """One frame's metric observation ``x̂_t^g`` from its selected references ``N_t`` (paper
    ``sec:description:neural_metric``, step (ii) "metric pose estimation",
    ``sec:description:metric_pose_estimation``): the FF3D call on the query and the references
    (``eq:metric_model_call``), planar projection and the robust Sim(2) alignment to the references' map poses
    (:func:`observe`). Returns the alignment, or ``None`` when there is no observation this step (the filter
    then skips the metric term, ``sec:description:particle_update``).

    ``refs`` index ``map_poses`` and ``map_K`` (the map's intrinsics, or ``None``); ``ref_images`` are the
    references' images in the same order (arrays or lazy images). The stacked intrinsics are the query's on top
    of the references' when both are known, else ``None``. ``context`` gives the FF3D model, the timer and
    ``alignment.inlier_sigmas`` and ``alignment.prior_scale``; ``rotation`` is the method's Sim(2) rotation mode.

    ``diag`` gets, in this order: ``references`` (``reference_ids``, default ``refs``), ``n_references``, then
    ``metric_status`` — ``"too few references"`` when there are fewer than ``min_references`` (no FF3D call),
    ``"<exception type>: <message>"`` on :class:`FF3DFailure` or :class:`DegenerateAlignment`, else ``"ok"``
    followed by ``alignment_inliers`` and ``alignment_residual``."""
    diag["references"] = refs.tolist() if reference_ids is None else reference_ids
    diag["n_references"] = len(refs)
    if len(refs) < min_references:
        diag["metric_status"] = "too few references"
        return None
    K = None
    if query_K is not None and map_K is not None:
        K = np.concatenate([np.asarray(query_K)[None], map_K[refs]])
    try:
        conf = context.config["alignment"]
        al = observe(context.ff3d, [query_image, *ref_images], K, map_poses[refs], rotation=rotation,
                     inlier_sigmas=conf["inlier_sigmas"], prior_scale=conf["prior_scale"], timer=context.timer)
    except (FF3DFailure, DegenerateAlignment) as exc:
        diag["metric_status"] = f"{type(exc).__name__}: {exc}"
        return None
    diag["metric_status"] = "ok"
    diag["alignment_inliers"] = int(al.inliers.sum())
    diag["alignment_residual"] = al.residual
    return al
