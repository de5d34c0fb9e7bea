"""The FF3D adapters against the REAL upstream packages (scripts/verify_upstream/ff3d_families.py), beside the
stand-in tests of tests/plugins/ff3d/. Each family is skipped, with the reason, where its package is not
installed (a fresh CI machine); ``benchmarks/gpu_check.sh`` and a scratch environment with the packages run them.
Random initialisation (networks shortened where the constructor has no size argument), CPU, three rendered
views; slow (minutes per family on a loaded 2-core machine)."""

import importlib.util
import json
import os
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[3] / "scripts" / "verify_upstream"))
import ff3d_families as V  # noqa: E402

#: the modules each check imports (the package and what its own loaders need)
NEEDS = {"vggt": ["vggt"], "zipmap": ["zipmap"], "zipmap-ref": ["zipmap"], "pi3": ["pi3", "plyfile"],
         "pi3x": ["pi3", "plyfile"], "mapanything": ["mapanything", "uniception"],
         "fast3r": ["fast3r", "lightning"], "dust3r": ["dust3r", "roma"]}


def _missing(preset: str) -> list[str]:
    miss = [m for m in NEEDS[preset] if importlib.util.find_spec(m) is None]
    if preset == "mapanything" and not miss:
        # uniception builds DINOv2 with torch.hub.load("facebookresearch/dinov2"): offline it needs the hub code
        import torch

        hub = Path(os.environ.get("TORCH_HOME", "") or Path(torch.hub.get_dir()).parent) / "hub"
        if not (hub / "facebookresearch_dinov2_main" / "hubconf.py").is_file():
            miss.append(f"{hub}/facebookresearch_dinov2_main (the torch hub code of facebookresearch/dinov2)")
    return miss


@pytest.mark.slow
@pytest.mark.parametrize("preset", sorted(NEEDS))
def test_adapter_reads_the_outputs_as_the_package_does(preset):
    miss = _missing(preset)
    if miss:
        pytest.skip(f"{preset}: upstream package not installed ({', '.join(miss)}); see README "
                    f"'Verified against upstream'")
    res = V.run(preset)
    if os.environ.get("FF3D_UPSTREAM_OUT"):   # the figures for the README table (gpu_check.sh sets it)
        out = Path(os.environ["FF3D_UPSTREAM_OUT"])
        out.mkdir(parents=True, exist_ok=True)
        (out / f"{preset}.json").write_text(json.dumps(res, indent=1))
    assert res["status"] == "ok", res.get("trace", res["status"])
    if "max_pixel_diff" in res:   # the upstream loader's input, pixel for pixel
        assert res["max_pixel_diff"] <= 1.0, res
        assert res["input_shape_ours"] == res["input_shape_upstream"], res
    if "random_refused_iff_upstream_nan" in res:   # DUSt3R: random weights are NaN upstream too; refused here
        assert res["random_refused_iff_upstream_nan"], res
        # on exact pointmaps both recover the rendering's poses (300 Adam steps leave ~0.3 % in translation)
        assert res["vs_truth_rot_deg"] < 0.1 and res["vs_truth_trans_rel"] < 1e-2, res
    if "input_size_is_fixed_point" in res:   # π³: an image stored at input_size is not resized again
        assert res["input_size_is_fixed_point"], res
    # the same poses as upstream's own post-processing, and clearly not the inverted convention
    assert res["rot_deg"] < 0.1 and res["trans_rel"] < 1e-3, res
    assert res["rot_deg_if_inverted"] > 10 * max(res["rot_deg"], 0.01) or res["trans_rel_if_inverted"] > 1e-2, res
