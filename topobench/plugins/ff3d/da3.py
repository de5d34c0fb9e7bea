"""Depth Anything 3 (DA3) as an FF3D pose source (``reference/ff3d.md`` §2; paper default ``da3-large``).

The network is built from the configuration packaged in ``depth-anything-3`` (``depth_anything_3.cfg``,
``MODEL_REGISTRY``) and called directly — not through ``depth_anything_3.api``, whose import pulls in the
export chain (pycolmap, trimesh, moviepy, evo, …). Install::

    pip install --no-deps depth-anything-3==0.1.1 && pip install 'topobench[da3]'

(the package declares xformers and numpy<2, which its network does not need: attention uses PyTorch's SDPA
and the giant's SwiGLU has a PyTorch fallback). Weights: ``model.safetensors`` of the Hugging Face folder
(``--set ff3d.weights=FILE_OR_DIR``, ``$TOPOBENCH_WEIGHTS/<preset>/model.safetensors``, or the HF cache),
loaded strictly after dropping the ``model.`` prefix of the hub wrapper [inferred from
``PyTorchModelHubMixin`` saving the ``DepthAnything3`` module, whose network is its ``model`` attribute].

Preprocessing as the official input processor: the longer side resized to ``process_res`` (504), then each
side resized to the nearest multiple of 14 (cubic up, area down), ImageNet normalisation; one forward call
with all N views (B = 1), reference view ``"first"`` (the query), autocast bf16/fp16 on CUDA (as
``DepthAnything3.forward``), fp32 on CPU. Output: world-to-camera extrinsics (N, 3, 4) → camera-to-world,
re-anchored on the query, validated.
``*-rays`` presets derive poses from the ray head (``use_ray_pose``) instead of the camera decoder.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from topobench.harness.errors import UserError
from topobench.harness.specs import FF3DFailure, FF3DModel, FF3DOutput
from topobench.plugins.ff3d.common import FF3DPreset, TorchDevice, preset_table
from topobench.plugins.ff3d.convert import to_query_frame
from topobench.plugins.weights import WeightSpec, load_strict, require_weights

__all__ = ["DA3", "DA3Preset", "PRESETS", "da3_input_size", "build_da3_network", "strip_hub_prefix"]

MEAN, STD = (0.485, 0.456, 0.406), (0.229, 0.224, 0.225)
_NC = "CC BY-NC 4.0 (non-commercial)"
INSTALL = "pip install --no-deps depth-anything-3==0.1.1 && pip install 'topobench[da3]'"


@dataclass(frozen=True)
class DA3Preset(FF3DPreset):
    """A DA3 preset: its packaged network configuration (``config``) and whether its poses come from the ray
    head (``use_ray_pose``) instead of the camera decoder."""

    config: str = ""
    use_ray_pose: bool = False

    @property
    def description(self) -> str:
        how = " (poses from the ray head)" if self.use_ray_pose else ""
        return f"Depth Anything 3, {self.repo}{how}; {self.licence}"


def _preset(name: str, config: str, repo: str, licence: str, *, rays: bool = False,
            shared_with: tuple[str, ...] = ()) -> DA3Preset:
    # the network is built from the packaged config: only the tensors file is needed (a direct URL: fetchable);
    # presets of one repository (da3-large / da3-large-rays) find each other's copy (``shared_with``)
    spec = WeightSpec(name, "model.safetensors", f"https://huggingface.co/{repo}/resolve/main/model.safetensors",
                      licence, hf_repo=repo, shared_with=shared_with)
    return DA3Preset(name, repo, licence, spec, INSTALL, "depth_anything_3", config=config, use_ray_pose=rays)


PRESETS: dict[str, DA3Preset] = preset_table(
    _preset("da3-small", "da3-small", "depth-anything/DA3-SMALL", "Apache-2.0"),
    _preset("da3-base", "da3-base", "depth-anything/DA3-BASE", "Apache-2.0"),
    _preset("da3-large", "da3-large", "depth-anything/DA3-LARGE-1.1", _NC, shared_with=("da3-large-rays",)),
    _preset("da3-large-rays", "da3-large", "depth-anything/DA3-LARGE-1.1", _NC, rays=True,
            shared_with=("da3-large",)),
    _preset("da3-giant", "da3-giant", "depth-anything/DA3-GIANT-1.1", _NC, shared_with=("da3-giant-rays",)),
    _preset("da3-giant-rays", "da3-giant", "depth-anything/DA3-GIANT-1.1", _NC, rays=True,
            shared_with=("da3-giant",)),
    _preset("da3nested-giant-large", "da3nested-giant-large", "depth-anything/DA3NESTED-GIANT-LARGE-1.1", _NC),
)


def _longest_side(width: int, height: int, process_res: int) -> tuple[int, int]:
    s = process_res / float(max(width, height))
    return max(1, int(round(width * s))), max(1, int(round(height * s)))


def _nearest_multiple(x: int, p: int = 14) -> int:
    down = (x // p) * p
    return max(p, down + p if (down + p - x) <= (x - down) else down)   # ties go up, as DA3's processor


def da3_input_size(width: int, height: int, process_res: int = 504) -> tuple[int, int]:
    """(W, H) after DA3's ``upper_bound_resize``: the longer side resized to ``process_res``, then each side to
    the nearest multiple of 14 (ties up) — the two steps of ``InputProcessor``."""
    w, h = _longest_side(width, height, process_res)
    return _nearest_multiple(w), _nearest_multiple(h)


def strip_hub_prefix(state: dict[str, Any]) -> dict[str, Any]:
    """The hub wrapper's state dict (keys under ``model.``) as the network's."""
    if state and all(k.startswith("model.") for k in state):
        return {k[len("model."):]: v for k, v in state.items()}
    return state


def _import_da3():
    try:
        from depth_anything_3.cfg import create_object, load_config
        from depth_anything_3.registry import MODEL_REGISTRY
    except ImportError as exc:
        raise UserError(f"the DA3 FF3D plugins need the depth-anything-3 package (import failed: {exc}); "
                        f"install it with: {INSTALL}") from None
    return create_object, load_config, MODEL_REGISTRY


def config_modules(config: str) -> list[str]:
    """The modules a packaged configuration instantiates from (its ``__object__.path`` entries, in order).
    The giant configurations' Gaussian-splatting adapter imports ``evo`` at module level, which is why the
    ``da3`` extra lists it although no pose is computed with it."""
    from omegaconf import OmegaConf

    _, load_config, registry = _import_da3()
    out: list[str] = []

    def walk(node):
        if isinstance(node, dict):
            obj = node.get("__object__")
            if isinstance(obj, dict) and obj.get("path") and obj["path"] not in out:
                out.append(obj["path"])
            for v in node.values():
                walk(v)
        elif isinstance(node, list):
            for v in node:
                walk(v)

    walk(OmegaConf.to_container(load_config(registry[config]), resolve=True))
    return out


def build_da3_network(config: str):
    """The randomly initialised DA3 network of a packaged configuration (``da3-small`` … )."""
    create_object, load_config, registry = _import_da3()
    try:
        return create_object(load_config(registry[config]))
    except ModuleNotFoundError as exc:
        raise UserError(f"the DA3 network {config} imports {exc.name!r}, which is not installed; install it with: "
                        f"{INSTALL}") from None


class DA3(TorchDevice, FF3DModel):
    """One DA3 preset (:data:`PRESETS`). ``random_init=True`` runs without weights (latency checks only:
    the poses are meaningless, and the fingerprint says so)."""

    presets: ClassVar[dict[str, DA3Preset]] = PRESETS
    default_conf: dict[str, Any] = {"preset": "da3-large", "weights": None, "device": "auto", "half": True,
                                    "process_res": 504, "input_size": [504, 378], "random_init": False,
                                    "min_views": 3}

    def __init__(self, preset: str = "da3-large", weights: str | None = None, device: str = "auto",
                 half: bool = True, process_res: int = 504, input_size: Sequence[int] = (504, 378),
                 random_init: bool = False, min_views: int = 3) -> None:
        if preset not in self.presets:
            raise UserError(f"unknown DA3 preset {preset!r}; presets: {', '.join(self.presets)}")
        self.name = preset
        self.info = info = self.presets[preset]
        self.config, self.repo, self.licence = info.config, info.repo, info.licence
        self.use_ray_pose = info.use_ray_pose
        self.spec = info.weights
        self.weights, self.random_init = weights, bool(random_init)
        self.process_res = int(process_res)
        self.input_size = tuple(input_size or self.default_conf["input_size"])
        self.half, self._device, self.min_views = bool(half), device, int(min_views)
        self._net = None
        self._sha: str | None = None
        _import_da3()  # a missing package fails here, before any work
        if not self.random_init:
            require_weights(self.spec, weights, section="ff3d")

    @classmethod
    def verify_weights(cls, path: Path, spec: WeightSpec, conf: Mapping[str, Any]) -> str | None:
        """``bench weights verify``: the file loaded strictly into the preset's packaged network."""
        load_strict(build_da3_network(cls.presets[conf["preset"]].config), path, spec, remap=strip_hub_prefix)
        return None

    def _load(self):
        if self._net is None:
            net = build_da3_network(self.config)
            if not self.random_init:
                self._sha = load_strict(net, require_weights(self.spec, self.weights, section="ff3d"), self.spec,
                                        remap=strip_hub_prefix)
            self._net = net.eval().to(self.device)
        return self._net

    def preprocess(self, images: list[np.ndarray]):
        """uint8 RGB (all one size) → ImageNet-normalised (1, N, 3, H, W), sides multiples of 14."""
        import cv2
        import torch

        def resize(im, size):   # DA3: cubic when enlarging, area when shrinking
            if (im.shape[1], im.shape[0]) == size:
                return im
            up = size[0] > im.shape[1] or size[1] > im.shape[0]
            return cv2.resize(im, size, interpolation=cv2.INTER_CUBIC if up else cv2.INTER_AREA)

        h, w = images[0].shape[:2]
        mid = _longest_side(w, h, self.process_res) if max(w, h) != self.process_res else (w, h)
        final = (_nearest_multiple(mid[0]), _nearest_multiple(mid[1]))
        arr = np.stack([resize(resize(im, mid), final) for im in images])
        x = torch.from_numpy(arr).permute(0, 3, 1, 2).float() / 255.0
        x = (x - torch.tensor(MEAN).view(1, 3, 1, 1)) / torch.tensor(STD).view(1, 3, 1, 1)
        return x[None]

    def infer(self, images: list[np.ndarray], intrinsics: np.ndarray | None = None) -> FF3DOutput:
        """Poses of all views in one call (``intrinsics`` unused: DA3 conditions on poses only when every view's
        pose is given, which a query cannot)."""
        import torch

        if len(images) < self.min_views:
            raise FF3DFailure(f"{self.name} needs at least {self.min_views} images, got {len(images)}")
        if len({im.shape for im in images}) != 1:
            raise FF3DFailure(f"{self.name} needs images of one size, got {sorted({im.shape for im in images})}")
        net = self._load()
        x = self.preprocess(images).to(self.device)
        with torch.inference_mode(), self.autocast():
            out = net(x, None, None, [], False, self.use_ray_pose, "first")
        w2c = out["extrinsics"][0].float().cpu().numpy()
        conf = out.get("depth_conf")
        c2w = to_query_frame(w2c, "w2c", min_views=self.min_views, model=self.name)
        c = (conf[0].float().mean(dim=(-2, -1)).cpu().numpy().astype(np.float64) if conf is not None
             else np.ones(len(images)))
        c = np.where(np.isfinite(c2w[:, 0, 0]), c, 0.0)
        return FF3DOutput(c2w, c / max(float(c.max()), 1e-12))

    @property
    def fingerprint(self) -> dict[str, Any]:
        if self._sha is None and not self.random_init:
            from topobench.plugins.weights import sha256_of

            self._sha = sha256_of(require_weights(self.spec, self.weights, section="ff3d"))
        return {"name": self.name, "input_size": list(self.input_size), "process_res": self.process_res,
                "use_ray_pose": self.use_ray_pose, "weights_sha256": self._sha or "random-init", "code": 1}
