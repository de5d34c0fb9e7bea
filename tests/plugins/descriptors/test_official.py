"""Official descriptor presets on randomly initialised models: architecture (parameter counts and key names of
the reference), shapes, L2 norm, strict loading of state dicts, and the no-weights error."""

import numpy as np
import pytest
import torch

from tests.conftest import run_bench
from topobench.harness.errors import UserError
from topobench.plugins.descriptors.catalog import PRESETS, build_preset, create
from topobench.plugins.weights import load_strict


def _params(m):
    return sum(p.numel() for p in m.parameters())


@pytest.mark.parametrize("preset,millions", [("cosplace2048", 27.70), ("cosplace128", 23.77), ("eigenplaces512", 24.56),
                                             ("mixvpr128", 9.90), ("mixvpr512", 10.09), ("mixvpr4096", 10.88),
                                             ("imret", 46.70), ("boq", 23.84)])
def test_parameter_counts_match_the_reference(preset, millions):
    assert _params(build_preset(preset)) / 1e6 == pytest.approx(millions, abs=0.006)


def test_checkpoint_key_names():
    keys = list(build_preset("mixvpr512").state_dict())
    assert len(keys) == 286  # reference: 286 keys in the official layout
    assert {k.split(".")[0] for k in keys} == {"backbone", "aggregator"}
    assert "backbone.model.layer3.5.bn3.running_var" in keys and "aggregator.mix.3.mix.3.weight" in keys
    assert "aggregator.channel_proj.weight" in keys and "aggregator.row_proj.bias" in keys
    assert not any(k.startswith("backbone.model.layer4") for k in keys)
    cp = build_preset("cosplace512").state_dict()
    assert {k.split(".")[1] for k in cp if k.startswith("backbone.")} == {"0", "1", "4", "5", "6", "7"}
    assert "aggregation.1.p" in cp and cp["aggregation.3.weight"].shape == (512, 2048)
    ir = build_preset("imret").state_dict()
    assert {k.split(".")[1] for k in ir if k.startswith("features.")} == {"0", "1", "4", "5", "6", "7"}
    assert "pool.p" in ir and ir["whiten.weight"].shape == (2048, 2048)


def _fake_weights(tmp_path, preset, wrap=None, drop=None, extra=None):
    torch.manual_seed(0)
    state = build_preset(preset).state_dict()
    if drop:
        state.pop(drop)
    if extra:
        state[extra] = torch.zeros(1)
    if wrap == "module":
        state = {f"module.{k}": v for k, v in state.items()}
    elif wrap == "lightning":
        state = {"state_dict": state, "epoch": 3}
    path = tmp_path / PRESETS[preset].weights.filename
    torch.save(state, path)
    return path


def test_imret_checkpoint_with_meta(tmp_path, monkeypatch):
    monkeypatch.setenv("TOPOBENCH_WEIGHTS", str(tmp_path))
    (tmp_path / "imret").mkdir()
    torch.manual_seed(1)
    state = {"meta": {"architecture": "resnet101", "pooling": "gem", "whitening": True, "mean": [0.4, 0.5, 0.6],
                      "std": [0.2, 0.2, 0.2]}, "state_dict": build_preset("imret").state_dict()}
    torch.save(state, tmp_path / "imret" / PRESETS["imret"].weights.filename)
    d = create("imret", device="cpu")
    out = d.describe([np.full((64, 80, 3), 90, np.uint8)])
    assert out.shape == (1, 2048) and d.mean == (0.4, 0.5, 0.6)
    assert d.preprocess([np.zeros((1200, 1600, 3), np.uint8)]).shape == (1, 3, 768, 1024)  # longer side 1024


@pytest.mark.parametrize("wrap", [None, "module", "lightning"])
def test_strict_loading_through_known_wrappers(tmp_path, wrap):
    path = _fake_weights(tmp_path, "mixvpr128", wrap=wrap)
    model = build_preset("mixvpr128")
    load_strict(model, path)
    torch.manual_seed(0)
    ref = build_preset("mixvpr128").state_dict()
    assert all(torch.equal(v, ref[k]) for k, v in model.state_dict().items())


def test_mismatched_files_are_loud(tmp_path):
    with pytest.raises(UserError, match="missing aggregator.row_proj.bias"):
        load_strict(build_preset("mixvpr128"), _fake_weights(tmp_path, "mixvpr128", drop="aggregator.row_proj.bias"))
    with pytest.raises(UserError, match="unexpected head.extra"):
        load_strict(build_preset("mixvpr128"), _fake_weights(tmp_path, "mixvpr128", extra="head.extra"))
    with pytest.raises(UserError, match="wrong shape"):  # a 512-d file for the 128-d preset
        load_strict(build_preset("mixvpr128"), _fake_weights(tmp_path, "mixvpr512"))


def test_descriptor_runs_with_loaded_weights(tmp_path, monkeypatch):
    monkeypatch.setenv("TOPOBENCH_WEIGHTS", str(tmp_path))
    (tmp_path / "mixvpr128").mkdir()
    _fake_weights(tmp_path / "mixvpr128", "mixvpr128")
    d = create("mixvpr128", device="cpu")
    imgs = [np.random.default_rng(i).integers(0, 255, (120, 160, 3), dtype=np.uint8) for i in range(3)]
    out = d.describe(imgs)
    assert out.shape == (3, 128) and out.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(out, axis=1), 1.0, atol=1e-5)
    assert d.preprocess(imgs[:1]).shape == (1, 3, 320, 320)  # MixVPR's fixed input
    assert len(d.fingerprint["weights_sha256"]) == 64
    c = build_preset("cosplace128").eval()
    with torch.inference_mode():
        y = c(torch.randn(2, 3, 96, 128))  # full resolution, any size
    assert y.shape == (2, 128) and torch.allclose(y.norm(dim=1), torch.ones(2), atol=1e-5)


def test_without_weights_one_clear_message_before_any_work(tmp_path):
    env = {"TOPOBENCH_WEIGHTS": str(tmp_path)}
    proc = run_bench("run", "--descriptor", "mixvpr512", "--out", tmp_path / "r", env=env)
    assert proc.returncode == 2
    msg = proc.stderr
    assert "mixvpr512 needs its weights resnet50_MixVPR_512_channels(256)_rows(2).ckpt" in msg
    assert str(tmp_path / "mixvpr512") in msg and "github.com/amaralibey/MixVPR" in msg
    assert not (tmp_path / "r").exists()
    listing = run_bench("weights", "list", env={"TOPOBENCH_WEIGHTS": str(tmp_path)})
    assert listing.returncode == 0 and "cosplace2048" in listing.stdout and "not found" in listing.stdout


def test_netvlad_architecture_and_mat_loading(tmp_path):
    from tests.datasets.fixtures import write_netvlad_mat
    from topobench.plugins.descriptors.netvlad import build_netvlad, load_netvlad_mat

    assert _params(build_netvlad(whiten_dim=None)) / 1e6 == pytest.approx(14.78, abs=0.006)
    assert 14.78e6 + 32768 * 4096 + 4096 == pytest.approx(149.0e6, rel=1e-3)  # the reference's whitened count
    keys = build_netvlad(whiten_dim=8).state_dict()
    convs = sorted({int(k.split(".")[1]) for k in keys if k.startswith("backbone.")})
    assert convs == [0, 2, 5, 7, 10, 12, 14, 17, 19, 21, 24, 26, 28]
    assert keys["netvlad.score_proj.weight"].shape == (64, 512, 1) and keys["netvlad.centers"].shape == (512, 64)
    torch.manual_seed(3)
    src = build_netvlad(whiten_dim=8).eval()
    write_netvlad_mat(src, tmp_path / "Pitts30K_struct.mat")
    torch.manual_seed(4)
    dst = build_netvlad(whiten_dim=8).eval()
    mean = load_netvlad_mat(dst, tmp_path / "Pitts30K_struct.mat")
    np.testing.assert_allclose(mean, [122.7, 114.9, 101.6], atol=1e-4)
    for k, v in src.state_dict().items():
        assert torch.equal(v, dst.state_dict()[k]), k
    x = torch.randn(1, 3, 64, 80)
    with torch.inference_mode():
        assert torch.allclose(src(x), dst(x)) and dst(x).shape == (1, 8)
    with pytest.raises(UserError, match="whitening"):
        load_netvlad_mat(build_netvlad(whiten_dim=16), tmp_path / "Pitts30K_struct.mat")


def test_netvlad_preprocessing_is_rgb_255_minus_the_mean(tmp_path):
    (tmp_path / "Pitts30K_struct.mat").write_bytes(b"")  # only located here, never loaded
    d = create("netvlad", weights=str(tmp_path / "Pitts30K_struct.mat"))
    x = d.preprocess([np.full((4, 6, 3), 200, np.uint8)])
    np.testing.assert_allclose(x[0, :, 0, 0].numpy(), 200 - d.rgb_mean, atol=1e-4)
    assert d.dim == 4096 and x.shape == (1, 3, 4, 6)  # any size


def test_boq_keys_shape_and_input_size(tmp_path):
    m = build_preset("boq").eval()
    keys = m.state_dict()
    assert {k.split(".")[2] for k in keys if k.startswith("backbone.net.")} == {"0", "1", "4", "5", "6"}
    for part in ("proj_c", "norm_input", "fc", "boqs.0.encoder", "boqs.1.queries", "boqs.0.self_attn", "boqs.1.norm_q",
                 "boqs.0.cross_attn", "boqs.1.norm_out"):
        assert any(k.startswith(f"aggregator.{part}") for k in keys), part
    assert keys["aggregator.boqs.0.queries"].shape == (1, 64, 512) and keys["aggregator.fc.weight"].shape == (32, 128)
    with torch.inference_mode():
        y = m(torch.randn(2, 3, 96, 96))
    assert y.shape == (2, 16384) and torch.allclose(y.norm(dim=1), torch.ones(2), atol=1e-5)
    (tmp_path / "resnet50_16384.pth").write_bytes(b"")  # located only
    d = create("boq", weights=str(tmp_path / "resnet50_16384.pth"))
    assert d.preprocess([np.zeros((240, 320, 3), np.uint8)]).shape == (1, 3, 384, 384)


# one preset per architecture family; weights = a random-init state dict in the family's file format
_CONFORMANCE = ["cosplace128", "mixvpr128", "imret", "boq", "salad", "megaloc", "cricavpr", "boq-dinov2",
                pytest.param("netvlad", marks=pytest.mark.slow)]


@pytest.mark.parametrize("preset", _CONFORMANCE)
def test_each_family_passes_the_plugin_conformance_check(tmp_path, preset):
    from topobench.testing import check_descriptor, rendered_view_set

    torch.manual_seed(0)
    state = build_preset(preset).state_dict()
    path = tmp_path / PRESETS[preset].weights.filename
    if path.suffix == ".safetensors":   # MegaLoc's published format
        from safetensors.torch import save_file

        save_file({k: v.contiguous() for k, v in state.items()}, str(path))
    else:
        path = path.with_suffix(".pth") if path.suffix == ".mat" else path
        torch.save(state, path)
    d = create(preset, weights=str(path), device="cpu", batch_size=2)
    images = rendered_view_set(3)[0]
    out = check_descriptor(d, images, batch_invariant=preset != "cricavpr")   # CricaVPR: batch-dependent by design
    assert out.shape == (3, PRESETS[preset].dim)
    assert d.fingerprint["weights_sha256"] and (preset != "cricavpr" or d.fingerprint["batch_size"] == 2)


def test_anyloc_conformance_on_a_small_vit(tmp_path):
    """AnyLoc's loading and describing path (backbone file + vocabulary file, crop to multiples of 14) on a
    ViT-S/14 read at block 5 — the ViT-g/14 itself is 1.1 B parameters (counted on the meta device elsewhere)."""
    from topobench.plugins.descriptors.anyloc import AnyLoc, build_anyloc
    from topobench.testing import check_descriptor, rendered_view_set

    class SmallAnyLoc(AnyLoc):
        def build(self):
            return build_anyloc("vits14", layer=5, clusters=32)

    torch.manual_seed(0)
    model = build_anyloc("vits14", layer=5, clusters=32)
    torch.save(model.backbone.state_dict(), tmp_path / "backbone.pth")
    torch.save(torch.randn(32, 384), tmp_path / "centers.pt")
    d = SmallAnyLoc("anyloc", weights=str(tmp_path / "backbone.pth"), centers=str(tmp_path / "centers.pt"),
                    device="cpu")
    d.dim = 32 * 384
    out = check_descriptor(d, rendered_view_set(3)[0])
    assert out.shape == (3, 32 * 384) and "+" in d.fingerprint["weights_sha256"]   # both files name the run


def test_tied_parameters_stored_once_load_strictly_and_nothing_else_is_filled(tmp_path):
    from safetensors.torch import save_file, save_model

    class Tied(torch.nn.Module):
        def __init__(self):
            super().__init__()
            shared = torch.nn.Linear(3, 3)
            self.a, self.b, self.c = shared, shared, torch.nn.Linear(3, 2)

    torch.manual_seed(0)
    src = Tied()
    save_model(src, str(tmp_path / "tied.safetensors"))   # stores a.* or b.* once
    dst = Tied()
    load_strict(dst, tmp_path / "tied.safetensors")
    assert torch.equal(dst.b.weight, src.a.weight) and torch.equal(dst.c.bias, src.c.bias)
    state = {k: v.clone() for k, v in src.state_dict().items() if k != "c.bias"}
    save_file(state, str(tmp_path / "missing.safetensors"))
    with pytest.raises(UserError, match="missing c.bias"):
        load_strict(Tied(), tmp_path / "missing.safetensors")


def test_fetch_downloads_atomically_checks_the_checksum_and_refuses_offline(tmp_path, monkeypatch):
    import hashlib

    from topobench.plugins.weights import WeightSpec, fetch_weights

    src = tmp_path / "published.pth"
    src.write_bytes(b"weights" * 1000)
    sha = hashlib.sha256(src.read_bytes()).hexdigest()
    monkeypatch.setenv("TOPOBENCH_WEIGHTS", str(tmp_path / "w"))
    monkeypatch.delenv("TOPOBENCH_OFFLINE", raising=False)
    spec = WeightSpec("demo", "demo.pth", src.as_uri(), "MIT", sha256=sha)
    dest = fetch_weights(spec, line=lambda t: None)
    assert dest == tmp_path / "w" / "demo" / "demo.pth" and dest.read_bytes() == src.read_bytes()
    wrong = WeightSpec("bad", "bad.pth", src.as_uri(), "MIT", sha256="0" * 64)
    with pytest.raises(UserError, match="not installed"):
        fetch_weights(wrong, line=lambda t: None)
    assert not list((tmp_path / "w" / "bad").iterdir())   # nothing half-written
    with pytest.raises(UserError, match="cannot be fetched automatically"):
        fetch_weights(PRESETS["mixvpr512"].weights, line=lambda t: None)   # Google Drive
    monkeypatch.setenv("TOPOBENCH_OFFLINE", "1")
    with pytest.raises(UserError, match="TOPOBENCH_OFFLINE"):
        fetch_weights(spec, line=lambda t: None)
    proc = run_bench("weights", "fetch", env={"TOPOBENCH_WEIGHTS": str(tmp_path / "w")})
    assert proc.returncode == 2 and "--preset" in proc.stderr


def test_a_configured_folder_without_the_file_says_so(tmp_path):
    with pytest.raises(UserError, match=r"has no resnet50_MixVPR_128_channels\(64\)_rows\(2\)\.ckpt"):
        create("mixvpr128", weights=str(tmp_path))
    with pytest.raises(UserError, match="does not exist"):
        create("mixvpr128", weights=str(tmp_path / "nope.ckpt"))


def test_a_checkpoint_is_hashed_once_until_it_changes(tmp_path, monkeypatch):
    """The fingerprint (before any work) and the strict load after it both need the sha256: one read."""
    import hashlib
    import os

    from topobench import hashing
    from topobench.plugins import weights

    f = tmp_path / "w.pt"
    f.write_bytes(b"a" * 1000)
    reads = []
    real_open = open
    # sha256_of reads through the package's one memoised file hash (topobench.hashing)
    monkeypatch.setattr(hashing, "open", lambda *a, **k: reads.append(a[0]) or real_open(*a, **k), raising=False)
    first = weights.sha256_of(f)
    assert weights.sha256_of(f) == first == hashlib.sha256(b"a" * 1000).hexdigest() and len(reads) == 1
    f.write_bytes(b"b" * 1000)                       # same size, new content
    os.utime(f, ns=(1, 1))                           # even a reset mtime: the change time still differs
    assert weights.sha256_of(f) == hashlib.sha256(b"b" * 1000).hexdigest() and len(reads) == 2
