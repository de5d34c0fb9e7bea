"""``bench world preview``: a top-down map of the world with its traversals and sample images per condition."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def preview(dataset, output: Path, samples: int = 4) -> Path:
    """Write a PNG with the floor plan (walls, aliasing stretches, traversals) and an image strip per sequence."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    world = dataset.world
    seqs = dataset.map_sequences() + dataset.query_sequences()
    fig = plt.figure(figsize=(14, 4 + 1.6 * len(seqs)), dpi=90)
    ax = fig.add_axes([0.04, 1 - 3.6 / (4 + 1.6 * len(seqs)), 0.92, 3.3 / (4 + 1.6 * len(seqs))])
    for seg in world.segments:
        ax.plot([seg.p0[0], seg.p1[0]], [seg.p0[1], seg.p1[1]], "k-", lw=2)
    for k, al in enumerate(world.aliasing):
        for key in ("a", "b"):
            c = al[key]
            ax.add_patch(plt.Rectangle((c[0] - al["extent_m"] / 2, c[1] - 0.5), al["extent_m"], 1.0, alpha=0.25,
                                       color="C3", label="aliasing pair" if (k == 0 and key == "a") else None))
    for i, s in enumerate(seqs):
        p = s.poses
        ax.plot(p[:, 0], p[:, 1], "-", lw=1, color=f"C{i}", label=f"{s.name} ({s.condition}, {len(s)} frames)")
    ax.set_aspect("equal")
    ax.legend(loc="upper left", fontsize=7, ncol=2)
    ax.set_title(f"{dataset.name}  world {dataset.config.fingerprint}")
    h = 1.6 / (4 + 1.6 * len(seqs))
    for r, s in enumerate(seqs):
        idx = np.linspace(0, len(s) - 1, samples).astype(int)
        for c, i in enumerate(idx):
            a = fig.add_axes([0.04 + c * 0.92 / samples, 1 - 3.9 / (4 + 1.6 * len(seqs)) - (r + 1) * h,
                              0.92 / samples - 0.005, h * 0.95])
            a.imshow(s.frames[i].load_image())
            a.set_xticks([])
            a.set_yticks([])
            if c == 0:
                a.set_ylabel(s.name, fontsize=8)
    output = Path(output)
    output.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(output)
    plt.close(fig)
    return output
