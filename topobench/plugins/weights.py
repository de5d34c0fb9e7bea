"""Model weights: per-preset manifests, where a file is looked for, checksums, strict state-dict loading.

Resolution order (``reference/descriptors.md`` §3): the ``weights`` config key (``--set descriptor.weights=PATH``),
then ``$TOPOBENCH_WEIGHTS/<preset>/<file>`` (default ``~/.cache/topobench/weights``), then the torch hub cache
(``$TORCH_HOME/hub/checkpoints/<file>``). Nothing is downloaded implicitly (``bench weights fetch`` downloads
on request, never with ``TOPOBENCH_OFFLINE`` set). Files load with
``torch.load(weights_only=True)``, known wrappers are stripped (``state_dict``, ``model_state_dict``, a ``module.``
prefix) and the state dict loads **strictly**: a mismatch names the missing and unexpected keys.
"""

from __future__ import annotations

import os
import stat
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from topobench.harness.errors import UserError
from topobench.hashing import file_sha256

__all__ = ["WeightSpec", "weights_dir", "find_weights", "require_weights", "load_strict", "read_state", "sha256_of",
           "weights_status", "fetch_weights", "regular_file"]


@dataclass(frozen=True)
class WeightSpec:
    """What a preset needs: the published file, where it is published, its checksum when known, licence."""

    preset: str
    filename: str
    source: str
    licence: str
    sha256: str | None = None
    size: int | None = None
    #: a Hugging Face model repository (``owner/name``): its snapshots in the HF cache are searched too
    hf_repo: str | None = None
    #: other presets whose folder holds the same file (``da3-large-rays`` reads ``da3-large``'s)
    shared_with: tuple[str, ...] = ()

    def locations(self, configured: str | None = None) -> list[Path]:
        out = []
        if configured:  # a file, or a directory holding the file (e.g. a downloaded Hugging Face folder)
            p = Path(configured).expanduser()
            out.append(p / self.filename if p.is_dir() else p)
        out.append(weights_dir() / self.preset / self.filename)
        out.extend(weights_dir() / other / self.filename for other in self.shared_with)
        torch_home = Path(os.environ.get("TORCH_HOME", Path.home() / ".cache" / "torch"))
        out.append(torch_home / "hub" / "checkpoints" / self.filename)
        if self.hf_repo:
            hub = Path(os.environ.get("HF_HUB_CACHE") or Path(os.environ.get("HF_HOME", Path.home() / ".cache" /
                                                                            "huggingface")) / "hub")
            snaps = hub / f"models--{self.hf_repo.replace('/', '--')}" / "snapshots"
            out.extend(sorted(snaps.glob(f"*/{self.filename}")) or [snaps / "<revision>" / self.filename])
        return out


def weights_dir() -> Path:
    env = os.environ.get("TOPOBENCH_WEIGHTS")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "topobench" / "weights"


def find_weights(spec: WeightSpec, configured: str | None = None, key: str = "weights",
                 section: str = "descriptor") -> Path | None:
    for p in spec.locations(configured):
        if p.is_file():
            return p
    if configured:
        what = f"has no {spec.filename}" if Path(configured).expanduser().is_dir() else "does not exist"
        raise UserError(f"{spec.preset}: {configured} ({section}.{key}) {what}")
    return None


def require_weights(spec: WeightSpec, configured: str | None = None, key: str = "weights",
                    section: str = "descriptor") -> Path:
    """The weights file, or one clear error: which file, where to put it, where it is published. ``key`` is
    the config key that names the file directly (``descriptor.weights``; AnyLoc's centres: ``centers``;
    ``section`` ``ff3d`` for FF3D models)."""
    path = find_weights(spec, configured, key, section)
    if path is None:
        raise UserError(f"{spec.preset} needs its weights {spec.filename}: put it in "
                        f"{weights_dir() / spec.preset}/ (or pass --set {section}.{key}=PATH); it is published at "
                        f"{spec.source} ({spec.licence})")
    return path


def sha256_of(path: Path) -> str:
    """The file's sha256, read once per process while its stat signature stays the same
    (:func:`topobench.hashing.file_sha256` of its real path): a plugin's fingerprint (asked before any work, for
    the cache keys) and the strict load after it would otherwise each read a multi-GB checkpoint."""
    return file_sha256(regular_file(path))


def regular_file(path: str | os.PathLike[str]) -> str:
    """``path``'s real path when it is a regular file; a :class:`UserError` before any read otherwise (a FIFO
    would block the read forever, ``/dev/zero`` never ends, a directory is no file). Missing: ``FileNotFoundError``."""
    real = os.path.realpath(path)
    mode = os.stat(real).st_mode
    if not stat.S_ISREG(mode):
        what = ("a FIFO" if stat.S_ISFIFO(mode) else "a device" if stat.S_ISCHR(mode) or stat.S_ISBLK(mode)
                else "a directory" if stat.S_ISDIR(mode) else "a socket" if stat.S_ISSOCK(mode) else "not a file")
        raise UserError(f"weights {path}: {what}, not a regular file; refused before reading it")
    return real


def weights_status(spec: WeightSpec, extra: Callable[[dict[str, Any]], list[tuple[WeightSpec, str]]] | None = None):
    """A registry status probe for a preset: "ready" or "needs weights: …". ``extra`` lists further files a
    configuration needs (spec, config key), e.g. AnyLoc's vocabulary of the configured domain."""

    def status(conf: dict[str, Any]) -> str:
        needs = [(spec, "weights")] + (extra(conf) if extra else [])
        for s, key in needs:
            try:
                path = find_weights(s, conf.get(key), key)
            except UserError as exc:
                return f"needs weights: {exc}"
            if path is None:
                return f"needs weights: {s.filename} in {weights_dir() / s.preset}/"
        return "ready"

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


def read_state(path: Path) -> Any:
    """A weights file's content: ``torch.load(weights_only=True)``, or safetensors for ``*.safetensors``
    (optional extra ``megaloc``)."""
    import torch

    path = Path(path)
    regular_file(path)
    try:
        if path.suffix == ".safetensors":
            try:
                from safetensors.torch import load_file
            except ImportError:
                raise UserError(f"{path} is a safetensors file: pip install 'topobench[megaloc]' "
                                "(the safetensors package) to read it") from None
            return load_file(str(path), device="cpu")
        return torch.load(path, map_location="cpu", weights_only=True)
    except UserError:
        raise
    except Exception as exc:  # noqa: BLE001 - any unpickling error is a bad file for the user
        raise UserError(f"cannot read weights {path}: {type(exc).__name__}: {exc}") from None


def _fill_tied(own: dict[str, Any], state: dict[str, Any]) -> dict[str, Any]:
    """Tied parameters (one tensor under several names, e.g. DA3's shared auxiliary head convolutions) are
    stored once by ``safetensors.torch.save_model``: a missing name whose tensor is shared with a name the file
    has is filled from it. Nothing else is filled: the load stays strict."""
    groups: dict[tuple[int, int], list[str]] = {}
    for k, v in own.items():
        if hasattr(v, "untyped_storage") and v.numel():
            groups.setdefault((v.untyped_storage().data_ptr(), v.storage_offset()), []).append(k)
    out = dict(state)
    for names in groups.values():
        present = [k for k in names if k in state]
        for k in names:
            if k not in out and present:
                out[k] = state[present[0]]
    return out


def load_strict(model, path: Path, spec: WeightSpec | None = None, verify: bool = True,
                remap: Callable[[dict[str, Any]], dict[str, Any]] | None = None, *, state: Any = None,
                drop_unexpected: list[str] | None = None) -> str:
    """Load ``path`` into ``model`` strictly (after unwrapping and the optional ``remap`` of a known older key
    layout); returns the file's sha256. A known published checksum that does not match is an error
    (``verify``); an unknown one is only reported by the caller. ``state``: the file's content already read
    (and a sub-dictionary picked, e.g. a checkpoint's ``ema``). ``drop_unexpected``: a list that receives the
    file's keys the model does not have, which are then ignored instead of refused (ZipMap's checkpoints, which
    its official code loads with ``strict=False``) — a missing key is refused either way."""
    sha = sha256_of(path)
    if verify and spec is not None and spec.sha256 and sha != spec.sha256:
        raise UserError(f"{path}: sha256 {sha[:12]}… does not match the published {spec.sha256[:12]}… of "
                        f"{spec.filename} ({spec.source})")
    state = _unwrap(read_state(path) if state is None else state)
    if remap is not None:
        state = remap(state)
    own = model.state_dict()
    state = _fill_tied(own, state)
    missing = [k for k in own if k not in state]
    unexpected = [k for k in state if k not in own]
    if drop_unexpected is not None and unexpected:
        drop_unexpected.extend(unexpected)
        state = {k: v for k, v in state.items() if k in own}
        unexpected = []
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


def fetch_weights(spec: WeightSpec, *, timeout: float = 60.0, line=print) -> Path:
    """Download a preset's file into ``$TOPOBENCH_WEIGHTS/<preset>/`` — only on an explicit request
    (``bench weights fetch``) and never when ``TOPOBENCH_OFFLINE`` is set. Works for direct URLs (http, https,
    file); sources that need a browser or an account (Google Drive, gated repositories) are refused with the
    page to fetch it from. The download goes to a temporary file, is checked against the published sha256 when
    one is known, and only then moved into place: nothing half-written is left behind."""
    import shutil
    import tempfile
    import urllib.request

    if os.environ.get("TOPOBENCH_OFFLINE"):
        raise UserError(f"{spec.preset}: TOPOBENCH_OFFLINE is set; fetch {spec.filename} from {spec.source} by hand")
    url = spec.source.split()[0]
    if not url.startswith(("http://", "https://", "file://")) or "huggingface.co/" in url and not url.endswith(
            spec.filename):
        raise UserError(f"{spec.preset}: {spec.filename} cannot be fetched automatically from {spec.source}; "
                        f"download it by hand into {weights_dir() / spec.preset}/")
    dest = weights_dir() / spec.preset / spec.filename
    dest.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=dest.parent, prefix=f".{spec.filename}.", suffix=".part")
    try:
        line(f"fetching {url} → {dest}")
        with os.fdopen(fd, "wb") as out, urllib.request.urlopen(url, timeout=timeout) as resp:  # noqa: S310
            shutil.copyfileobj(resp, out, 1 << 20)
        sha = sha256_of(Path(tmp))
        if spec.sha256 and sha != spec.sha256:
            raise UserError(f"{spec.preset}: the download's sha256 {sha[:12]}… is not the published "
                            f"{spec.sha256[:12]}… — not installed")
        os.replace(tmp, dest)
    except OSError as exc:
        raise UserError(f"{spec.preset}: could not fetch {url}: {exc}") from None
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return dest
