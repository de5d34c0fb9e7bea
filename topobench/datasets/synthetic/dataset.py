"""Dataset plugins ``synthetic-indoor`` (COLD-like) and ``synthetic-outdoor`` (4Seasons/RobotCar-like)."""

from __future__ import annotations

import json
import os
import shutil
import sys
import tempfile
import time
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from topobench.datasets.synthetic.generator import WorldConfig, config_from, generate
from topobench.harness.errors import UserError
from topobench.harness.specs import ArtifactStore, Dataset, Frame, Sequence, Spec, default_context, key_of

#: a world staging directory (``.tmp-world-*``) untouched this long belongs to a generation that died
STALE_STAGING_S = 30 * 60

__all__ = ["SyntheticDataset"]

_PROFILES = {
    # tab:experimental_parameters motion-noise profiles and sec:experiments:metrics tolerances
    "indoor": {"tolerances": (0.5, 5.0), "motion_noise": (0.025, 0.010, 0.015)},
    "outdoor": {"tolerances": (5.0, 10.0), "motion_noise": (0.25, 0.10, 0.015)},
}


class SyntheticDataset(Dataset):
    """A rendered world generated on first use into the ``worlds/`` directory of the artifact store the harness
    binds (:class:`~topobench.harness.specs.PluginContext`; ``--cache-dir``), or into ``root`` when that is
    configured; progress goes to the context's printer (``bench world preview`` shows the world)."""

    default_conf: dict[str, Any] = {"kind": "indoor", "seed": 0, "route_fraction": 1.0, "map_traversals": 3,
                                    "width": 320, "height": 240, "noisy_odometry": True, "root": None}
    #: declared ranges of the keys (checked before any work by :mod:`topobench.harness.host.validate`). Images
    #: narrower than 16 pixels leave the descriptors and the FF3D matcher nothing to work with.
    conf_specs: dict[str, Spec] = {"kind": Spec(str, choices=tuple(_PROFILES)), "seed": Spec(int, 0, 10**9),
                                   "route_fraction": Spec(float, 0.0, 1.0, lo_open=True),
                                   "map_traversals": Spec(int, 1, 100), "width": Spec(int, 16, 8192),
                                   "height": Spec(int, 16, 8192)}

    def __init__(self, kind: str = "indoor", seed: int = 0, route_fraction: float = 1.0, map_traversals: int = 3,
                 width: int = 320, height: int = 240, noisy_odometry: bool = True, root: str | None = None,
                 **overrides: Any) -> None:
        for key, value in (("kind", kind), ("seed", seed), ("route_fraction", route_fraction),
                           ("map_traversals", map_traversals), ("width", width), ("height", height)):
            if not self.conf_specs[key].ok(value):
                raise ValueError(f"dataset.{key}={value!r}: expected {self.conf_specs[key].allowed()}")
        self.kind = kind
        self.name = f"synthetic-{kind}"
        self.config: WorldConfig = config_from(kind, seed=seed, route_fraction=route_fraction,
                                               map_traversals=map_traversals, width=width, height=height,
                                               **overrides)
        self.noisy_odometry = noisy_odometry
        self.tolerances = _PROFILES[kind]["tolerances"]
        self.motion_noise = _PROFILES[kind]["motion_noise"]
        self._root = Path(root) if root else None

    @property
    def image_size(self) -> tuple[int, int]:
        """(width, height) of every rendered image."""
        return self.config.width, self.config.height

    def query_names(self) -> list[str]:
        """The query sequences' names, known without generating the world (checked before any work)."""
        return list(self.config.conditions)

    @cached_property
    def _loaded(self) -> tuple[Path, dict[str, Any]]:
        """The world's directory and manifest, generated if missing and verified by content: every image
        against the manifest's ``content_sha256`` (a stamp file makes the check one ``stat`` per image after
        the first time). A corrupt world (a changed, truncated or missing image, a broken manifest) is reported
        in one line and regenerated; if regeneration cannot fix it, a :class:`UserError` names the file."""
        context = self.context or default_context()
        store, progress = context.store, context.progress
        root = self._root if self._root is not None else store.directory("worlds")
        sweep_stale_staging(root)
        directory = generate(self.config, root, progress=progress)
        problem, manifest = verify_world(directory, store)
        if problem is None:
            return directory, manifest
        print(f"warning: synthetic world {directory}: {problem}; regenerating it", file=sys.stderr)
        discard_world(directory, store)
        directory = generate(self.config, root, progress=progress)
        problem, manifest = verify_world(directory, store)
        if problem is not None:
            raise UserError(f"synthetic world {directory}: {problem}, even after regenerating it")
        return directory, manifest

    @property
    def directory(self) -> Path:
        return self._loaded[0]

    @property
    def manifest(self) -> dict[str, Any]:
        return self._loaded[1]

    def preview(self, output: Path) -> Path:
        """``bench world preview``: the floor plan with its traversals and sample images as one PNG."""
        from topobench.datasets.synthetic.preview import preview

        return preview(self, Path(output))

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


def verify_world(directory: Path, store: ArtifactStore | None = None) -> tuple[str | None, dict[str, Any]]:
    """``(None, manifest)`` when every image of the world matches the manifest's ``content_sha256``, else
    ``(what is wrong, {})``; the images are hashed by the ``store``'s check (default: the default one)."""
    try:
        manifest = json.loads((directory / "manifest.json").read_text())
        files = [f["file"] for s in manifest["sequences"] for f in s["frames"]]
        want = manifest["content_sha256"]
    except (OSError, ValueError, KeyError, TypeError, RecursionError) as exc:
        return f"manifest.json is unreadable or malformed ({type(exc).__name__})", {}
    try:
        hashes, previous = (store or ArtifactStore()).verified_hashes(directory, files)
    except OSError as exc:
        name = os.path.relpath(exc.filename, directory) if exc.filename else "an image"
        return f"{name} is missing or unreadable", {}
    if key_of([hashes[f] for f in files]) != want:
        changed = [f for f in files if f in previous and previous[f] != hashes[f]]
        which = f"{changed[0]}" + (f" and {len(changed) - 1} more" if len(changed) > 1 else "") if changed else \
            "an image"
        return f"{which} does not match the manifest's content_sha256 (changed or truncated)", {}
    return None, manifest


def discard_world(directory: Path, store: ArtifactStore | None = None) -> None:
    """Remove a corrupt world: renamed aside first (atomic), so no reader sees half of it; the ``store``
    forgets what it knew of the files."""
    aside = Path(tempfile.mkdtemp(prefix=".tmp-world-discard-", dir=directory.parent))
    try:
        os.replace(directory, aside / "w")
    except OSError:
        pass
    shutil.rmtree(aside, ignore_errors=True)
    (store or ArtifactStore()).forget(directory)


def sweep_stale_staging(root: Path, older_than: float = STALE_STAGING_S) -> list[Path]:
    """Remove ``.tmp-world-*`` directories under ``root`` that nothing has written to for ``older_than``
    seconds (left by a generation that was killed); returns what was removed."""
    removed: list[Path] = []
    try:
        candidates = [p for p in Path(root).iterdir() if p.name.startswith(".tmp-world-") and p.is_dir()]
    except OSError:
        return removed
    now = time.time()
    for p in candidates:
        try:
            newest = max([p.stat().st_mtime] + [c.stat().st_mtime for c in p.iterdir() if c.is_dir()])
        except OSError:
            continue
        if now - newest > older_than:
            shutil.rmtree(p, ignore_errors=True)
            removed.append(p)
    return removed
