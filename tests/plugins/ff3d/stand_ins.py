"""Shared by the FF3D adapter tests: analytic camera poses, stand-in modules for the packages that are not
installable here (so the conversion and re-anchoring are checked, not the networks), and the checks on an
adapter's output."""

import importlib.util
import sys

import numpy as np

from topobench.plugins.ff3d import convert as C

HAS_DA3 = importlib.util.find_spec("depth_anything_3") is not None


def rot(axis, angle):
    c, s = np.cos(angle), np.sin(angle)
    return {"x": np.array([[1, 0, 0], [0, c, -s], [0, s, c]]), "y": np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]),
            "z": np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])}[axis]


def random_rigid(rng, n):
    T = np.tile(np.eye(4), (n, 1, 1))
    for i in range(n):
        T[i, :3, :3] = rot("z", rng.uniform(-3, 3)) @ rot("y", rng.uniform(-3, 3)) @ rot("x", rng.uniform(-3, 3))
        T[i, :3, 3] = rng.normal(size=3)
    return T


def camera_c2w(pose_se2, height=1.2):
    """A forward-looking ground-robot camera (OpenCV axes: x right, y down, z forward) at SE(2) pose
    (x, y, θ) in a world with z up: camera z = robot forward, camera x = −(robot left), camera y = −up."""
    x, y, th = pose_se2
    fwd, left, up = np.array([np.cos(th), np.sin(th), 0]), np.array([-np.sin(th), np.cos(th), 0]), np.array([0, 0, 1.0])
    T = np.eye(4)
    T[:3, :3] = np.stack([-left, -up, fwd], axis=1)
    T[:3, 3] = [x, y, height]
    return T


def stand_in(monkeypatch, modules: dict[str, dict]):
    """Install stand-in modules (name → attributes) for a package that is not installable here."""
    import types

    for name, attrs in modules.items():
        parts = name.split(".")
        for i in range(1, len(parts)):
            parent = ".".join(parts[:i])
            if parent not in sys.modules or not isinstance(sys.modules[parent], types.ModuleType):
                monkeypatch.setitem(sys.modules, parent, types.ModuleType(parent))
        mod = types.ModuleType(name)
        for k, v in attrs.items():
            setattr(mod, k, v)
        monkeypatch.setitem(sys.modules, name, mod)


def truth(n=5, seed=4):
    """Analytic camera-to-world poses of a left-turning robot, in an arbitrary model frame at scale 0.3."""
    truth = np.array([[2.0, 1.0, 0.3], [2.5, 1.2, 0.45], [3.0, 1.6, 0.6], [1.5, 0.7, 0.1], [2.8, 2.0, 0.9]])[:n]
    c2w = np.stack([camera_c2w(p) for p in truth])
    G = random_rigid(np.random.default_rng(seed), 1)[0]
    out = G @ c2w
    out[:, :3, 3] *= 0.3
    return out


class StandInModel:
    """A stand-in network: records its input and returns what ``respond`` makes of it."""

    def __init__(self, respond):
        self.respond, self.seen = respond, []

    @classmethod
    def maker(cls, respond):
        holder = {}

        class Cls:
            @staticmethod
            def from_pretrained(path):
                holder["path"] = path
                holder["model"] = cls(respond)
                return holder["model"]

        return Cls, holder

    def eval(self):
        return self

    def to(self, device):
        return self

    def disable_multimodal(self):
        self.multimodal = False

    def __call__(self, x):
        self.seen.append(x)
        return self.respond(x)


def weights_dir(tmp_path):
    d = tmp_path / "hf"
    d.mkdir()
    (d / "model.safetensors").write_bytes(b"stand-in")
    (d / "config.json").write_text("{}")
    return str(d)


def check(out, c2w_native):
    want = C.reanchor(c2w_native)
    np.testing.assert_allclose(out.poses[np.isfinite(out.poses[:, 0, 0])],
                               want[np.isfinite(out.poses[:, 0, 0])], atol=1e-6)   # float32 outputs
    np.testing.assert_allclose(out.poses[0], np.eye(4), atol=1e-6)


def fast3r_inference(views, model, device, dtype, verbose=True, profiling=False):
    """Upstream's contract (fast3r/dust3r/inference_multiview.py at 33104d4): ``device.type`` is read, only the
    string "32" disables autocast, the dict comes back alone unless ``profiling``, and the forward may print
    each view's dataset/label/instance."""
    assert device.type == "cpu" and dtype == "32", (device, dtype)
    assert all({"dataset", "label", "instance"} <= set(v) for v in views)
    out = {"preds": views}
    return (out, {}) if profiling else out
