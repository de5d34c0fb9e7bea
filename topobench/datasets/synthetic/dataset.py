"""Dataset plugins ``synthetic-indoor`` (COLD-like) and ``synthetic-outdoor`` (4Seasons/RobotCar-like)."""

from __future__ import annotations

import json
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from topobench.datasets.synthetic.generator import WorldConfig, config_from, generate
from topobench.harness.specs import Dataset, Frame, Sequence

__all__ = ["SyntheticDataset"]

_PROFILES = {
    # tab:experimental_parameters motion-noise profiles and sec:experiments:metrics tolerances
    "indoor": {"tolerances": (0.5, 5.0), "motion_noise": (0.025, 0.010, 0.015)},
    "outdoor": {"tolerances": (5.0, 10.0), "motion_noise": (0.25, 0.10, 0.015)},
}


class SyntheticDataset(Dataset):
    """A rendered world generated into the cache on first use (``bench world preview`` shows it)."""

    default_conf: dict[str, Any] = {"kind": "indoor", "seed": 0, "route_fraction": 1.0, "map_traversals": 3,
                                    "width": 320, "height": 240, "noisy_odometry": True, "root": None}

    def __init__(self, kind: str = "indoor", seed: int = 0, route_fraction: float = 1.0, map_traversals: int = 3,
                 width: int = 320, height: int = 240, noisy_odometry: bool = True, root: str | None = None,
                 progress=None, **overrides: Any) -> None:
        if kind not in _PROFILES:
            raise ValueError(f"unknown synthetic world kind {kind!r}")
        self.kind = kind
        self.name = f"synthetic-{kind}"
        self.config: WorldConfig = config_from(kind, seed=seed, route_fraction=route_fraction,
                                               map_traversals=map_traversals, width=width, height=height,
                                               **overrides)
        self.noisy_odometry = noisy_odometry
        self.tolerances = _PROFILES[kind]["tolerances"]
        self.motion_noise = _PROFILES[kind]["motion_noise"]
        self._root = Path(root) if root else None
        self._progress = progress

    @cached_property
    def directory(self) -> Path:
        from topobench.harness.progress import current

        return generate(self.config, self._root, progress=self._progress or current())

    @cached_property
    def manifest(self) -> dict[str, Any]:
        return json.loads((self.directory / "manifest.json").read_text())

    @cached_property
    def world(self):
        from topobench.datasets.synthetic.world import build_world

        return build_world(self.config.layout, self.config.seed)

    @cached_property
    def _sequences(self) -> dict[str, Sequence]:
        K = np.array(self.manifest["intrinsics"])
        out = {}
        key = "odometry" if self.noisy_odometry else "odometry_true"
        for s in self.manifest["sequences"]:
            frames = [Frame(f["index"], f["timestamp"], self.directory / f["file"], np.array(f["pose"]),
                            np.array(f[key])) for f in s["frames"]]
            out[s["name"]] = Sequence(s["name"], frames, K, s["condition"])
        return out

    def map_sequences(self) -> list[Sequence]:
        return [s for s in self._sequences.values() if s.condition == "base"]

    def query_sequences(self) -> list[Sequence]:
        return [s for s in self._sequences.values() if s.condition != "base"]

    @property
    def aliasing(self) -> list[dict[str, Any]]:
        return self.manifest["aliasing"]

    @property
    def fingerprint(self) -> dict[str, Any]:
        return {"name": self.name, "world": self.config.fingerprint, "noisy_odometry": self.noisy_odometry}
