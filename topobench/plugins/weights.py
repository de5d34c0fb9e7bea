"""Model weights: per-preset manifests, where a file is looked for, checksums, strict state-dict loading.

Resolution order (``reference/descriptors.md`` §3): the ``weights`` config key (``--set descriptor.weights=PATH``),
then ``$TOPOBENCH_WEIGHTS/<preset>/<file>`` (default ``~/.cache/topobench/weights``), then the torch hub cache
(``$TORCH_HOME/hub/checkpoints/<file>``). Nothing is downloaded implicitly. Files load with
``torch.load(weights_only=True)``, known wrappers are stripped (``state_dict``, ``model_state_dict``, a ``module.``
prefix) and the state dict loads **strictly**: a mismatch names the missing and unexpected keys.
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from topobench.harness.errors import UserError

__all__ = ["WeightSpec", "weights_dir", "find_weights", "require_weights", "load_strict", "sha256_of",
           "weights_status"]


@dataclass(frozen=True)
class WeightSpec:
    """What a preset needs: the published file, where it is published, its checksum when known, licence."""

    preset: str
    filename: str
    source: str
    licence: str
    sha256: str | None = None
    size: int | None = None

    def locations(self, configured: str | None = None) -> list[Path]:
        out = [Path(configured).expanduser()] if configured else []
        out.append(weights_dir() / self.preset / self.filename)
        torch_home = Path(os.environ.get("TORCH_HOME", Path.home() / ".cache" / "torch"))
        out.append(torch_home / "hub" / "checkpoints" / self.filename)
        return out


def weights_dir() -> Path:
    env = os.environ.get("TOPOBENCH_WEIGHTS")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "topobench" / "weights"


def find_weights(spec: WeightSpec, configured: str | None = None) -> Path | None:
    for p in spec.locations(configured):
        if p.is_file():
            return p
    if configured:
        raise UserError(f"{spec.preset}: weights file {configured} (descriptor.weights) does not exist")
    return None


def require_weights(spec: WeightSpec, configured: str | None = None) -> Path:
    """The weights file, or one clear error: which file, where to put it, where it is published."""
    path = find_weights(spec, configured)
    if path is None:
        raise UserError(f"{spec.preset} needs its weights {spec.filename}: put it in "
                        f"{weights_dir() / spec.preset}/ (or pass --set descriptor.weights=PATH); it is published at "
                        f"{spec.source} ({spec.licence})")
    return path


def sha256_of(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def weights_status(spec: WeightSpec):
    """A registry status probe for a preset: "ready" or "needs weights: …"."""

    def status(conf: dict[str, Any]) -> str:
        try:
            path = find_weights(spec, conf.get("weights"))
        except UserError as exc:
            return f"needs weights: {exc}"
        return "ready" if path is not None else f"needs weights: {spec.filename} in {weights_dir() / spec.preset}/"

    return status


def _unwrap(state: Any) -> dict[str, Any]:
    for key in ("state_dict", "model_state_dict", "model"):
        if isinstance(state, dict) and key in state and isinstance(state[key], dict):
            state = state[key]
    if not isinstance(state, dict):
        raise UserError(f"weights file holds a {type(state).__name__}, not a state dict")
    if state and all(k.startswith("module.") for k in state):
        state = {k[len("module."):]: v for k, v in state.items()}
    return state


def load_strict(model, path: Path, spec: WeightSpec | None = None, verify: bool = True) -> str:
    """Load ``path`` into ``model`` strictly (after unwrapping); returns the file's sha256. A known published
    checksum that does not match is an error (``verify``); an unknown one is only reported by the caller."""
    import torch

    sha = sha256_of(path)
    if verify and spec is not None and spec.sha256 and sha != spec.sha256:
        raise UserError(f"{path}: sha256 {sha[:12]}… does not match the published {spec.sha256[:12]}… of "
                        f"{spec.filename} ({spec.source})")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - any unpickling error is a bad file for the user
        raise UserError(f"cannot read weights {path}: {type(exc).__name__}: {exc}") from None
    state = _unwrap(state)
    own = model.state_dict()
    missing = [k for k in own if k not in state]
    unexpected = [k for k in state if k not in own]
    if missing or unexpected:
        show = lambda ks: ", ".join(ks[:5]) + (f" … ({len(ks)} in all)" if len(ks) > 5 else "")  # noqa: E731
        raise UserError(f"{path} does not fit {spec.preset if spec else 'the model'}: "
                        + (f"missing {show(missing)}" if missing else "")
                        + ("; " if missing and unexpected else "")
                        + (f"unexpected {show(unexpected)}" if unexpected else ""))
    bad = [k for k, v in own.items() if tuple(state[k].shape) != tuple(v.shape)]
    if bad:
        k = bad[0]
        raise UserError(f"{path}: {len(bad)} tensor(s) of the wrong shape, e.g. {k}: file {tuple(state[k].shape)} vs "
                        f"model {tuple(own[k].shape)}")
    model.load_state_dict(state, strict=True)
    return sha
