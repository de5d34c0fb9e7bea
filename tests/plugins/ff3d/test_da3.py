"""Depth Anything 3 (topobench.plugins.ff3d.da3) end to end on a randomly initialised small model built from its
packaged configuration (contract checks only: random weights give meaningless poses), against the package's own
decode and input processor, and its weights in ``bench weights``."""

import importlib.util
import sys

import numpy as np
import pytest

from tests.plugins.ff3d.stand_ins import HAS_DA3
from topobench.harness.errors import UserError
from topobench.harness.specs import FF3DFailure
from topobench.plugins.ff3d import convert as C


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
    from topobench.plugins.ff3d.da3 import PRESETS
    from topobench.plugins.weights import find_weights

    (tmp_path / "w" / "da3-large").mkdir()
    (tmp_path / "w" / "da3-large" / "model.safetensors").write_bytes(b"x")
    monkeypatch.setenv("TOPOBENCH_WEIGHTS", str(tmp_path / "w"))
    assert find_weights(PRESETS["da3-large-rays"].weights) == tmp_path / "w" / "da3-large" / "model.safetensors"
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

    from topobench.plugins.ff3d.da3 import PRESETS, build_da3_network, config_modules

    for preset, p in PRESETS.items():
        mods = config_modules(p.config)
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
    from topobench.plugins.ff3d.da3 import PRESETS
    from topobench.plugins.weights import find_weights
    from topobench.testing import check_ff3d, rendered_view_set

    if find_weights(PRESETS["da3-small"].weights) is None:
        pytest.skip("no DA3-SMALL weights here (model.safetensors from huggingface.co/depth-anything/DA3-SMALL)")
    from topobench.plugins.ff3d.da3 import DA3

    images, poses, K = rendered_view_set(8)
    check_ff3d(DA3("da3-small"), images, poses, np.repeat(K[None], len(images), 0))


def test_da3_presets_of_one_repository_share_their_file():
    """``shared_with`` names exactly the other presets of the same Hugging Face repository (da3-large and
    da3-large-rays read one download), and each preset's weights are a fetchable direct URL."""
    from topobench.plugins.ff3d.da3 import PRESETS

    for name, p in PRESETS.items():
        same_repo = {q for q, o in PRESETS.items() if o.repo == p.repo and q != name}
        assert set(p.weights.shared_with) == same_repo, name
        assert p.weights.source == f"https://huggingface.co/{p.repo}/resolve/main/model.safetensors"
    assert PRESETS["da3-large-rays"].use_ray_pose and not PRESETS["da3-large"].use_ray_pose
    assert PRESETS["da3-large-rays"].config == "da3-large"
