"""planar_poses contracts only the forward axis of R0ᵀ R_i: the numbers of the full product, bit for bit."""

from __future__ import annotations

import numpy as np

from topobench.localization.metric import planar_poses


def test_planar_poses_is_the_full_relative_rotation_formula():
    rng = np.random.default_rng(3)
    for i in range(3000):
        n = int(rng.integers(1, 12))
        T = np.tile(np.eye(4), (n, 1, 1))
        q = rng.normal(size=(n, 4))
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        w, x, y, z = q.T     # random rotations (unit quaternions), or arbitrary matrices every other case
        R = np.stack([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                      [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                      [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]]).transpose(2, 0, 1)
        T[:, :3, :3] = R if i % 2 else rng.normal(size=(n, 3, 3))
        T[:, :3, 3] = rng.normal(size=(n, 3)) * rng.choice([1e-3, 1.0, 100.0])
        R0, t0 = T[0, :3, :3], T[0, :3, 3]
        f = np.einsum("ji,njk->nik", R0, T[:, :3, :3])[:, :, 2]
        rel_t = np.einsum("ji,nj->ni", R0, T[:, :3, 3] - t0)
        want = np.stack([rel_t[:, 2], -rel_t[:, 0], np.arctan2(-f[:, 0], f[:, 2])], axis=1)
        assert planar_poses(T).tobytes() == want.tobytes()
