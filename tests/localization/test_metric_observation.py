"""The per-frame metric step that ``ours`` and ``vpr-ff3d`` share (:func:`metric_observation`): what it writes to
the frame's diagnostics, in which order, for an FF3D failure, exact FF3D poses and too few references."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from topobench.geometry import se2
from topobench.harness.running.timing import StageTimer
from topobench.harness.specs import FF3DFailure
from topobench.localization.metric import metric_observation, require_ff3d

#: map poses (x, y, yaw) of five map images and the query's true pose
MAP_POSES = np.array([[0.0, 0.0, 0.0], [2.0, 0.5, 0.3], [1.0, 3.0, -0.4], [-1.5, 1.0, 1.2], [4.0, -2.0, 2.5]])
QUERY = np.array([1.2, 0.8, 0.6])
MAP_K = np.stack([np.diag([100.0 + i, 100.0 + i, 1.0]) for i in range(len(MAP_POSES))])
QUERY_K = np.diag([50.0, 50.0, 1.0])


def _c2w(planar: np.ndarray, scale: float) -> np.ndarray:
    """Camera-to-world (OpenCV axes) of planar poses given in the query's chart, the positions divided by
    ``scale`` (FF3D's arbitrary scale): position (z, −x), forward axis (−sin yaw, 0, cos yaw)."""
    T = np.tile(np.eye(4), (len(planar), 1, 1))
    for i, (px, py, yaw) in enumerate(planar):
        c, s = np.cos(-yaw), np.sin(-yaw)
        T[i, :3, :3] = [[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]
        T[i, :3, 3] = [-py / scale, 0.0, px / scale]
    return T


class ExactFF3D:
    """Returns the exact poses of the query and the references, in the query's frame at scale 1/3."""

    accepts_lazy_images = True

    def __init__(self, refs: np.ndarray) -> None:
        self.refs, self.calls = refs, []

    def infer(self, images, intrinsics):
        self.calls.append((len(images), intrinsics))
        rel = se2.between(QUERY[None], np.concatenate([QUERY[None], MAP_POSES[self.refs]]))
        return _c2w(rel, 3.0)


class FailingFF3D:
    accepts_lazy_images = True

    def __init__(self) -> None:
        self.calls = 0

    def infer(self, images, intrinsics):
        self.calls += 1
        raise FF3DFailure("no poses")


def _context(ff3d):
    return SimpleNamespace(ff3d=ff3d, config={"alignment": {"inlier_sigmas": 3.0, "prior_scale": 0.05}},
                           timer=StageTimer())


def _images(n: int) -> list[np.ndarray]:
    return [np.zeros((4, 4, 3), np.uint8) for _ in range(n)]


@pytest.mark.parametrize("rotation", ["positions", "headings", "joint"])
def test_exact_poses_give_the_true_pose_and_an_ok_status(rotation):
    refs = np.array([1, 2, 4])
    ff3d = ExactFF3D(refs)
    ctx = _context(ff3d)
    diag: dict = {"before": 1}
    al = metric_observation(ctx, _images(1)[0], QUERY_K, refs, _images(3), MAP_POSES, MAP_K, rotation=rotation,
                            diag=diag)
    assert al is not None
    np.testing.assert_allclose(al.pose[:2], QUERY[:2], atol=1e-9)
    assert abs(se2.wrap(al.pose[2] - QUERY[2])) < 1e-9
    assert list(diag) == ["before", "references", "n_references", "metric_status", "alignment_inliers",
                          "alignment_residual"]
    assert diag["references"] == [1, 2, 4] and diag["n_references"] == 3
    assert diag["metric_status"] == "ok" and diag["alignment_inliers"] == 3
    assert type(diag["alignment_inliers"]) is int and diag["alignment_residual"] == al.residual
    assert al.residual < 1e-9
    # one call on query + references, the query's intrinsics on top of the references'
    (n_images, K), = ff3d.calls
    assert n_images == 4
    np.testing.assert_array_equal(K, np.concatenate([QUERY_K[None], MAP_K[refs]]))
    assert {"ff3d", "alignment"} <= set(ctx.timer.totals)


def test_intrinsics_are_none_unless_both_are_known():
    refs = np.array([0, 3])
    for q_K, map_K in ((None, MAP_K), (QUERY_K, None)):
        ff3d = ExactFF3D(refs)
        metric_observation(_context(ff3d), _images(1)[0], q_K, refs, _images(2), MAP_POSES, map_K,
                           rotation="positions", diag={})
        assert ff3d.calls[0][1] is None


def test_an_ff3d_failure_is_the_status_and_no_observation():
    ff3d = FailingFF3D()
    diag: dict = {}
    al = metric_observation(_context(ff3d), _images(1)[0], QUERY_K, np.array([4, 0, 2]), _images(3), MAP_POSES,
                            MAP_K, rotation="positions", diag=diag, reference_ids=[40, 0, 20], min_references=2)
    assert al is None and ff3d.calls == 1
    assert diag == {"references": [40, 0, 20], "n_references": 3, "metric_status": "FF3DFailure: no poses"}
    assert list(diag) == ["references", "n_references", "metric_status"]


def test_a_degenerate_alignment_is_the_status():
    """Two references whose FF3D poses coincide: the Sim(2) fit has no scale."""

    class Coincident(ExactFF3D):
        def infer(self, images, intrinsics):
            T = super().infer(images, intrinsics)
            T[2] = T[1]
            return T

    diag: dict = {}
    al = metric_observation(_context(Coincident(np.array([1, 2]))), _images(1)[0], None, np.array([1, 2]),
                            _images(2), MAP_POSES, None, rotation="headings", diag=diag)
    assert al is None
    assert list(diag) == ["references", "n_references", "metric_status"]
    assert diag["metric_status"].startswith("DegenerateAlignment: ")


def test_too_few_references_calls_no_ff3d():
    ff3d = FailingFF3D()
    diag: dict = {}
    al = metric_observation(_context(ff3d), _images(1)[0], QUERY_K, np.array([3]), _images(1), MAP_POSES, MAP_K,
                            rotation="positions", diag=diag, reference_ids=[30], min_references=2)
    assert al is None and ff3d.calls == 0
    assert diag == {"references": [30], "n_references": 1, "metric_status": "too few references"}
    assert list(diag) == ["references", "n_references", "metric_status"]


def test_require_ff3d_names_the_method():
    model = object()
    assert require_ff3d(SimpleNamespace(ff3d=model), "ours") is model
    with pytest.raises(ValueError, match="method 'vpr-ff3d' needs an FF3D model"):
        require_ff3d(SimpleNamespace(ff3d=None), "vpr-ff3d")
