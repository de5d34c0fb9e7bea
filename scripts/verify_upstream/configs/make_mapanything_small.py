"""Write configs/mapanything_small.json: MapAnything's own hydra composition (``model=mapanything``, the
released architecture) shrunk for a CPU check — DINOv2 ViT-S with its first 2 layers instead of ViT-g's 24, a
4-layer alternating-attention transformer at the encoder's width. Run in the environment that has mapanything:

    python scripts/verify_upstream/configs/make_mapanything_small.py /path/to/map-anything/configs
"""

import json
import sys
from pathlib import Path

import hydra
from mapanything.models import resolve_special_float
from omegaconf import OmegaConf

hydra.initialize_config_dir(version_base=None, config_dir=str(Path(sys.argv[1]).resolve()))
cfg = hydra.compose(config_name="train", overrides=["model=mapanything", "machine=default"])
if not OmegaConf.has_resolver("special_float"):
    OmegaConf.register_new_resolver("special_float", resolve_special_float)
m = OmegaConf.to_container(cfg.model.model_config, resolve=True)
m["encoder_config"].update(size="small", keep_first_n_layers=2, name="dinov2_small_2_layers")
m["info_sharing_config"]["module_args"].update(depth=4, dim=384, num_heads=6, indices=[1, 2],
                                               name="aat_4_layers_small", size="4_layers")
out = Path(__file__).with_name("mapanything_small.json")
out.write_text(json.dumps(m, indent=1))
print(out)
