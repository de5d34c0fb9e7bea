"""The built-in plugin: registers the core's own features through the same hook as third-party plugins."""

from __future__ import annotations

from topobench import hookimpl
from topobench.harness.specs import PluginRegistry


@hookimpl
def topobench_register(registry: PluginRegistry) -> None:
    """Register every built-in descriptor, FF3D model, method and dataset (lazily, by import path)."""
    for register in _REGISTRARS:
        register(registry)


def _methods(registry: PluginRegistry) -> None:
    ours = "topobench.plugins.methods.ours:Ours"
    registry.add_method("ours", ours,
                        description="the paper: HDBSCAN places + FPS representatives + FF3D particle filter")
    registry.add_method("ours-headings", ours, conf={"rotation": "headings"},
                        description="ours with the Sim(2) rotation from the references' heading offsets")
    # not the paper's defaults: Table 1's descriptor-scale thresholds (τ_div, d_min, d_max) rescaled so that the map
    # keeps 24 % of its images (the fraction chosen on the validation world, dataset.seed=1, among 6 / 12 / 24 %)
    registry.add_method("ours-calibrated", ours, conf={"calibrate": 0.24},
                        description="ours with τ_div, d_min, d_max calibrated to keep 24 % of the map (not Table 1)")
    registry.add_method("allom", "topobench.plugins.methods.allom:Allom",
                        description="baseline ALLOM: EM places + local observation models particle filter (no FF3D)")
    registry.add_method("allom-original", "topobench.plugins.methods.allom:Allom",
                        conf={"original": True, "n_places": 10},
                        description="ALLOM as its authors' code runs it: one-step SE(2) means, 1e-10 ridge, K = 10")
    registry.add_method("vpr-ff3d", "topobench.plugins.methods.vpr_ff3d:VprFF3D",
                        description="baseline: top-K retrieval from the full map + FF3D + Sim(2), no filter")


def _descriptors(registry: PluginRegistry) -> None:
    from topobench.plugins.descriptors.effnet_gem import weights_status

    vlad = "topobench.plugins.descriptors.densevlad:DenseVLAD"
    registry.add_descriptor("densevlad", vlad, description="RootSIFT + VLAD (64 words learned on the map), 8192-d")
    registry.add_descriptor("densevlad512", vlad, conf={"dim": 512},
                            description="densevlad PCA-whitened to 512-d on the map")
    registry.add_descriptor("effnet-gem", "topobench.plugins.descriptors.effnet_gem:EffNetGeM", status=weights_status,
                            description="ImageNet EfficientNet-Lite0 (shipped wheel) + GeM, 1280-d")


def _official_descriptors(registry: PluginRegistry) -> None:
    """One entry per official preset (topobench.plugins.descriptors.catalog: one module per family)."""
    from topobench.plugins.descriptors.catalog import FAMILIES
    from topobench.plugins.weights import weights_status

    for family in FAMILIES:
        for name, preset in family.presets.items():
            registry.add_descriptor(name, family, conf={"preset": name},
                                    status=weights_status(preset.weights, family.extra_files),
                                    description=preset.description, weights=[preset.weights])


def _ff3d(registry: PluginRegistry) -> None:
    registry.add_ff3d("opencv-sfm", "topobench.plugins.ff3d.opencv_sfm:OpenCVSfM",
                      description="classical RootSIFT + essential matrix + PnP multi-view poses (CPU)")
    from topobench.plugins.ff3d.colmap import colmap_status

    registry.add_ff3d("colmap", "topobench.plugins.ff3d.colmap:Colmap", status=colmap_status,
                      description="pycolmap incremental mapping on the view set (optional extra 'colmap')")
    _learned_ff3d(registry)


def _learned_ff3d(registry: PluginRegistry) -> None:
    """One entry per preset of DA3 and of the GitHub-installed families (topobench.plugins.ff3d.catalog: one
    module per family; torch and the packages load only when one is created), each with its weights."""
    from topobench.plugins.ff3d.catalog import FAMILIES
    from topobench.plugins.ff3d.common import preset_status

    for family in FAMILIES:
        for name, preset in family.presets.items():
            registry.add_ff3d(name, family, conf={"preset": name}, status=preset_status(preset),
                              description=preset.description, weights=[preset.weights])


def _datasets(registry: PluginRegistry) -> None:
    ds = "topobench.datasets.synthetic.dataset:SyntheticDataset"
    registry.add_dataset("synthetic-indoor", ds, conf={"kind": "indoor"},
                         description="embedded rendered office floor (COLD-like), generated on first use")
    registry.add_dataset("synthetic-outdoor", ds, conf={"kind": "outdoor"},
                         description="embedded rendered streets (4Seasons/RobotCar-like), generated on first use")


def _real_datasets(registry: PluginRegistry) -> None:
    from topobench.datasets.common import data_status

    cold = "topobench.datasets.cold:ColdDataset"
    registry.add_dataset("cold", cold, status=data_status("cold"),
                         description="COLD-Freiburg (native layout; --data-root or TOPOBENCH_DATA_COLD): "
                         "map Seq1+Seq2 cloudy1-3, queries Seq1/Seq2 night1, Seq1 sunny1")
    registry.add_dataset("cold-aliasing", cold, conf={"split": "aliasing"}, status=data_status("cold"),
                         description="COLD perceptual-aliasing split (sec:experiments:pa): map Seq2 cloudy2, "
                         "query Seq2 cloudy1")
    registry.add_dataset("4seasons", "topobench.datasets.fourseasons:FourSeasonsDataset",
                         status=data_status("4seasons"),
                         description="4Seasons Neighborhood (native layout; TOPOBENCH_DATA_4SEASONS): map 1, 2, 6, "
                         "queries 3, 4, 7; keyframe GT in ENU, VIO odometry")
    registry.add_dataset("robotcar", "topobench.datasets.robotcar:RobotCarDataset", status=data_status("robotcar"),
                         description="Oxford RobotCar + RTK (native layout; TOPOBENCH_DATA_ROBOTCAR): 2 map, 3 query "
                         "traversals, common route, every 10th query frame")
    registry.add_dataset("folder", "topobench.datasets.folder:FolderDataset", status=data_status("folder"),
                         description="your own data in the documented folder layout (bench datasets init DIR; "
                         "--data-root or TOPOBENCH_DATA_FOLDER)")


_REGISTRARS = [_descriptors, _official_descriptors, _ff3d, _methods, _datasets, _real_datasets]
