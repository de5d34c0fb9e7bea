"""π³ and π³-X (yyfz233/Pi3, yyfz233/Pi3X; ``reference/ff3d.md`` §4): ``pi3``, ``pi3x`` — one adapter, the
preset names the network class."""

from __future__ import annotations

from typing import ClassVar

from topobench.plugins.ff3d.base import REFERENCE_IMAGE, HubFF3D, hub_preset, pi3_size, pip_git
from topobench.plugins.ff3d.common import FF3DPreset, preset_table

__all__ = ["Pi3Adapter", "PRESETS"]

#: random init: ``Pi3()`` / ``Pi3X(use_multimodal=False)``, as built before their released checkpoints are loaded
#: (official benchmark_capacity.py)
PRESETS = preset_table(
    hub_preset("pi3", "yyfz233/Pi3", "CC BY-NC 4.0", pip_git("pi3"), "pi3", random_config={},
               network="pi3.models.pi3:Pi3"),
    hub_preset("pi3x", "yyfz233/Pi3X", "CC BY-NC 4.0", pip_git("pi3"), "pi3", random_config={"use_multimodal": False},
               network="pi3.models.pi3x:Pi3X"),
)


class Pi3Adapter(HubFF3D):
    """π³ / π³-X (yyfz233/Pi3, yyfz233/Pi3X): input (1, N, 3, H, W) in [0, 1] at the largest multiple-of-14 grid
    under 255,000 pixels; ``camera_poses`` (B, N, 4, 4) **c2w**, no reference view (re-anchored); π³-X's
    translations are already scaled by its metric factor."""

    presets: ClassVar[dict[str, FF3DPreset]] = PRESETS
    input_size = pi3_size(*REFERENCE_IMAGE)   # (574, 434); was (588, 434), which π³ resized again to (588, 420)

    @property
    def imports(self) -> dict[str, str]:  # type: ignore[override]
        return {"cls": self.info.network}

    def load(self, mods, folder):
        model = mods["cls"].from_pretrained(str(folder)).eval().to(self.device)
        if hasattr(model, "disable_multimodal"):   # π³-X: the optional multimodal branches are not used
            model.disable_multimodal()
        return model

    def predict(self, mods, model, images):
        h, w = images[0].shape[:2]
        x = self._tensor01(images, pi3_size(w, h), "lanczos").to(self.device)[None]
        return model(x)["camera_poses"][0].float().cpu().numpy()
