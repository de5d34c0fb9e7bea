"""Traversals, odometry and image generation of the synthetic worlds, into the content-keyed cache.

The world, its traversals and its images are a deterministic function of :class:`WorldConfig`; the
generated files are written once (atomically) and reused. Odometry errors follow a wheel-odometry-like
model — per-traversal scale error and heading bias plus heavy-tailed (Laplace) noise — that deliberately
differs from the Gaussian the filters assume.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from topobench.datasets.synthetic.lineage import SAME_PIXELS
from topobench.datasets.synthetic.renderer import Camera, render
from topobench.datasets.synthetic.world import GENERATOR_VERSION, INDOOR, OUTDOOR, build_world
from topobench.geometry import se2
from topobench.harness.specs import default_cache_dir, key_of

__all__ = ["WorldConfig", "Traversal", "make_traversals", "generate", "PRESETS"]


@dataclass(frozen=True)
class WorldConfig:
    """Everything that determines a synthetic world and its traversals."""

    kind: str = "indoor"
    seed: int = 0
    width: int = 320
    height: int = 240
    hfov_deg: float = 70.0
    map_traversals: int = 3
    map_spacing: float = 0.20          # metres between map frames at full speed
    query_spacing: float = 0.125       # metres between query frames
    rate_hz: float = 5.0
    route_fraction: float = 1.0        # use the first fraction of the route (smaller worlds for tests)
    map_offsets: tuple[float, ...] = (-0.25, 0.0, 0.25)
    query_offsets: tuple[float, ...] = (0.12, -0.15, 0.05)
    wiggle: float = 0.10               # lateral wiggle amplitude [m]
    yaw_wiggle_deg: float = 3.0
    conditions: tuple[str, ...] = ("night", "sunny", "blinds")
    odometry_noise: tuple[float, float, float] = (0.004, 0.002, 0.004)  # Laplace scales (x, y, θ) per frame
    odometry_scale_error: float = 0.03
    odometry_heading_bias: float = 0.01  # rad per metre travelled
    smoothing: float = 0.6             # corner rounding [m]
    # Map traversals are stop-and-go (a mapping robot pauses: a density mode of the map per stop, which is what
    # lets HDBSCAN find places); query traversals drive through at constant speed.
    stop_period: float = 3.0           # metres between stops
    stop_length: float = 0.4           # metres of slow motion around each stop
    stop_speed: float = 0.04           # speed factor there

    @property
    def layout(self) -> dict:
        return INDOOR if self.kind == "indoor" else OUTDOOR

    @property
    def fingerprint(self) -> str:
        """Content key of the world: generator version, these parameters, the layout and the source code of
        the world, renderer and generator (any change to how pixels are made makes a new world)."""
        return key_of("synthetic-world", GENERATOR_VERSION, asdict(self), self.layout, _source_hash())[:16]


def _code_of(path: Path) -> str:
    """The module's code without comments, formatting or docstrings (its AST), so that only a change to
    what the code does makes a new world."""
    import ast

    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if isinstance(body, list) and body and isinstance(body[0], ast.Expr) and \
                isinstance(getattr(body[0], "value", None), ast.Constant) and isinstance(body[0].value.value, str):
            node.body = body[1:] or [ast.Pass()]
    return ast.dump(tree)


def _code_hash(path: Path) -> str:
    """The sha256 of the module's code (:func:`_code_of`), or that of the earlier code it is declared to make
    the same pixels as (:data:`~topobench.datasets.synthetic.lineage.SAME_PIXELS`)."""
    h = hashlib.sha256(_code_of(path).encode()).hexdigest()
    return SAME_PIXELS.get(h, h)


def _source_hash() -> str:
    here = Path(__file__).resolve().parent
    return key_of([_code_hash(here / f) for f in ("world.py", "renderer.py", "generator.py")])


PRESETS: dict[str, WorldConfig] = {
    "indoor": WorldConfig(),
    "outdoor": WorldConfig(kind="outdoor", map_spacing=2.0, query_spacing=1.25, rate_hz=8.0,
                           map_offsets=(-1.0, 0.0, 1.0), query_offsets=(0.6, -0.8, 0.3), wiggle=0.6,
                           odometry_noise=(0.04, 0.02, 0.004), odometry_heading_bias=0.002, smoothing=4.0,
                           stop_period=30.0, stop_length=4.0),
}


@dataclass
class Traversal:
    name: str
    condition: str
    poses: NDArray[np.float64]
    timestamps: NDArray[np.float64]
    odometry: NDArray[np.float64]        # noisy increments (first = identity)
    odometry_true: NDArray[np.float64]   # noise-free increments
    extra: dict = field(default_factory=dict)


def _smooth_path(path: NDArray[np.float64], step: float, sigma: float, fraction: float) -> NDArray[np.float64]:
    seg = np.diff(path, axis=0)
    lens = np.linalg.norm(seg, axis=1)
    cum = np.concatenate([[0], np.cumsum(lens)])
    s = np.arange(0, cum[-1] * fraction + 1e-9, step)
    i = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg) - 1)
    pts = path[i] + seg[i] * ((s - cum[i]) / lens[i])[:, None]
    k = max(1, int(3 * sigma / step))
    w = np.exp(-0.5 * (np.arange(-k, k + 1) * step / sigma) ** 2)
    w /= w.sum()
    padded = np.pad(pts, ((k, k), (0, 0)), mode="edge")
    return np.stack([np.convolve(padded[:, j], w, mode="valid") for j in range(2)], axis=1)


def _traversal(cfg: WorldConfig, name: str, condition: str, offset: float, spacing: float,
               rng: np.random.Generator, stops: bool) -> Traversal:
    base = np.asarray(cfg.layout["path"], dtype=np.float64)
    fine_step = spacing / 4
    pts = _smooth_path(base, fine_step, cfg.smoothing, cfg.route_fraction)
    tang = np.gradient(pts, axis=0)
    tang /= np.linalg.norm(tang, axis=1, keepdims=True)
    normal = np.stack([-tang[:, 1], tang[:, 0]], axis=1)
    s = np.arange(len(pts)) * fine_step
    phase, period = rng.uniform(0, 2 * np.pi), rng.uniform(6, 12) * (1 if cfg.kind == "indoor" else 8)
    lateral = offset + cfg.wiggle * np.sin(2 * np.pi * s / period + phase)
    p = pts + normal * lateral[:, None]
    # arc length of the offset path, frames at (slightly varying) spacing
    d = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    # stop-and-go speed profile (×stop_speed over stop_length around every stop): the frame density has a
    # mode at each stop, as a real robot's map has where it pauses, turns or slows down
    targets, cur = [], 0.0
    while cur <= d[-1]:
        targets.append(cur)
        to_stop = abs((cur + cfg.stop_period / 2) % cfg.stop_period - cfg.stop_period / 2)
        speed = cfg.stop_speed if stops and to_stop < cfg.stop_length / 2 else 1.0
        cur += spacing * speed * (1.0 + rng.uniform(-0.05, 0.05))
    targets = np.array(targets)
    xy = np.stack([np.interp(targets, d, p[:, j]) for j in range(2)], axis=1)
    heading_path = np.unwrap(np.arctan2(np.gradient(p[:, 1]), np.gradient(p[:, 0])))
    yaw = np.interp(targets, d, heading_path)
    yaw_phase = rng.uniform(0, 2 * np.pi)
    yaw = yaw + np.radians(cfg.yaw_wiggle_deg) * np.sin(targets / (spacing * 25) + yaw_phase)
    poses = np.concatenate([xy, se2.wrap(yaw)[:, None]], axis=1)
    true = np.zeros_like(poses)
    true[1:] = se2.between(poses[:-1], poses[1:])
    # odometry error model: scale, heading bias, heavy-tailed noise (not the filter's Gaussian)
    scale = 1.0 + cfg.odometry_scale_error * rng.choice([-1.0, 1.0]) * rng.uniform(0.5, 1.0)
    yaw_scale = 1.0 + rng.uniform(-0.03, 0.03)
    bias = cfg.odometry_heading_bias * rng.uniform(-1.0, 1.0)
    noise = rng.laplace(0.0, 1.0, size=true.shape) * np.asarray(cfg.odometry_noise)
    odo = np.zeros_like(true)
    odo[1:, 0] = true[1:, 0] * scale + noise[1:, 0]
    odo[1:, 1] = true[1:, 1] + noise[1:, 1]
    odo[1:, 2] = true[1:, 2] * yaw_scale + bias * np.abs(true[1:, 0]) + noise[1:, 2]
    ts = np.arange(len(poses)) / cfg.rate_hz
    return Traversal(name, condition, poses, ts, odo, true,
                     {"offset": offset, "odometry_scale": scale, "heading_bias_rad_per_m": bias})


def make_traversals(cfg: WorldConfig) -> list[Traversal]:
    """The map traversals (base condition) and one query traversal per changed condition."""
    rng = np.random.default_rng([cfg.seed, 1234])
    out = [_traversal(cfg, f"map{i + 1}", "base", cfg.map_offsets[i % len(cfg.map_offsets)], cfg.map_spacing, rng,
                      True) for i in range(cfg.map_traversals)]
    for j, cond in enumerate(cfg.conditions):
        out.append(_traversal(cfg, cond, cond, cfg.query_offsets[j % len(cfg.query_offsets)], cfg.query_spacing, rng,
                              False))
    return out


_WORKER: dict = {}


def _init_worker(cfg_json: str) -> None:
    cfg = WorldConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in json.loads(cfg_json).items()})
    _WORKER["cfg"] = cfg
    _WORKER["world"] = build_world(cfg.layout, cfg.seed)
    _WORKER["cam"] = Camera(cfg.width, cfg.height, cfg.hfov_deg)


def _render_chunk(job: tuple[str, str, int, list[tuple[int, list[float]]], str]) -> list[tuple[str, str]]:
    """Render, encode and write a chunk of frames; returns (relative file, sha256 of its bytes)."""
    root, seq, seq_id, frames, condition = job
    cfg, world, cam = _WORKER["cfg"], _WORKER["world"], _WORKER["cam"]
    files = []
    for idx, pose in frames:
        rng = np.random.default_rng([cfg.seed, seq_id, idx, 99])
        img = render(world, np.asarray(pose), condition, cam, rng)
        rel = f"{seq}/{idx:06d}.png"
        ok, buf = cv2.imencode(".png", cv2.cvtColor(img, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_PNG_COMPRESSION, 3])
        data = buf.tobytes()
        with open(os.path.join(root, rel), "wb") as fh:
            fh.write(data)
        files.append((rel, hashlib.sha256(data).hexdigest()))
    return files


def _cfg_json(cfg: WorldConfig) -> str:
    return json.dumps(asdict(cfg))


def generate(cfg: WorldConfig, root: Path | None = None, *, workers: int | None = None,
             progress=None) -> Path:
    """Generate (or find) the world's images and manifest; returns its directory."""
    root = Path(root) if root is not None else default_cache_dir() / "worlds"
    final = root / f"{cfg.kind}-{cfg.fingerprint}"
    if (final / "manifest.json").exists():
        return final
    root.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".tmp-world-", dir=root))
    t0 = time.perf_counter()
    try:
        trav = make_traversals(cfg)
        jobs = []
        for sid, t in enumerate(trav):
            (tmp / t.name).mkdir()
            frames = [(i, t.poses[i].tolist()) for i in range(len(t.poses))]
            for k in range(0, len(frames), 40):
                jobs.append((str(tmp), t.name, sid, frames[k:k + 40], t.condition))
        n_workers = workers or min(os.cpu_count() or 1, 4)
        total, done = sum(len(j[3]) for j in jobs), 0
        hashes: dict[str, str] = {}
        if n_workers > 1:
            with ProcessPoolExecutor(n_workers, initializer=_init_worker, initargs=(_cfg_json(cfg),)) as ex:
                for files in ex.map(_render_chunk, jobs):
                    hashes.update(files)
                    done += len(files)
                    if progress:
                        progress(f"rendering synthetic-{cfg.kind}", done, total)
        else:
            _init_worker(_cfg_json(cfg))
            for job in jobs:
                files = _render_chunk(job)
                hashes.update(files)
                done += len(files)
                if progress:
                    progress(f"rendering synthetic-{cfg.kind}", done, total)
        world = build_world(cfg.layout, cfg.seed)
        cam = Camera(cfg.width, cfg.height, cfg.hfov_deg)
        manifest = {
            "generator_version": GENERATOR_VERSION, "fingerprint": cfg.fingerprint, "config": asdict(cfg),
            "intrinsics": cam.K.tolist(), "aliasing": world.aliasing,
            "generation_s": time.perf_counter() - t0,
            "sequences": [{"name": t.name, "condition": t.condition, "extra": t.extra,
                           "frames": [{"index": i, "timestamp": float(t.timestamps[i]), "file": f"{t.name}/{i:06d}.png",
                                       "pose": t.poses[i].tolist(), "odometry": t.odometry[i].tolist(),
                                       "odometry_true": t.odometry_true[i].tolist()}
                                      for i in range(len(t.poses))]} for t in trav],
        }
        manifest["content_sha256"] = key_of([hashes[f["file"]] for s in manifest["sequences"] for f in s["frames"]])
        (tmp / "manifest.json").write_text(json.dumps(manifest, indent=1))
        try:
            os.replace(tmp, final)
        except OSError:  # another process finished the same world first
            shutil.rmtree(tmp, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return final


def config_from(kind: str, **overrides) -> WorldConfig:
    base = PRESETS[kind]
    fixed = {k: tuple(v) if isinstance(v, list) else v for k, v in overrides.items()}
    return replace(base, **fixed)
