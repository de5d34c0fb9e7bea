"""Official FF3D adapters: every pose conversion against analytic poses (SE(3) inverse, w2c → c2w, quaternion
order, pose-encoding decode, re-anchoring, planar projection with a yaw-sign check that catches a mirrored
chart), output validation, and Depth Anything 3 end to end on a randomly initialised small model built from
its packaged configuration (contract checks only: random weights give meaningless poses)."""

import importlib.util
import sys

import numpy as np
import pytest

from topobench.geometry import se2
from topobench.harness.errors import UserError
from topobench.harness.specs import FF3DFailure
from topobench.localization.metric import align_query, planar_poses
from topobench.plugins.ff3d import convert as C

HAS_DA3 = importlib.util.find_spec("depth_anything_3") is not None


def _rot(axis, angle):
    c, s = np.cos(angle), np.sin(angle)
    return {"x": np.array([[1, 0, 0], [0, c, -s], [0, s, c]]), "y": np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]),
            "z": np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])}[axis]


def _random_rigid(rng, n):
    T = np.tile(np.eye(4), (n, 1, 1))
    for i in range(n):
        T[i, :3, :3] = _rot("z", rng.uniform(-3, 3)) @ _rot("y", rng.uniform(-3, 3)) @ _rot("x", rng.uniform(-3, 3))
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


def test_se3_inverse_and_w2c_to_c2w_are_closed_form():
    T = _random_rigid(np.random.default_rng(0), 6)
    np.testing.assert_allclose(C.se3_inverse(T), np.linalg.inv(T), atol=1e-12)
    np.testing.assert_allclose(C.se3_inverse(T[:, :3, :]), np.linalg.inv(T), atol=1e-12)   # 3 × 4 input
    c2w = C.w2c_to_c2w(T)
    np.testing.assert_allclose(c2w[:, :3, 3], -np.einsum("nji,nj->ni", T[:, :3, :3], T[:, :3, 3]), atol=1e-12)
    with pytest.raises(FF3DFailure):
        C.homogeneous(np.zeros((3, 3, 3)))


def test_reanchor_makes_the_query_the_origin_and_keeps_relative_poses():
    rng = np.random.default_rng(1)
    T = _random_rigid(rng, 5)
    A = C.reanchor(T)
    np.testing.assert_allclose(A[0], np.eye(4), atol=1e-12)
    for i in range(5):
        for j in range(5):
            np.testing.assert_allclose(np.linalg.inv(A[i]) @ A[j], np.linalg.inv(T[i]) @ T[j], atol=1e-10)
    G = _random_rigid(rng, 1)[0]   # a different world frame (what a model's own reference view gives)
    np.testing.assert_allclose(C.reanchor(G @ T), A, atol=1e-10)
    np.testing.assert_allclose(C.reanchor(T, ref=2)[2], np.eye(4), atol=1e-12)


def test_quaternions_are_xyzw_scalar_last():
    th = 0.7
    q = np.array([0.0, 0.0, np.sin(th / 2), np.cos(th / 2)])   # rotation about z by θ, scalar last
    np.testing.assert_allclose(C.quat_xyzw_to_matrix(q)[0], _rot("z", th), atol=1e-12)
    q_wxyz_misread = np.array([np.cos(th / 2), 0.0, 0.0, np.sin(th / 2)])   # the same rotation written wxyz
    assert not np.allclose(C.quat_xyzw_to_matrix(q_wxyz_misread)[0], _rot("z", th), atol=1e-3)
    R = C.quat_xyzw_to_matrix(np.random.default_rng(2).normal(size=(20, 4)) * 3)   # unnormalised input
    np.testing.assert_allclose(np.einsum("nij,nkj->nik", R, R), np.tile(np.eye(3), (20, 1, 1)), atol=1e-12)
    assert np.allclose(np.linalg.det(R), 1.0)


def test_pose_encoding_decode():
    H, W = 378, 504
    fx, fy = 400.0, 380.0
    enc = np.array([[0.1, -0.2, 0.3, 0.0, np.sin(0.25), 0.0, np.cos(0.25),
                     2 * np.arctan(H / 2 / fy), 2 * np.arctan(W / 2 / fx)]])
    Rt, K = C.decode_pose_encoding(enc, (H, W))
    np.testing.assert_allclose(Rt[0, :, :3], _rot("y", 0.5), atol=1e-12)
    np.testing.assert_allclose(Rt[0, :, 3], [0.1, -0.2, 0.3])
    np.testing.assert_allclose(K[0], [[fx, 0, W / 2], [0, fy, H / 2], [0, 0, 1]], atol=1e-9)


def test_planar_projection_recovers_the_query_and_its_yaw_sign():
    # the robot turns left (θ grows, counter-clockwise from above) along an arc
    truth = np.array([[2.0, 1.0, 0.3], [2.5, 1.2, 0.45], [3.0, 1.6, 0.6], [1.5, 0.7, 0.1], [2.8, 2.0, 0.9]])
    c2w_world = np.stack([camera_c2w(p) for p in truth])
    # what a w2c model (DA3, VGGT) would return, in an arbitrary world frame and scale 0.37
    G = _random_rigid(np.random.default_rng(3), 1)[0]
    c2w_model = G @ c2w_world
    c2w_model[:, :3, 3] *= 0.37
    w2c = C.se3_inverse(c2w_model)
    T = C.validate_c2w(C.reanchor(C.w2c_to_c2w(w2c)))
    planar = planar_poses(T)
    # yaw in the query's frame = heading difference, left turns positive
    np.testing.assert_allclose(planar[:, 2], se2.wrap(truth[:, 2] - truth[0, 2]), atol=1e-9)
    assert planar[2, 2] > 0   # a left turn reads as positive yaw (a mirrored chart would flip it)
    al = align_query(planar, truth[1:])
    np.testing.assert_allclose(al.pose, truth[0], atol=1e-6)
    # the mirrored chart p = (z, x), yaw = atan2(f_x, f_z) is not a Sim(2) away: the fit cannot recover the query
    mirrored = planar * np.array([1.0, -1.0, -1.0])
    bad = align_query(mirrored, truth[1:])
    assert np.hypot(*(bad.pose[:2] - truth[0, :2])) > 0.05 or abs(se2.wrap(bad.pose[2] - truth[0, 2])) > 0.05


def test_validation_refuses_invalid_poses():
    T = np.tile(np.eye(4), (5, 1, 1))
    T[:, :3, 3] = np.arange(15).reshape(5, 3)
    T[2, 0, 0] = np.nan                                # non-finite
    T[3, :3, :3] = np.diag([1.0, 1.0, -1.0])           # a reflection, det −1
    T[4, :3, :3] *= 1.5                                # not orthonormal
    with pytest.raises(FF3DFailure, match="only 2 of 5"):
        C.validate_c2w(T)
    out = C.validate_c2w(T, min_views=2)
    assert np.isfinite(out[:2]).all() and np.isnan(out[2:]).all()
    ident = np.tile(np.eye(4), (4, 1, 1))
    ident[:, 0, 3] = [1e-3, 1.0, 2.0, 0.0]             # view 3 is exactly the identity: Fast3R's failed PnP
    ident[3] = np.eye(4)
    assert np.isnan(C.validate_c2w(ident, identity_is_failure=True)[3]).all()
    assert np.isfinite(C.validate_c2w(ident)[3]).all()
    # Fast3R estimates view 0 by PnP too: an exact identity there is a failed query, not the reference frame
    ident[0] = np.eye(4)
    with pytest.raises(FF3DFailure, match="query"):
        C.validate_c2w(ident, identity_is_failure=True)
    assert np.isfinite(C.validate_c2w(ident)[0]).all()
    q = T.copy()
    q[0, 0, 0] = np.inf
    with pytest.raises(FF3DFailure, match="query"):
        C.validate_c2w(q)
    # in the model's frame, before re-anchoring: the marker survives a w2c inverse, re-anchoring keeps NaN rows
    w2c = C.se3_inverse(_random_rigid(np.random.default_rng(5), 4))
    w2c[2] = np.eye(4)
    out = C.to_query_frame(w2c, "w2c", identity_is_failure=True)
    assert np.isnan(out[2]).all() and np.allclose(out[0], np.eye(4))
    np.testing.assert_allclose(out[[1, 3]], C.reanchor(C.w2c_to_c2w(w2c))[[1, 3]], atol=1e-10)


# ------------------------------------------------------------------------------------------------ DA3
def test_da3_without_its_package_is_a_clear_error(monkeypatch):
    from topobench.plugins.ff3d import da3

    monkeypatch.setitem(sys.modules, "depth_anything_3.cfg", None)
    with pytest.raises(UserError, match="pip install --no-deps depth-anything-3"):
        da3.DA3("da3-small", random_init=True)


def test_da3_input_size_rounds_to_multiples_of_14():
    from topobench.plugins.ff3d.da3 import da3_input_size

    assert da3_input_size(320, 240) == (504, 378) and da3_input_size(640, 480, 196) == (196, 154)  # 147 → tie → up
    assert da3_input_size(1920, 1080) == (504, 280)


@pytest.mark.skipif(not HAS_DA3, reason="depth-anything-3 is not installed (pip install --no-deps "
                    "depth-anything-3==0.1.1 && pip install 'topobench[da3]')")
def test_da3_small_end_to_end_on_random_weights(tmp_path, monkeypatch):
    import torch
    from safetensors.torch import save_file, save_model

    from topobench.plugins.ff3d.da3 import DA3, build_da3_network
    from topobench.testing import rendered_view_set

    monkeypatch.setenv("TOPOBENCH_WEIGHTS", str(tmp_path / "none"))
    with pytest.raises(UserError, match="da3-small needs its weights model.safetensors.*ff3d.weights"):
        DA3("da3-small")
    torch.manual_seed(0)
    net = build_da3_network("da3-small")
    assert sum(p.numel() for p in net.parameters()) == pytest.approx(34.30e6, abs=0.01e6)   # HF card: 34.3 M
    # the Hugging Face file holds the hub wrapper's state dict (keys under "model."), written by save_model,
    # which stores tied tensors (DA3's shared auxiliary head convolutions) under one name only
    wrapper = torch.nn.Module()
    wrapper.model = net
    save_model(wrapper, str(tmp_path / "model.safetensors"))
    model = DA3("da3-small", weights=str(tmp_path), device="cpu", process_res=196)
    images = rendered_view_set(3)[0]
    out = model.infer(images)
    T = out.poses
    assert T.shape == (3, 4, 4) and T.dtype == np.float64
    np.testing.assert_allclose(T[0], np.eye(4), atol=1e-5)   # re-anchored on the query
    for t in T[np.isfinite(T[:, 0, 0])]:
        np.testing.assert_allclose(t[:3, :3] @ t[:3, :3].T, np.eye(3), atol=1e-4)
    assert out.confidence.shape == (3,) and 0 <= out.confidence.min() and out.confidence.max() == pytest.approx(1.0)
    assert model.preprocess(images).shape == (1, 3, 3, 154, 196)
    assert len(model.fingerprint["weights_sha256"]) == 64 and model.dtype == "float32"
    # strict: a file with a missing tensor is refused, naming it
    state = {f"model.{k}": v.contiguous().clone() for k, v in net.state_dict().items()}
    state.pop(next(iter(state)))
    bad = tmp_path / "bad"
    bad.mkdir()
    save_file(state, str(bad / "model.safetensors"))
    with pytest.raises(UserError, match="missing"):
        DA3("da3-small", weights=str(bad), device="cpu").infer(images)
    with pytest.raises(FF3DFailure, match="at least 3"):
        model.infer(images[:2])
    # bench weights: listed with its direct URL, verified by a strict load into the packaged architecture
    from tests.conftest import run_bench

    (tmp_path / "w" / "da3-small").mkdir(parents=True)
    (tmp_path / "w" / "da3-small" / "model.safetensors").write_bytes((tmp_path / "model.safetensors").read_bytes())
    (tmp_path / "w" / "da3-base").mkdir()
    (tmp_path / "w" / "da3-base" / "model.safetensors").write_bytes((tmp_path / "model.safetensors").read_bytes())
    env = {"TOPOBENCH_WEIGHTS": str(tmp_path / "w")}
    listing = run_bench("weights", "list", "--preset", "da3-small", env=env)
    assert "huggingface.co/depth-anything/DA3-SMALL/resolve/main/model.safetensors" in listing.stdout
    ok = run_bench("weights", "verify", "--preset", "da3-small", env=env)
    assert ok.returncode == 0 and "strict load ok" in ok.stdout, ok.stdout + ok.stderr
    wrong = run_bench("weights", "verify", "--preset", "da3-base", env=env)   # a small file under the base preset
    assert wrong.returncode == 1 and "FAILS" in wrong.stdout
    # presets of one repository share the file: da3-large-rays finds da3-large's copy, fetch skips it
    from topobench.plugins.ff3d.da3 import weight_spec
    from topobench.plugins.weights import find_weights

    (tmp_path / "w" / "da3-large").mkdir()
    (tmp_path / "w" / "da3-large" / "model.safetensors").write_bytes(b"x")
    monkeypatch.setenv("TOPOBENCH_WEIGHTS", str(tmp_path / "w"))
    assert find_weights(weight_spec("da3-large-rays")) == tmp_path / "w" / "da3-large" / "model.safetensors"
    skip = run_bench("weights", "fetch", "--preset", "da3-large-rays", env={**env, "TOPOBENCH_OFFLINE": "1"})
    assert skip.returncode == 0 and "already present at" in skip.stdout
    # the *-rays presets' path: poses from the ray head (RANSAC rotation fit) instead of the camera decoder
    rays = DA3("da3-small", weights=str(tmp_path), device="cpu", process_res=196)
    rays.use_ray_pose = True
    T = rays.infer(images).poses
    np.testing.assert_allclose(T[0], np.eye(4), atol=1e-5)
    assert rays.fingerprint["use_ray_pose"] is True


@pytest.mark.skipif(not HAS_DA3, reason="depth-anything-3 is not installed")
def test_pose_encoding_decode_equals_the_packages():
    """decode_pose_encoding (quaternion order xyzw, FoV → focal) against depth-anything-3's own
    pose_encoding_to_extri_intri — the decode VGGT and DA3's camera decoder share."""
    import torch
    from depth_anything_3.model.utils.transform import pose_encoding_to_extri_intri

    rng = np.random.default_rng(11)
    q = rng.normal(size=(1, 7, 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    enc = np.concatenate([rng.normal(size=(1, 7, 3)), q, rng.uniform(0.5, 2.0, (1, 7, 2))], axis=-1)
    Rt_pkg, K_pkg = pose_encoding_to_extri_intri(torch.from_numpy(enc), (378, 504))
    Rt, K = C.decode_pose_encoding(enc[0], (378, 504))
    np.testing.assert_allclose(Rt, Rt_pkg[0].numpy(), atol=1e-12)
    np.testing.assert_allclose(K, K_pkg[0].double().numpy(), rtol=1e-6)


@pytest.mark.skipif(not HAS_DA3, reason="depth-anything-3 is not installed")
@pytest.mark.parametrize("size", [(320, 240), (640, 480), (504, 378), (1241, 376), (300, 500)])
def test_da3_preprocessing_equals_the_packages_input_processor(monkeypatch, size):
    """Our resize + normalisation against depth-anything-3's own InputProcessor (upper_bound_resize, 504).
    It needs torchvision only for ToTensor / Normalize (and imageio, tqdm only for its parallel helpers): without
    them, stand-ins with torchvision's documented arithmetic, so that the package's resizing code — the part
    that matters — runs as published."""
    import types

    import torch

    from topobench.plugins.ff3d.da3 import DA3, MEAN, STD

    if importlib.util.find_spec("torchvision") is None:
        tv = types.ModuleType("torchvision")
        tr = types.ModuleType("torchvision.transforms")

        class ToTensor:   # PIL RGB uint8 → (3, H, W) float in [0, 1]
            def __call__(self, img):
                return torch.from_numpy(np.array(img)).permute(2, 0, 1).float().div(255.0)

        class Normalize:
            def __init__(self, mean, std):
                self.mean, self.std = torch.tensor(mean).view(3, 1, 1), torch.tensor(std).view(3, 1, 1)

            def __call__(self, x):
                return (x - self.mean) / self.std

        tr.ToTensor, tr.Normalize = ToTensor, Normalize
        tv.transforms = tr
        monkeypatch.setitem(sys.modules, "torchvision", tv)
        monkeypatch.setitem(sys.modules, "torchvision.transforms", tr)
    for name in ("imageio", "tqdm"):   # imported by its parallel helpers, unused when sequential
        if importlib.util.find_spec(name) is None:
            mod = types.ModuleType(name)
            mod.tqdm = lambda iterable, **kw: iterable   # a progress bar that shows nothing
            monkeypatch.setitem(sys.modules, name, mod)
    from depth_anything_3.utils.io.input_processor import InputProcessor

    assert tuple(InputProcessor.NORMALIZE.mean.flatten().tolist()) == pytest.approx(MEAN)
    assert tuple(InputProcessor.NORMALIZE.std.flatten().tolist()) == pytest.approx(STD)
    rng = np.random.default_rng(0)
    w, h = size
    images = [rng.integers(0, 256, (h, w, 3), dtype=np.uint8) for _ in range(2)]
    official, _, _ = InputProcessor()(images, process_res=504, process_res_method="upper_bound_resize",
                                      sequential=True)
    ours = DA3.preprocess(types.SimpleNamespace(process_res=504), images)[0]
    assert tuple(ours.shape) == tuple(official.shape)
    torch.testing.assert_close(ours, official.float(), atol=1e-5, rtol=0)


@pytest.mark.skipif(not HAS_DA3, reason="depth-anything-3 is not installed")
def test_every_da3_preset_can_import_what_its_network_is_built_from(monkeypatch):
    """The giant configurations build a Gaussian-splatting adapter whose module imports evo: every module a
    preset's configuration names must import with the da3 extra (building the giants takes ~30 s each here)."""
    import importlib

    from topobench.plugins.ff3d.da3 import DA3_PRESETS, build_da3_network, config_modules

    for preset, (config, *_rest) in DA3_PRESETS.items():
        mods = config_modules(config)
        assert mods and all(m.startswith("depth_anything_3.") for m in mods), preset
        for m in mods:
            importlib.import_module(m)
    assert "depth_anything_3.model.gs_adapter" in config_modules("da3-giant")
    assert "depth_anything_3.model.gs_adapter" not in config_modules("da3-small")
    # a module that cannot be imported is one clear error naming it and the install command
    blocked = config_modules("da3-small")[-1]
    monkeypatch.setitem(sys.modules, blocked, None)
    with pytest.raises(UserError, match=f"imports '{blocked}'.*topobench\\[da3\\]"):
        build_da3_network("da3-small")


@pytest.mark.skipif(not HAS_DA3, reason="depth-anything-3 is not installed")
def test_da3_conformance_with_real_weights_when_present():
    from topobench.plugins.ff3d.da3 import weight_spec
    from topobench.plugins.weights import find_weights
    from topobench.testing import check_ff3d, rendered_view_set

    if find_weights(weight_spec("da3-small")) is None:
        pytest.skip("no DA3-SMALL weights here (model.safetensors from huggingface.co/depth-anything/DA3-SMALL)")
    from topobench.plugins.ff3d.da3 import DA3

    images, poses, K = rendered_view_set(8)
    check_ff3d(DA3("da3-small"), images, poses, np.repeat(K[None], len(images), 0))


def test_bench_perf_ff3d_reports_latency_with_device_and_dtype(tmp_path):
    import json

    from tests.conftest import run_bench

    proc = run_bench("perf", "ff3d", "--ff3d", "opencv-sfm", "--views", "4", "--repeat", "2", "--json",
                     tmp_path / "lat.json")
    assert proc.returncode == 0, proc.stderr
    (row,) = json.loads((tmp_path / "lat.json").read_text())
    assert row["model"] == "opencv-sfm" and row["views"] == 4 and row["repeat"] == 2
    assert row["device"] == "cpu" and row["dtype"] == "float32" and row["weights"] == "loaded"
    assert 0 < row["min_ms"] <= row["median_ms"] <= row["max_ms"]
    assert "median [ms]" in proc.stdout
    bad = run_bench("perf", "ff3d", "--set", "filter.alpha=0.5")   # not an FF3D key
    assert bad.returncode == 2 and "ff3d.KEY=VALUE" in bad.stderr


# ------------------------------------------------------------------------- the GitHub-installed families
def _stand_in(monkeypatch, modules: dict[str, dict]):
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


def _truth(n=5, seed=4):
    """Analytic camera-to-world poses of a left-turning robot, in an arbitrary model frame at scale 0.3."""
    truth = np.array([[2.0, 1.0, 0.3], [2.5, 1.2, 0.45], [3.0, 1.6, 0.6], [1.5, 0.7, 0.1], [2.8, 2.0, 0.9]])[:n]
    c2w = np.stack([camera_c2w(p) for p in truth])
    G = _random_rigid(np.random.default_rng(seed), 1)[0]
    out = G @ c2w
    out[:, :3, 3] *= 0.3
    return out


class _Model:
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


def _weights_dir(tmp_path):
    d = tmp_path / "hf"
    d.mkdir()
    (d / "model.safetensors").write_bytes(b"stand-in")
    (d / "config.json").write_text("{}")
    return str(d)


def _check(out, c2w_native):
    want = C.reanchor(c2w_native)
    np.testing.assert_allclose(out.poses[np.isfinite(out.poses[:, 0, 0])],
                               want[np.isfinite(out.poses[:, 0, 0])], atol=1e-6)   # float32 outputs
    np.testing.assert_allclose(out.poses[0], np.eye(4), atol=1e-6)


def test_vggt_adapter_inverts_w2c_and_feeds_518_wide_unit_range_images(monkeypatch, tmp_path):
    import torch

    from topobench.plugins.ff3d import hub

    c2w = _truth()
    Cls, holder = _Model.maker(lambda x: {"pose_enc": torch.zeros(1, x.shape[1], 9)})
    decode_calls = []

    def decode(pose_enc, hw):
        decode_calls.append(tuple(hw))
        return torch.from_numpy(C.se3_inverse(c2w)[None, :, :3, :]), None   # VGGT: camera-from-world

    _stand_in(monkeypatch, {"vggt.models.vggt": {"VGGT": Cls}, "vggt.utils.pose_enc": {"pose_encoding_to_extri_intri":
                                                                                      decode}})
    images = [np.full((240, 320, 3), 255, np.uint8)] * 5
    model = hub.create("vggt", weights=_weights_dir(tmp_path), device="cpu")
    out = model.infer(images)
    _check(out, c2w)
    x = holder["model"].seen[0]
    assert tuple(x.shape) == (1, 5, 3, 392, 518) and decode_calls == [(392, 518)] and float(x.max()) == 1.0
    assert holder["path"].endswith("hf")
    assert hub.vggt_size(320, 480) == (518, 784, 518)   # portrait: centre-cropped to 518


def test_pi3_adapters_reanchor_c2w_and_respect_the_pixel_limit(monkeypatch, tmp_path):
    import torch

    from topobench.plugins.ff3d import hub

    c2w = _truth()
    Cls, holder = _Model.maker(lambda x: {"camera_poses": torch.from_numpy(c2w)[None]})
    _stand_in(monkeypatch, {"pi3.models.pi3": {"Pi3": Cls}, "pi3.models.pi3x": {"Pi3X": Cls}})
    images = [np.zeros((240, 320, 3), np.uint8)] * 5
    for preset in ("pi3", "pi3x"):
        (tmp_path / preset).mkdir()
        out = hub.create(preset, weights=_weights_dir(tmp_path / preset), device="cpu").infer(images)
        _check(out, c2w)
    W, H = hub.pi3_size(320, 240)
    assert W % 14 == 0 and H % 14 == 0 and W * H <= 255_000 and abs(W / H - 4 / 3) < 0.05
    assert tuple(holder["model"].seen[0].shape) == (1, 5, 3, H, W)
    assert getattr(holder["model"], "multimodal", True) is False   # π³-X's multimodal branches switched off


def test_mapanything_adapter_reads_per_view_c2w(monkeypatch, tmp_path):
    import torch

    from topobench.plugins.ff3d import hub

    c2w = _truth()
    seen = {}

    class MA:
        @staticmethod
        def from_pretrained(path):
            return MA()

        def eval(self):
            return self

        def to(self, d):
            return self

        def infer(self, views, **kw):
            seen.update(kw, n=len(views), norm=views[0]["data_norm_type"])
            return [{"camera_poses": torch.from_numpy(c2w[i])[None]} for i in range(len(views))]

    _stand_in(monkeypatch, {"mapanything.models": {"MapAnything": MA},
                            "mapanything.utils.image": {"preprocess_inputs": lambda views: views}})
    out = hub.create("mapanything", weights=_weights_dir(tmp_path), device="cpu").infer(
        [np.zeros((240, 320, 3), np.uint8)] * 5)
    _check(out, c2w)
    assert seen["n"] == 5 and seen["norm"] == ["dinov2"] and seen["use_amp"] is False and seen["amp_dtype"] == "fp32"


def _fast3r_inference(views, model, device, dtype, verbose=True, profiling=False):
    """Upstream's contract (fast3r/dust3r/inference_multiview.py at 33104d4): ``device.type`` is read, only the
    string "32" disables autocast, the dict comes back alone unless ``profiling``, and the forward may print
    each view's dataset/label/instance."""
    assert device.type == "cpu" and dtype == "32", (device, dtype)
    assert all({"dataset", "label", "instance"} <= set(v) for v in views)
    out = {"preds": views}
    return (out, {}) if profiling else out


def test_fast3r_identity_marker_is_a_failed_view(monkeypatch, tmp_path):
    from topobench.plugins.ff3d import hub

    c2w = _truth()
    returned = [c2w[i] for i in range(5)]
    returned[3] = np.eye(4)   # Fast3R's failed PnP
    Cls, holder = _Model.maker(None)
    calls = {}

    class Module:
        @staticmethod
        def load_for_inference(model):
            calls["prepared"] = True

        @staticmethod
        def estimate_camera_poses(preds, **kw):
            calls.update(kw)
            return [returned], None

    def load_images(paths, size, verbose):
        calls["files"] = [Path(p).name for p in paths]
        assert all(Path(p).exists() for p in paths)
        return [{"img": None, "idx": i, "instance": str(i)} for i in range(len(paths))]   # upstream's keys

    from pathlib import Path

    _stand_in(monkeypatch, {"fast3r.models.fast3r": {"Fast3R": Cls},
                            "fast3r.models.multiview_dust3r_module": {"MultiViewDUSt3RLitModule": Module},
                            "fast3r.dust3r.inference_multiview": {"inference": _fast3r_inference},
                            "fast3r.dust3r.utils.image": {"load_images": load_images}})
    out = hub.create("fast3r", weights=_weights_dir(tmp_path), device="cpu").infer(
        [np.zeros((240, 320, 3), np.uint8)] * 5)
    assert np.isnan(out.poses[3]).all() and out.confidence[3] == 0
    _check(out, np.stack(returned))
    assert calls["prepared"] and calls["files"] == [f"{i:04d}.png" for i in range(5)]
    assert calls["focal_length_estimation_method"] == "first_view_from_global_head"


def test_dust3r_runs_the_complete_pair_graph_and_global_alignment(monkeypatch, tmp_path):
    import torch

    from topobench.plugins.ff3d import hub

    c2w = _truth()
    log = {}

    class Scene:
        def compute_global_alignment(self, **kw):
            log["ga"] = kw
            log["grad"] = torch.is_grad_enabled() and not torch.is_inference_mode_enabled()

        def get_im_poses(self):
            return torch.from_numpy(c2w)

    def make_pairs(views, scene_graph, prefilter, symmetrize):
        log["graph"] = (scene_graph, symmetrize)
        return [(a, b) for a in views for b in views if a != b]

    def inference(pairs, model, device, batch_size, verbose):
        log["pairs"] = len(pairs)
        return pairs

    Cls, _ = _Model.maker(None)
    _stand_in(monkeypatch, {"dust3r.model": {"AsymmetricCroCo3DStereo": Cls},
                            "dust3r.utils.image": {"load_images": lambda p, size, verbose: list(range(len(p)))},
                            "dust3r.image_pairs": {"make_pairs": make_pairs},
                            "dust3r.inference": {"inference": inference},
                            "dust3r.cloud_opt": {"global_aligner": lambda out, device, mode, verbose: Scene(),
                                                 "GlobalAlignerMode": type("M", (), {"PointCloudOptimizer": 1})}})
    out = hub.create("dust3r", weights=_weights_dir(tmp_path), device="cpu").infer(
        [np.zeros((240, 320, 3), np.uint8)] * 5)
    _check(out, c2w)
    assert log["graph"] == ("complete", True) and log["pairs"] == 20
    assert log["ga"] == {"init": "mst", "niter": 300, "schedule": "cosine", "lr": 0.01} and log["grad"]


def test_hub_adapters_without_package_or_weights_say_what_to_do(tmp_path, monkeypatch):
    from topobench.plugins.ff3d import hub

    for preset in ("vggt", "pi3x", "mapanything", "fast3r", "dust3r", "zipmap"):
        if importlib.util.find_spec(hub.PACKAGE_OF[preset]) is None:
            with pytest.raises(UserError, match="install it with"):
                hub.create(preset)
    Cls, _ = _Model.maker(None)
    _stand_in(monkeypatch, {"pi3.models.pi3": {"Pi3": Cls}})
    monkeypatch.setenv("TOPOBENCH_WEIGHTS", str(tmp_path))
    monkeypatch.setenv("HF_HOME", str(tmp_path / "hf-home"))
    with pytest.raises(UserError, match=r"pi3 needs its weights model\.safetensors.*huggingface\.co/yyfz233/Pi3"):
        hub.create("pi3")


# ------------------------------------------------------------------------------------------------- ZipMap
def _zipmap_stand_in(monkeypatch, c2w):
    """A real (tiny) torch module under ZipMap's import path: its state dict loads for real, its forward
    records the input and calls a ``torch.compile``d function with a counting backend."""
    import torch

    seen = {"compiled": 0, "configs": []}

    def backend(gm, example_inputs):
        seen["compiled"] += 1
        return gm.forward

    @torch.compile(backend=backend)
    def ttt_update(x):   # stands for ZipMap's compiled test-time-training step
        return x * 2.0 + 1.0

    class ZipMap(torch.nn.Module):
        def __init__(self, **config):
            super().__init__()
            seen["configs"].append(config)
            self.camera_head = torch.nn.Linear(4, 9)
            self.depth_head = torch.nn.Linear(4, 2)

        def forward(self, images):
            seen["x"] = images
            ttt_update(torch.ones(3))
            return {"pose_enc": torch.zeros(1, images.shape[1], 9)}

    def decode(pose_enc, hw):
        seen["hw"] = tuple(hw)
        return torch.from_numpy(C.se3_inverse(c2w)[None, :, :3, :]), None   # ZipMap: camera-from-world

    _stand_in(monkeypatch, {"zipmap.models.ZipMap": {"ZipMap": ZipMap},
                            "zipmap.utils.pose_enc": {"pose_encoding_to_extri_intri": decode}})
    return ZipMap, seen


def test_zipmap_adapter_builds_the_demo_config_inverts_w2c_and_loads_the_checkpoint(monkeypatch, tmp_path):
    import torch

    from topobench.plugins.ff3d import hub

    c2w = _truth()
    ZipMap, seen = _zipmap_stand_in(monkeypatch, c2w)
    monkeypatch.setenv("TOPOBENCH_WEIGHTS", str(tmp_path / "none"))
    monkeypatch.setenv("HF_HOME", str(tmp_path / "hf-home"))
    with pytest.raises(UserError, match=r"checkpoint_aff_inv\.pt.*huggingface\.co/coast01/ZipMap/resolve/main/"
                                        r"checkpoint_aff_inv\.pt"):
        hub.create("zipmap")
    torch.manual_seed(1)
    net = ZipMap()
    model_sd = {k: v.clone() for k, v in net.state_dict().items()}
    ema_sd = {k: v + 1.0 for k, v in model_sd.items()}
    ckpt = tmp_path / "checkpoint_aff_inv.pt"
    torch.save({"model": model_sd, "ema": ema_sd, "epoch": 3}, ckpt)
    images = [np.full((240, 320, 3), 255, np.uint8)] * 5
    model = hub.create("zipmap", weights=str(ckpt), device="cpu")
    out = model.infer(images)
    _check(out, c2w)
    assert tuple(seen["x"].shape) == (1, 5, 3, 392, 518) and seen["hw"] == (392, 518) and float(seen["x"].max()) == 1
    cfg = seen["configs"][-1]
    assert cfg["other_config"]["affine_invariant"] is True and cfg["ttt_config"]["params"]["head_dim"] == 1024
    torch.testing.assert_close(model.model().camera_head.weight, model_sd["camera_head.weight"])
    assert seen["compiled"] == 0   # "auto" on CPU: the compiled layers run eagerly
    assert model.fingerprint["ema"] is False and len(model.fingerprint["weights_sha256"]) == 64
    # the EMA weights on request
    ema = hub.create("zipmap", weights=str(ckpt), device="cpu", ema=True)
    torch.testing.assert_close(ema.model().camera_head.weight, ema_sd["camera_head.weight"])
    assert ema.fingerprint != model.fingerprint
    # the reference-view checkpoint runs with affine_invariant off
    ref = tmp_path / "checkpoint_with_ref_view.pt"
    torch.save({"model": model_sd}, ref)
    hub.create("zipmap-ref", weights=str(ref), device="cpu").infer(images)
    assert seen["configs"][-1]["other_config"]["affine_invariant"] is False
    with pytest.raises(UserError, match="no 'ema'"):
        hub.create("zipmap-ref", weights=str(ref), device="cpu", ema=True).infer(images)
    # "on" compiles even on CPU
    hub.create("zipmap", weights=str(ckpt), device="cpu", compile="on").infer(images)
    assert seen["compiled"] == 1


def test_zipmap_refuses_missing_tensors_and_reports_unexpected_ones(monkeypatch, tmp_path, capsys):
    import torch

    from topobench.plugins.ff3d import hub

    ZipMap, _ = _zipmap_stand_in(monkeypatch, _truth())
    sd = ZipMap().state_dict()
    images = [np.zeros((240, 320, 3), np.uint8)] * 5
    extra = tmp_path / "extra.pt"
    torch.save({"model": {**sd, "nvs_head.weight": torch.zeros(3)}}, extra)   # a head this config does not build
    model = hub.create("zipmap", weights=str(extra), device="cpu")
    model.infer(images)
    assert model.dropped == ["nvs_head.weight"]
    with pytest.raises(UserError, match="unexpected nvs_head.weight"):
        hub.create("zipmap", weights=str(extra), device="cpu", unexpected="error").infer(images)
    short = tmp_path / "short.pt"
    torch.save({"model": {k: v for k, v in sd.items() if not k.startswith("depth_head")}}, short)
    with pytest.raises(UserError, match="missing depth_head.weight"):
        hub.create("zipmap", weights=str(short), device="cpu").infer(images)
    with pytest.raises(UserError, match="ff3d.compile"):
        hub.create("zipmap", weights=str(extra), compile="sometimes")
    # bench weights verify loads it through the adapter (in process: the stand-in package lives here)
    from topobench.cli import main

    (tmp_path / "w" / "zipmap").mkdir(parents=True)
    (tmp_path / "w" / "zipmap" / "checkpoint_aff_inv.pt").write_bytes(short.read_bytes())
    monkeypatch.setenv("TOPOBENCH_WEIGHTS", str(tmp_path / "w"))
    assert main(["weights", "verify", "--preset", "zipmap"]) == 1
    assert "FAILS" in capsys.readouterr().out
    (tmp_path / "w" / "zipmap" / "checkpoint_aff_inv.pt").write_bytes(extra.read_bytes())
    assert main(["weights", "verify", "--preset", "zipmap"]) == 0
    assert "1 the configuration does not build dropped (e.g. nvs_head.weight)" in capsys.readouterr().out


def test_zipmap_presets_are_registered_with_their_keys(monkeypatch):
    from topobench.harness.registry import build_registry

    reg = build_registry(entry_points=False)
    for preset in ("zipmap", "zipmap-ref"):
        entry = reg.get("ff3d", preset)
        conf = entry.default_conf()
        assert conf["preset"] == preset and {"ema", "compile", "unexpected", "random_init", "config"} <= set(conf)
        if importlib.util.find_spec("zipmap") is None:
            assert entry.status_text().startswith("needs package: git clone https://github.com/TooCoolLa/ZipMap")


# ------------------------------------------------------------------------------------------- random init
def test_random_init_builds_the_documented_architecture_without_weights(monkeypatch, tmp_path):
    import json

    import torch

    from topobench.plugins.ff3d import hub

    built = []

    class Net(torch.nn.Module):
        def __init__(self, **kw):
            super().__init__()
            built.append(kw)
            self.w = torch.nn.Linear(2, 2)

        def forward(self, x):
            return {"camera_poses": torch.from_numpy(_truth())[None]}

    _stand_in(monkeypatch, {"pi3.models.pi3x": {"Pi3X": Net}, "vggt.models.vggt": {"VGGT": Net},
                            "vggt.utils.pose_enc": {"pose_encoding_to_extri_intri": None},
                            "mapanything.models": {"MapAnything": Net},
                            "mapanything.utils.image": {"preprocess_inputs": None}})
    monkeypatch.setenv("TOPOBENCH_WEIGHTS", str(tmp_path / "none"))
    monkeypatch.setenv("HF_HOME", str(tmp_path / "hf-home"))
    a = hub.create("pi3x", random_init=True, device="cpu")   # no weights anywhere: not an error
    _check(a.infer([np.zeros((240, 320, 3), np.uint8)] * 5), _truth())
    assert built == [{"use_multimodal": False}]
    b = hub.create("pi3x", random_init=True, device="cpu")
    torch.testing.assert_close(a.model().w.weight, b.model().w.weight)   # seeded: the same network twice
    assert a.fingerprint["weights_sha256"] == "random-init" and a.random_init
    hub.create("vggt", random_init=True, device="cpu").model()   # VGGT-1B is VGGT()'s defaults
    assert built[-1] == {}
    # MapAnything's released configuration is not known without its config.json: say so
    with pytest.raises(UserError, match=r"ff3d\.config=config\.json.*huggingface\.co/facebook/map-anything"):
        hub.create("mapanything", random_init=True)
    cfg = tmp_path / "config.json"
    cfg.write_text(json.dumps({"img_size": 518, "embed_dim": 1024}))
    hub.create("vggt", random_init=True, config=str(cfg), device="cpu").model()
    assert built[-1] == {"img_size": 518, "embed_dim": 1024}
    cfg.write_text("[1, 2]")
    with pytest.raises(UserError, match="not an object"):
        hub.create("vggt", random_init=True, config=str(cfg))


# ------------------------------------------------------------------ conformance through stand-in networks
def _oracle_modules(preset, c2w_model):
    """Stand-in modules for ``preset`` whose network answers with ``c2w_model`` (an arbitrary frame and scale)
    in the family's native convention — so the plugin conformance check exercises the adapter's whole path
    (input, native decode, w2c/c2w, re-anchoring, validation) without the real network."""
    import torch

    w2c = torch.from_numpy(C.se3_inverse(c2w_model))
    c2w = torch.from_numpy(c2w_model)

    class Net(torch.nn.Module):
        def __init__(self, **kw):
            super().__init__()

        @classmethod
        def from_pretrained(cls, path):
            return cls()

        def forward(self, x):
            return {"pose_enc": torch.zeros(1, x.shape[1], 9), "camera_poses": c2w[None]}

        def infer(self, views, **kw):
            return [{"camera_poses": c2w[i][None]} for i in range(len(views))]

    decode = {"pose_encoding_to_extri_intri": lambda enc, hw: (w2c[None, :, :3, :], None)}
    loader = {"load_images": lambda paths, size, verbose: list(paths)}
    scene = type("Scene", (), {"compute_global_alignment": lambda self, **kw: None,
                               "get_im_poses": lambda self: c2w})
    module = type("Module", (), {"load_for_inference": staticmethod(lambda m: None),
                                 "estimate_camera_poses": staticmethod(lambda preds, **kw: ([list(c2w_model)], None))})
    return {
        "vggt": {"vggt.models.vggt": {"VGGT": Net}, "vggt.utils.pose_enc": decode},
        "pi3": {"pi3.models.pi3": {"Pi3": Net}}, "pi3x": {"pi3.models.pi3x": {"Pi3X": Net}},
        "mapanything": {"mapanything.models": {"MapAnything": Net},
                        "mapanything.utils.image": {"preprocess_inputs": lambda views: views}},
        "fast3r": {"fast3r.models.fast3r": {"Fast3R": Net}, "fast3r.dust3r.utils.image": {
                   "load_images": lambda paths, size, verbose: [{"instance": str(i)} for i in range(len(paths))]},
                   "fast3r.models.multiview_dust3r_module": {"MultiViewDUSt3RLitModule": module},
                   "fast3r.dust3r.inference_multiview": {"inference": _fast3r_inference}},
        "dust3r": {"dust3r.model": {"AsymmetricCroCo3DStereo": Net}, "dust3r.utils.image": loader,
                   "dust3r.image_pairs": {"make_pairs": lambda views, **kw: views},
                   "dust3r.inference": {"inference": lambda pairs, model, device, batch_size, verbose: pairs},
                   "dust3r.cloud_opt": {"global_aligner": lambda out, **kw: scene(),
                                        "GlobalAlignerMode": type("M", (), {"PointCloudOptimizer": 1})}},
        "zipmap": {"zipmap.models.ZipMap": {"ZipMap": Net}, "zipmap.utils.pose_enc": decode},
    }[preset]


@pytest.mark.parametrize("preset", ["vggt", "pi3", "pi3x", "mapanything", "fast3r", "dust3r", "zipmap"])
def test_hub_adapters_pass_the_plugin_conformance_check(preset, monkeypatch, tmp_path):
    """check_ff3d on rendered views, the network replaced by one that answers with the views' true cameras in
    a random frame at scale 0.4 in the family's convention; a mirrored answer (a flipped camera x axis, what a
    wrong axis convention gives) must fail it."""
    import torch

    from topobench.plugins.ff3d import hub
    from topobench.testing import check_ff3d, rendered_view_set

    images, poses, K = rendered_view_set(6)
    G = _random_rigid(np.random.default_rng(7), 1)[0]
    c2w = G @ np.stack([camera_c2w(p) for p in poses])
    c2w[:, :3, 3] *= 0.4
    _stand_in(monkeypatch, _oracle_modules(preset, c2w))
    if preset == "zipmap":
        ckpt = tmp_path / "checkpoint_aff_inv.pt"
        torch.save({"model": {}}, ckpt)
        weights = str(ckpt)
    else:
        weights = _weights_dir(tmp_path)
    model = hub.create(preset, weights=weights, device="cpu")
    check_ff3d(model, images, poses, np.repeat(K[None], len(images), 0))
    flip = np.diag([-1.0, 1.0, 1.0, 1.0])   # camera x mirrored: det −1 is refused, so mirror the world too
    mirrored = flip @ c2w @ flip
    _stand_in(monkeypatch, _oracle_modules(preset, mirrored))
    bad = hub.create(preset, weights=weights, device="cpu")
    with pytest.raises(AssertionError, match="error"):
        check_ff3d(bad, images, poses, np.repeat(K[None], len(images), 0))


def test_bench_run_refuses_an_unavailable_ff3d_before_any_work(tmp_path):
    """Like a descriptor without weights: an FF3D model without its package or with a bad key stops the run
    with one message before the dataset is generated or anything is written; allom alone needs no FF3D."""
    from tests.conftest import run_bench

    out = tmp_path / "r"
    missing = run_bench("run", "--method", "ours", "--ff3d", "zipmap", "--out", out, "--cache-dir", tmp_path / "c")
    if importlib.util.find_spec("zipmap") is None:
        assert missing.returncode == 2 and "install it with: git clone https://github.com/TooCoolLa/ZipMap" in \
            missing.stderr
    bad = run_bench("run", "--method", "ours", "--ff3d", "opencv-sfm", "--set", "ff3d.robust=sometimes",
                    "--out", out, "--cache-dir", tmp_path / "c")
    assert bad.returncode == 2 and "robust" in bad.stderr
    assert not out.exists() and not (tmp_path / "c").exists()
    shown = run_bench("run", "--method", "allom", "--ff3d", "zipmap", "--show-config")
    assert shown.returncode == 0


def test_vggt_loads_the_demos_model_pt_strictly_into_vggt(monkeypatch, tmp_path):
    """The official demos load huggingface.co/facebook/VGGT-1B's model.pt into VGGT(); --set
    ff3d.weights=model.pt does the same, strictly."""
    import torch

    from topobench.plugins.ff3d import hub

    class VGGT(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.camera_head = torch.nn.Linear(3, 9)

        @classmethod
        def from_pretrained(cls, path):
            raise AssertionError("a model.pt is not a from_pretrained folder")

        def forward(self, x):
            return {"pose_enc": torch.zeros(1, x.shape[1], 9)}

    c2w = _truth()
    _stand_in(monkeypatch, {"vggt.models.vggt": {"VGGT": VGGT}, "vggt.utils.pose_enc": {
        "pose_encoding_to_extri_intri": lambda enc, hw: (torch.from_numpy(C.se3_inverse(c2w)[None, :, :3, :]), None)}})
    torch.manual_seed(3)
    sd = VGGT().state_dict()
    torch.save(sd, tmp_path / "model.pt")
    model = hub.create("vggt", weights=str(tmp_path / "model.pt"), device="cpu")
    _check(model.infer([np.zeros((240, 320, 3), np.uint8)] * 5), c2w)
    torch.testing.assert_close(model.model().camera_head.weight, sd["camera_head.weight"])
    assert len(model.fingerprint["weights_sha256"]) == 64
    torch.save({k: v for k, v in sd.items() if k != "camera_head.bias"}, tmp_path / "short.pt")
    with pytest.raises(UserError, match="missing camera_head.bias"):
        hub.create("vggt", weights=str(tmp_path / "short.pt"), device="cpu").model()
