"""The official descriptor families with one published model each, as data: one row per model (preset name,
family, output dimension, backbone, weights file, where it is published, licence; the network's fixed input
(W, H), its interpolation, or the longer side it is thumbnailed to). Each family class reads its row
(``class BoQ(OfficialDescriptor, published=PUBLISHED["boq"])``) and keeps only its architecture and the hooks
where it differs; ``bench plugins`` and ``bench weights`` list the presets through the family classes
(:mod:`~topobench.plugins.descriptors.catalog`). The families with several models (CosPlace, EigenPlaces,
MixVPR) list theirs in their own modules. Importing this module imports no torch."""

from __future__ import annotations

from topobench.plugins.descriptors.base import Published, preset_table

__all__ = ["PUBLISHED", "Published"]

#: the published model of each single-model family, by preset name
PUBLISHED: dict[str, Published] = preset_table(
    Published.of("netvlad", "netvlad", 4096, "VGG16", "Pitts30K_struct.mat",
                 "https://cvg-data.inf.ethz.ch/hloc/netvlad/Pitts30K_struct.mat "
                 "(Arandjelović et al.'s VGG16 NetVLAD, Pitts30k, converted by netvlad_tf_open)", "MIT"),
    Published.of("boq", "boq", 16384, "ResNet-50 (to layer3)", "resnet50_16384.pth",
                 "https://github.com/amaralibey/Bag-of-Queries/releases/download/v1.0/resnet50_16384.pth", "MIT",
                 input_size=(384, 384)),
    Published.of("imret", "imret", 2048, "ResNet-101", "rSfM120k-tl-resnet101-gem-w-a155e54.pth",
                 "http://cmp.felk.cvut.cz/cnnimageretrieval/data/networks/retrieval-SfM-120k/"
                 "rSfM120k-tl-resnet101-gem-w-a155e54.pth", "MIT", max_side=1024),
    Published.of("salad", "salad", 8448, "DINOv2 ViT-B/14", "dino_salad.ckpt",
                 "https://github.com/serizba/salad/releases/download/v1.0.0/dino_salad.ckpt", "GPL-3.0",
                 input_size=(322, 322), interpolation="linear"),
    Published.of("megaloc", "megaloc", 8448, "DINOv2 ViT-B/14", "model.safetensors",
                 "https://huggingface.co/gberton/MegaLoc (model.safetensors; the older "
                 "https://github.com/gmberton/MegaLoc/releases/download/v1.0/megaloc.torch also loads)", "MIT"),
    Published.of("cricavpr", "cricavpr", 10752, "DINOv2 ViT-B/14 + adapters", "CricaVPR.pth",
                 "https://github.com/Lu-Feng/CricaVPR/releases/download/v1.0/CricaVPR.pth", "MIT",
                 input_size=(224, 224), interpolation="linear"),
    Published.of("anyloc", "anyloc", 49152, "DINOv2 ViT-g/14 (block 31)", "dinov2_vitg14_pretrain.pth",
                 "https://dl.fbaipublicfiles.com/dinov2/dinov2_vitg14/dinov2_vitg14_pretrain.pth", "Apache-2.0",
                 max_side=1024),
    Published.of("boq-dinov2", "boq-dinov2", 12288, "DINOv2 ViT-B/14", "dinov2_12288.pth",
                 "https://github.com/amaralibey/Bag-of-Queries/releases/download/v1.0/dinov2_12288.pth", "MIT",
                 input_size=(322, 322)),
)
