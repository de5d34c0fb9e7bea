"""Record the real-map fixture of the filter benchmarks and of the identical-estimates test.

Runs ``ours`` (default descriptor, FF3D and dataset: effnet-gem, opencv-sfm, synthetic-indoor) on one query
and seed through the normal runner, and records what its filter consumed: the deployable map's place models
and representatives, and per query frame the odometry, ``log P(d_t | C_j)`` for every place, the metric
observation ``x̂^g`` (NaN when it failed) and the references of the first frame; the query descriptors of the
first ``--descriptors`` frames (for the reference-selection and appearance benchmarks); and the run's own
estimates (``frames.csv``), which :func:`topobench.harness.studies.replay.replay` must reproduce bit for bit.

No model weights and no image is stored: the file holds arrays derived from the embedded synthetic world,
a few hundred KiB. Usage (the world, descriptors and map come from the cache; a cold cache builds them)::

    python scripts/record_filter_fixture.py --query night --seed 0 \
        --cache-dir ~/.cache/topobench -o benchmarks/data/synthetic_indoor_filter.npz
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd

from topobench.harness.running.runner import RunSpec, execute_run, map_dir_of
from topobench.harness.store.cache import Cache
from topobench.plugins.methods.ours import Ours, TopoMap


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dataset", default="synthetic-indoor")
    ap.add_argument("--descriptor", default="effnet-gem")
    ap.add_argument("--ff3d", default="opencv-sfm")
    ap.add_argument("--query", default="night")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--descriptors", type=int, default=8, help="query descriptors kept (first frames)")
    ap.add_argument("--cache-dir", default=None)
    ap.add_argument("-o", "--output", default="benchmarks/data/synthetic_indoor_filter.npz")
    args = ap.parse_args()

    cache = Cache(Path(args.cache_dir).expanduser() if args.cache_dir else None)
    spec = RunSpec("ours", args.descriptor, args.ff3d, args.dataset, args.query, args.seed)
    rec: dict[str, list] = {"odometry": [], "app": [], "x_g": [], "desc": [], "refs0": []}
    orig_obs, orig_app = Ours._metric_observation, Ours._appearance

    def appearance(self, m, q):
        out = orig_app(self, m, q)
        rec["odometry"].append(np.asarray(q.odometry, np.float64))
        rec["app"].append(out)
        rec["desc"].append(np.asarray(q.descriptor, np.float32))
        return out

    def observation(self, m, cand_places, q, q_img, q_K, context, diag):
        x_g, refs = orig_obs(self, m, cand_places, q, q_img, q_K, context, diag)
        rec["x_g"].append(np.full(3, np.nan) if x_g is None else np.asarray(x_g, np.float64))
        if len(rec["x_g"]) == 1:
            rec["refs0"] = np.asarray(refs, np.int64)
        return x_g, refs

    Ours._metric_observation, Ours._appearance = observation, appearance
    try:
        with tempfile.TemporaryDirectory() as tmp:
            result = execute_run(spec, out_dir=Path(tmp), cache=cache, rerun=True)
            frames = result.frames
            m = TopoMap.load(map_dir_of(spec, cache))
    finally:
        Ours._metric_observation, Ours._appearance = orig_obs, orig_app
    cfg = result.run["config"]["core"]
    p = m.places
    n_desc = min(args.descriptors, len(rec["desc"]))
    meta = {"dataset": args.dataset, "descriptor": args.descriptor, "ff3d": args.ff3d, "query": args.query,
            "seed": args.seed, "filter": cfg["filter"], "references": cfg["references"], "map": m.meta,
            "n_frames": len(rec["odometry"]), "n_descriptors": n_desc, "auc": result.metrics["auc"]}
    from topobench.harness.host.registry import get_registry
    from topobench.harness.running.runner import bound_dataset

    ds = bound_dataset(get_registry().get("dataset", args.dataset), {})
    arrays = {
        "mu_p": p.mu_p, "cov_p": p.cov_p, "mu_d": p.mu_d, "sigma2_d": p.sigma2_d, "counts": p.counts,
        "rep_place": m.rep_place, "rep_pose": m.rep_pose, "rep_desc": m.rep_desc,
        "odometry": np.stack(rec["odometry"]), "app": np.stack(rec["app"]), "x_g": np.stack(rec["x_g"]),
        "refs0": rec["refs0"], "desc": np.stack(rec["desc"][:n_desc]),
        "motion_noise": np.asarray(ds.motion_noise, float), "query_stride": np.int64(ds.query_stride),
        "tolerance_r": np.float64(ds.tolerances[0]),
        "estimates": frames[["x", "y", "yaw"]].to_numpy(np.float64),
        "meta": np.frombuffer(json.dumps(meta, default=str).encode(), np.uint8),
    }
    out = Path(args.output)
    out.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(out, **arrays)
    failed = int(np.isnan(arrays["x_g"][:, 0]).sum())
    print(f"{out}: {out.stat().st_size / 1024:.0f} KiB; {len(rec['odometry'])} frames ({failed} failed metric "
          f"observations), {p.n_places} places, {len(m.rep_place)} representatives, AUC {result.metrics['auc']:.3f}")
    assert isinstance(frames, pd.DataFrame)


if __name__ == "__main__":
    main()
