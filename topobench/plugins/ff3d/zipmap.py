"""ZipMap (coast01/ZipMap; ``reference/ff3d.md`` §8): ``zipmap`` (main checkpoint, no reference view) and
``zipmap-ref`` (``checkpoint_with_ref_view.pt``, ``affine_invariant`` off).

ZipMap has no ``from_pretrained`` flow: its model configuration is given in the official demo, and the demo
loads the checkpoint's ``model`` (or ``ema``) state dict with ``strict=False``. Here a checkpoint that leaves
any parameter of the configured network **missing** is refused (a missing head would run on random weights);
keys the network does not have (heads it was trained with but does not build) are dropped and reported (a
warning; ``bench weights verify`` counts them) — or refused with ``--set ff3d.unexpected=error``. They do not
enter the fingerprint: tensors the network does not hold cannot change its output.
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Mapping
from pathlib import Path
from typing import Any, ClassVar

from topobench.harness.errors import UserError
from topobench.plugins.ff3d.base import HubFF3D, clone, hub_preset
from topobench.plugins.ff3d.common import FF3DPreset, preset_table
from topobench.plugins.ff3d.vggt import VGGTAdapter
from topobench.plugins.weights import WeightSpec, require_weights

__all__ = ["ZipMapAdapter", "ZIPMAP_CONFIG", "PRESETS"]

log = logging.getLogger(__name__)

#: ZipMap's network configuration as given in the official demo (demo_gradio_zipmap.py at 845c0a2)
ZIPMAP_CONFIG: dict[str, Any] = {
    "img_size": 518, "patch_size": 14, "embed_dim": 1024,
    "enable_camera": True, "enable_local_point": True, "enable_depth": True,
    "ttt_config": {"ttt_mode": True, "params": {"bias": True, "head_dim": 1024, "inter_multi": 2, "base_lr": 0.01,
                                                 "muon_update_steps": 5, "use_gate_fn": True}},
    "other_config": {"use_gradient_checkpointing_local_point": False, "use_gradient_checkpointing_depth": False,
                     "affine_invariant": True},
}

_INSTALL = clone("zipmap", "pip install --no-deps -e {dir} (the code is in this fork; its pyproject pins "
                           "torch==2.6.0 and a demo stack, so install what its imports report missing by hand)")
_LICENCE = "licence not stated (code Apache-2.0)"
#: one checkpoint file each, not a ``from_pretrained`` folder (reference §8: the main checkpoint has no reference
#: view; ``checkpoint_with_ref_view.pt`` runs with ``affine_invariant`` off)
PRESETS = preset_table(
    hub_preset("zipmap", "coast01/ZipMap", _LICENCE, _INSTALL, "zipmap", file="checkpoint_aff_inv.pt",
               random_config=ZIPMAP_CONFIG),
    hub_preset("zipmap-ref", "coast01/ZipMap", _LICENCE, _INSTALL, "zipmap", file="checkpoint_with_ref_view.pt",
               random_config={**ZIPMAP_CONFIG,
                              "other_config": {**ZIPMAP_CONFIG["other_config"], "affine_invariant": False}}),
)


class ZipMapAdapter(VGGTAdapter):
    """ZipMap (coast01/ZipMap; reference §8): ``ZipMap(**ZIPMAP_CONFIG)`` (``affine_invariant`` off for
    ``zipmap-ref``), the checkpoint's ``model`` state dict (``ema`` with ``--set ff3d.ema=true``), VGGT-style
    input (1, S, 3, H, W) in [0, 1] at width 518; ``pose_enc`` → the package's ``pose_encoding_to_extri_intri``
    → **w2c** (B, S, 3, 4); no reference view in the main checkpoint (re-anchored on the query, as the demo's
    ``align_first_view``). Its test-time-training layers are ``torch.compile``d: ``compile`` "auto" compiles on
    CUDA only (the first calls are slow; ``bench perf ff3d`` discards a warm-up call) and runs them eagerly on
    CPU; "on" / "off" force it. ``--set ff3d.config=FILE.json`` replaces the demo configuration (for the real
    build too, e.g. a later checkpoint's)."""

    presets: ClassVar[dict[str, FF3DPreset]] = PRESETS
    network = "ZipMap"
    imports = {"ZipMap": "zipmap.models.ZipMap:ZipMap", "decode": "zipmap.utils.pose_enc:pose_encoding_to_extri_intri"}
    default_conf: dict[str, Any] = {**HubFF3D.default_conf, "ema": False, "compile": "auto", "unexpected": "warn"}

    def __init__(self, preset: str, ema: bool = False, compile: str = "auto", unexpected: str = "warn",
                 **conf: Any) -> None:
        if compile not in ("auto", "on", "off"):
            raise UserError(f"{preset}: ff3d.compile is auto, on or off, not {compile!r}")
        if unexpected not in ("warn", "error"):
            raise UserError(f"{preset}: ff3d.unexpected is warn or error, not {unexpected!r}")
        self.ema, self.compile, self.unexpected = bool(ema), compile, unexpected
        self.dropped: list[str] = []
        super().__init__(preset, **conf)

    def load(self, mods, folder):
        from topobench.plugins.weights import load_strict, read_state

        path = require_weights(self.spec, self.weights, section="ff3d")
        model = mods["ZipMap"](**self.network_config())
        raw = read_state(path)
        pick = "ema" if self.ema else "model"
        if self.ema and not (isinstance(raw, dict) and isinstance(raw.get("ema"), dict)):
            raise UserError(f"{path}: ff3d.ema=true but the checkpoint has no 'ema' state dict")
        state = raw[pick] if isinstance(raw, dict) and isinstance(raw.get(pick), dict) else raw
        self.dropped = []
        self._sha = load_strict(model, path, self.spec, state=state,
                                drop_unexpected=None if self.unexpected == "error" else self.dropped)
        if self.dropped:
            log.warning("%s: %d checkpoint tensors the configured network does not have were ignored (e.g. %s)",
                        self.preset, len(self.dropped), ", ".join(self.dropped[:3]))
        return model.eval().to(self.device)

    @classmethod
    def verify_weights(cls, path: Path, spec: WeightSpec, conf: Mapping[str, Any]) -> str | None:
        """``bench weights verify``: the checkpoint loaded into the configured network on the CPU (no tensor may
        be missing); the tensors it holds that the configuration does not build are counted."""
        model = cls(**{**conf, "weights": str(path), "device": "cpu"})
        model.model()
        return (f"load ok, no tensor missing; {len(model.dropped)} the configuration does not build dropped "
                f"(e.g. {model.dropped[0]})") if model.dropped else None

    def compiling(self) -> bool:
        return self.compile == "on" or (self.compile == "auto" and self.device.startswith("cuda"))

    def predict(self, mods, model, images):
        import torch

        eager = contextlib.nullcontext() if self.compiling() else torch.compiler.set_stance("force_eager")
        with eager:
            return super().predict(mods, model, images)

    @property
    def fingerprint(self) -> dict[str, Any]:
        out = super().fingerprint
        if not self.random_init:
            out.update(ema=self.ema, config=self.network_config())
        return out
