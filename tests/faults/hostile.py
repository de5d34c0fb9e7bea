"""Hostile plugins for the boundary cases of issue 29: a descriptor, an FF3D model and a method that each break
their contract in the way ``mode`` says (``ok`` keeps it), and one that hangs."""

from __future__ import annotations

import hashlib
import time

import numpy as np

from topobench.harness.specs import Descriptor, FF3DModel, FF3DOutput
from topobench.plugins.methods.vpr_ff3d import VprFF3D


class HostileDescriptor(Descriptor):
    """Unit rows seeded by each image's pixels (deterministic, valid), then broken by ``mode``."""

    name = "hostile-desc"
    default_conf = {"mode": "ok", "dim": 16}
    calls = 0

    def __init__(self, mode: str, dim: int) -> None:
        self.mode, self.dim, self.calls = mode, dim, 0

    @property
    def fingerprint(self):
        return {"name": self.name, "mode": self.mode, "dim": self.dim}

    def describe(self, images):
        self.calls += 1
        rows = []
        for im in images:
            seed = int.from_bytes(hashlib.sha256(np.ascontiguousarray(im).tobytes()).digest()[:8], "little")
            v = np.random.default_rng(seed).normal(size=self.dim)
            rows.append(v / np.linalg.norm(v))
        out = np.array(rows, np.float32)
        m = self.mode
        if m == "nan":
            out[0, 0] = np.nan
        elif m == "inf":
            out[-1, 3] = np.inf
        elif m == "zero":
            out[1] = 0.0
        elif m == "int8":
            out = (out * 100).astype(np.int8)
        elif m == "unnormed":
            out *= 3.0
        elif m == "grow" and self.calls > 1:
            self.dim += 1                            # the dimension changes between calls
            out = np.hstack([out, np.zeros((len(out), 1), np.float32)])
        elif m == "short":
            out = out[:-1]
        elif m == "hang":
            time.sleep(60)
        elif m == "none":
            return None
        elif m == "float16":
            out = out.astype(np.float16)
        elif m == "cube":
            out = out[:, :, None]
        elif m == "lists":
            out = out.tolist()
        elif m == "bool":
            out = out > 0
        elif m == "negzero":
            out[:, :] = 0.0
            out[:, 0] = -1.0                        # unit rows, all pointing the same way: valid, if useless
        return out


class HostileFF3D(FF3DModel):
    """Random rigid poses, then broken by ``mode``."""

    name = "hostile-ff3d"
    input_size = (64, 48)
    default_conf = {"mode": "ok"}

    def __init__(self, mode: str) -> None:
        self.mode = mode

    @property
    def fingerprint(self):
        return {"name": self.name, "mode": self.mode}

    def infer(self, images, intrinsics=None):
        n = len(images)
        rng = np.random.default_rng(n)
        T = np.tile(np.eye(4), (n, 1, 1))
        for i in range(n):
            q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
            T[i, :3, :3] = q * np.sign(np.linalg.det(q))
            T[i, :3, 3] = rng.normal(size=3)
        if self.mode == "nonfinite":
            T[1, 0, 3] = np.inf
        elif self.mode == "sheared":
            T[1:, 0, 1] += 0.3                      # a shear: no longer a rotation
        elif self.mode == "views":
            T = T[:-1]                              # one view fewer than images
        elif self.mode == "hang":
            while True:                             # a pure-Python hang (interruptible)
                pass
        elif self.mode == "sleep":
            time.sleep(3600)                        # a blocking call (interrupted by the alarm)
        elif self.mode == "intposes":
            return FF3DOutput(np.tile(np.eye(4, dtype=np.int64), (n, 1, 1)))
        elif self.mode == "confshape":
            return FF3DOutput(T, np.ones(n + 2))
        elif self.mode == "rawarray":
            return T                                # a plain array, not FF3DOutput: allowed
        elif self.mode == "nanview":
            T[1] = np.nan                           # an unregistered view: the models' convention, valid
        elif self.mode == "mirror":
            T[1, :3, 0] *= -1                       # det −1: a reflection, not a rotation
        elif self.mode == "lastrow":
            T[1, 3] = [0.0, 0.0, 1.0, 1.0]
        elif self.mode == "swallow":
            for _ in range(5):                      # swallows the first alarms, then gives up
                try:
                    time.sleep(3600)
                except BaseException:
                    continue
        return FF3DOutput(T)


class HostileMethod(VprFF3D):
    """vpr-ff3d whose stream of estimates is broken by ``mode``."""

    default_conf = {"mode": "ok"}

    def __init__(self, mode: str = "ok") -> None:
        self.mode = mode

    def localize(self, deployable_map, query_stream, context):
        for k, est in enumerate(super().localize(deployable_map, query_stream, context)):
            if self.mode == "fewer" and k >= 3:
                return
            if self.mode == "unknown" and k == 2:
                est.index = 99999
            if self.mode == "nanpose" and k == 2:
                est.pose = np.array([np.nan, 0.0, 0.0])
            if self.mode == "npindex":
                est.index = np.int64(est.index)     # a numpy integer index: valid
            if self.mode == "listpose":
                est.pose = list(map(float, est.pose))
            if self.mode == "shortpose" and k == 2:
                est.pose = np.asarray(est.pose)[:2]
            if self.mode == "strpose" and k == 2:
                est.pose = np.array(["a", "b", "c"])
            if self.mode == "nothing":
                return
            yield est
            if self.mode == "repeat" and k == 1:
                yield est
        if self.mode == "extra":
            yield est
