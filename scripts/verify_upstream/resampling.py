"""cv2 vs PIL resampling on rendered 4:3 views, at the sizes the hub adapters resize to: the upstream loaders
(VGGT / ZipMap: PIL BICUBIC; π³: PIL LANCZOS) against cv2's INTER_CUBIC / INTER_LANCZOS4 (what the adapters
used before). Prints the largest and mean absolute difference in grey levels. Needs only numpy, cv2, Pillow."""

import sys
from pathlib import Path

import cv2
import numpy as np
from PIL import Image

sys.path.insert(0, str(Path(__file__).resolve().parent))
from ff3d_families import views  # noqa: E402

CASES = [("bicubic", cv2.INTER_CUBIC, Image.Resampling.BICUBIC), ("lanczos", cv2.INTER_LANCZOS4,
                                                                  Image.Resampling.LANCZOS)]


def main() -> None:
    for w, h in ((320, 240), (1280, 960)):
        ims = views(3, w, h)
        for size in ((518, 392), (574, 434), (256, 192)):
            for name, cv, pil in CASES:
                d = [np.abs(cv2.resize(im, size, interpolation=cv).astype(int)
                            - np.asarray(Image.fromarray(im).resize(size, pil)).astype(int)) for im in ims]
                print(f"{w}x{h} -> {size[0]}x{size[1]} {name}: max {max(x.max() for x in d)} "
                      f"mean {np.mean([x.mean() for x in d]):.2f} grey levels")


if __name__ == "__main__":
    main()
