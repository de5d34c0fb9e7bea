"""A recorded real-map filter stream and its replay through ``ours``' own online loop.

The fixture (``benchmarks/data/synthetic_indoor_filter.npz``, written by ``scripts/record_filter_fixture.py``)
holds the synthetic-indoor deployable map's place models and representatives and, per query frame, what
``ours``' filter consumed: odometry, ``log P(d_t | C_j)``, the metric observation ``x̂^g`` (NaN where it
failed) and the first frame's references, plus the run's own estimates. :func:`replay` drives
:meth:`topobench.plugins.methods.ours.Ours.localize` itself with the FF3D stage replaced by the recording, so
the filter (``sec:description:localization``) runs exactly as in a run: with the recorded seed it reproduces
the run's estimates bit for bit, and its ``filter`` stage timer is the latency of
``fig:particle_count_tradeoff``. No image and no weights are involved.
"""

from __future__ import annotations

import functools
import json
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from topobench.localization.topomap import PlaceModels, appearance_loglik

__all__ = ["FilterFixture", "default_fixture_path", "replay", "ReplayResult"]

_INPUT_SIZE = (32, 24)  # the replayed query image (never looked at; its size needs no resize)


def default_fixture_path() -> Path:
    """The committed fixture (``benchmarks/data/synthetic_indoor_filter.npz`` of the source tree)."""
    return Path(__file__).resolve().parents[3] / "benchmarks" / "data" / "synthetic_indoor_filter.npz"


@dataclass
class FilterFixture:
    """A deployable map's place models and representatives and a recorded query stream (see the module)."""

    places: PlaceModels
    rep_place: NDArray[np.int64]
    rep_pose: NDArray[np.float64]
    rep_desc: NDArray[np.float32]
    odometry: NDArray[np.float64]      # (T, 3)
    app: NDArray[np.float64]           # (T, M) log P(d_t | C_j)
    x_g: NDArray[np.float64]           # (T, 3), NaN rows: failed metric observation
    refs0: NDArray[np.int64]           # references of the first frame
    desc: NDArray[np.float32]          # (T', 512) query descriptors of the first T' frames
    motion_noise: NDArray[np.float64]
    query_stride: int
    tolerance_r: float
    estimates: NDArray[np.float64]     # (T, 3) the recorded run's estimates (frames.csv x, y, yaw)
    meta: dict[str, Any]

    @classmethod
    def load(cls, path: Path | str | None = None) -> "FilterFixture":
        with np.load(Path(path) if path else default_fixture_path(), allow_pickle=False) as z:
            a = {k: z[k] for k in z.files}
        meta = json.loads(bytes(a["meta"]).decode())
        places = PlaceModels(a["mu_p"], a["cov_p"], a["mu_d"], a["sigma2_d"], a["counts"],
                             meta.get("map", {}).get("density", "distance1d"))
        return cls(places, a["rep_place"], a["rep_pose"], a["rep_desc"], a["odometry"], a["app"], a["x_g"],
                   a["refs0"], a["desc"], a["motion_noise"], int(a["query_stride"]), float(a["tolerance_r"]),
                   a["estimates"], meta)

    @property
    def n_frames(self) -> int:
        return len(self.odometry)

    def config(self, n_particles: int | None = None) -> dict[str, Any]:
        """The recorded run's core configuration (``--set filter.n_particles`` style override)."""
        f = dict(self.meta["filter"])
        if n_particles is not None:
            f["n_particles"] = int(n_particles)
        return {"filter": f, "references": dict(self.meta["references"]), "alignment": {"rotation": "positions",
                                                                                         "inlier_sigmas": 2.5}}

    def topomap(self, map_type: Any = None):
        """The recorded map as ``map_type`` (default: ``ours``' :attr:`~topobench.harness.specs.Method.map_type`,
        the topometric map)."""
        map_type = map_type if map_type is not None else _builtin_registry().get("method", "ours").load().map_type
        return map_type(self.places, self.rep_place, self.rep_pose, self.rep_desc, None,
                       np.arange(len(self.rep_place)), images=[], meta=dict(self.meta.get("map", {})))


@functools.cache
def _builtin_registry() -> Any:
    """The built-in plugin's registry, without entry points (a broken third-party plugin does not concern a
    replay of ``ours``), built once per process."""
    from topobench.harness.host.registry import build_registry

    return build_registry(entry_points=False)


@dataclass
class ReplayResult:
    estimates: NDArray[np.float64]     # (T, 3)
    filter_s: NDArray[np.float64]      # (T,) the "filter" stage time of every frame
    diagnostics: list[dict[str, Any]]


def replay(fx: FilterFixture, *, n_particles: int | None = None, seed: int | None = None,
           appearance: bool = False) -> ReplayResult:
    """Run ``ours``' online loop on the recorded stream (see the module docstring).

    ``appearance``: also evaluate ``log P(d_t | C_j)`` from a stored query descriptor inside the filter timer
    (the cost a run pays; the recorded values are still the ones used, so the estimates do not change).
    """
    from topobench.harness.running.timing import StageTimer
    from topobench.harness.specs import MethodContext, QueryFrame

    method = _builtin_registry().create("method", "ours")
    m = fx.topomap(method.map_type)
    t_now = {"t": 0}

    def observation(_m, cand_places, q, q_img, q_K, context, diag):
        x_g = fx.x_g[t_now["t"]]
        refs = fx.refs0 if t_now["t"] == 0 else np.zeros(0, np.int64)
        diag["metric_status"] = "ok" if np.isfinite(x_g).all() else "recorded failure"
        return (x_g.copy() if np.isfinite(x_g).all() else None), refs

    def app(_m, q):
        if appearance:
            appearance_loglik(fx.desc[t_now["t"] % len(fx.desc)], fx.places)
        return fx.app[t_now["t"]]

    method._metric_observation = observation  # type: ignore[method-assign]
    method._appearance = app  # type: ignore[method-assign]
    image = np.zeros((_INPUT_SIZE[1], _INPUT_SIZE[0], 3), np.uint8)
    dataset = SimpleNamespace(motion_noise=tuple(fx.motion_noise), query_stride=fx.query_stride,
                              tolerances=(fx.tolerance_r, 5.0))
    timer = StageTimer()
    ctx = MethodContext(descriptor=None, ff3d=SimpleNamespace(input_size=_INPUT_SIZE),  # type: ignore[arg-type]
                        rng=np.random.default_rng(fx.meta["seed"] if seed is None else seed),
                        config=fx.config(n_particles), cache=None, timer=timer, dataset=dataset)  # type: ignore[arg-type]

    def stream():
        for t in range(fx.n_frames):
            t_now["t"] = t
            yield QueryFrame(t, float(t), image, fx.odometry[t], None, fx.desc[t] if t < len(fx.desc) else None)

    est, times, diags = [], [], []
    timer.new_frame()
    for e in method.localize(m, stream(), ctx):
        times.append(timer.new_frame().get("filter", 0.0))
        est.append(e.pose)
        diags.append(e.diagnostics)
    return ReplayResult(np.asarray(est, np.float64), np.asarray(times), diags)
