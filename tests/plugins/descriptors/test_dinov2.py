"""DINOv2-based official descriptors (SALAD, MegaLoc, CricaVPR, AnyLoc, BoQ-DINOv2) on random initialisation:
parameter and key counts recorded in ``reference/descriptors.md`` §2.6–2.10 and §4 (so the published files load
strictly), output dimensions and unit norm, preprocessing sizes, the optimal-transport step against its defining
properties, CricaVPR's batch dependence, AnyLoc's VLAD against a hand computation, and the two-file weights of
AnyLoc. ViT-g/14 (1.1 B parameters) is counted on the meta device; its forward path runs on a ViT-S/14."""

import numpy as np
import pytest
import torch

from topobench.harness.errors import UserError
from topobench.plugins.descriptors.anyloc import build_anyloc
from topobench.plugins.descriptors.catalog import PRESETS, build_preset, create
from topobench.plugins.descriptors.layers import build_dinov2
from topobench.plugins.descriptors.megaloc import remap_megaloc_v1
from topobench.plugins.descriptors.salad import sinkhorn_log
from topobench.plugins.weights import load_strict


def _params(m):
    return sum(p.numel() for p in m.parameters())


@pytest.fixture(scope="module")
def models():
    torch.manual_seed(0)
    return {name: build_preset(name).eval() for name in ("salad", "megaloc", "cricavpr", "boq-dinov2")}


# reference §0 / §2: SALAD 87.99 M (188 keys), MegaLoc 228.64 M, CricaVPR 106.76 M (backbone with adapters
# 95.73 M, encoder 11.03 M), BoQ-DINOv2 95.21 M
@pytest.mark.parametrize("name,millions", [("salad", 87.99), ("megaloc", 228.64), ("cricavpr", 106.76),
                                           ("boq-dinov2", 95.21)])
def test_parameter_counts_match_the_reference(models, name, millions):
    assert _params(models[name]) / 1e6 == pytest.approx(millions, abs=0.006)


def test_key_layouts_match_the_official_checkpoints(models):
    salad = models["salad"].state_dict()
    assert len(salad) == 188
    assert {k for k in salad if not k.startswith("backbone.model.blocks.")} == {
        "backbone.model.cls_token", "backbone.model.pos_embed", "backbone.model.mask_token",
        "backbone.model.patch_embed.proj.weight", "backbone.model.patch_embed.proj.bias",
        "backbone.model.norm.weight", "backbone.model.norm.bias", "aggregator.dust_bin",
        *(f"aggregator.{m}.{i}.{p}" for m, idx in [("token_features", (0, 2)), ("cluster_features", (0, 3)),
                                                    ("score", (0, 3))] for i in idx for p in ("weight", "bias"))}
    block = {k.split(".", 4)[4] for k in salad if k.startswith("backbone.model.blocks.11.")}
    assert block == {f"{m}.{p}" for m in ("norm1", "attn.qkv", "attn.proj", "norm2", "mlp.fc1", "mlp.fc2")
                     for p in ("weight", "bias")} | {"ls1.gamma", "ls2.gamma"}
    assert salad["backbone.model.pos_embed"].shape == (1, 1370, 768)   # 518² / 14² + CLS
    mega = models["megaloc"].state_dict()
    assert "backbone.mask_token" not in mega and "backbone.blocks.0.ls1.gamma" in mega
    assert mega["aggregator.linear.weight"].shape == (8448, 16640) and "aggregator.agg.dust_bin" in mega
    crica = models["cricavpr"].state_dict()
    assert "aggregation.1.p" in crica and "encoder.layers.1.linear1.weight" in crica
    assert "backbone.mask_token" in crica
    adapter = {k.split(".adapter.")[1] for k in crica if k.startswith("backbone.blocks.3.adapter.")}
    assert {a.split(".")[0] for a in adapter} == {"branch1", "branch2", "branch3", "D_fc1", "D_fc2"}
    assert "branch2.1.bn.running_var" in adapter and crica["backbone.blocks.3.adapter.branch3.1.conv.weight"].shape \
        == (96, 24, 5, 5)
    boq = models["boq-dinov2"].state_dict()
    assert "backbone.dino.norm.weight" in boq and "backbone.dino.mask_token" in boq
    assert boq["aggregator.proj_c.weight"].shape == (384, 768, 3, 3) and boq["aggregator.fc.weight"].shape == (32, 128)


def test_vitg14_matches_the_reference_count_on_the_meta_device():
    with torch.device("meta"):
        g = build_dinov2("vitg14")
        a = build_anyloc()
    assert _params(g) == 1_136_480_768   # reference §2.6: ViT-g/14 = 1,136,480,768
    keys = g.state_dict()
    assert "blocks.39.mlp.w12.weight" in keys and keys["blocks.39.mlp.w12.weight"].shape == (8192, 1536)
    assert a.centers.shape == (32, 1536) and "centers" not in dict(a.named_parameters())


@pytest.mark.parametrize("name,size,dim", [("salad", 322, 8448), ("megaloc", 224, 8448), ("boq-dinov2", 224, 12288),
                                           ("cricavpr", 224, 10752)])
def test_outputs_have_the_documented_dimension_and_unit_norm(models, name, size, dim):
    with torch.inference_mode():
        y = models[name](torch.randn(2, 3, size, size))
    assert y.shape == (2, dim) and torch.allclose(y.norm(dim=1), torch.ones(2), atol=1e-5)
    assert PRESETS[name].dim == dim


def test_megaloc_resizes_to_multiples_of_14_and_maps_the_old_layout(models, tmp_path):
    with torch.inference_mode():
        y = models["megaloc"](torch.randn(1, 3, 240, 320))   # → 238 × 322 inside
    assert y.shape == (1, 8448)
    old = {("backbone.model." + k[len("backbone."):] if k.startswith("backbone.") else k): v
           for k, v in models["megaloc"].state_dict().items()}
    old["backbone.model.mask_token"] = torch.zeros(1, 768)
    torch.save(old, tmp_path / "megaloc.torch")
    fresh = build_preset("megaloc")
    with pytest.raises(UserError, match="unexpected backbone.model"):   # without the remap: loud, not silent
        load_strict(fresh, tmp_path / "megaloc.torch")
    load_strict(fresh, tmp_path / "megaloc.torch", remap=remap_megaloc_v1)
    assert torch.equal(fresh.state_dict()["backbone.blocks.5.attn.qkv.weight"],
                       models["megaloc"].state_dict()["backbone.blocks.5.attn.qkv.weight"])


def test_sinkhorn_marginals():
    """The augmented problem's marginals, scaled by n + m: after the last (column) update every feature's
    assignments over clusters + dustbin sum to 1; at convergence each cluster row sums to 1 and the dustbin
    row to n − m."""
    torch.manual_seed(1)
    S = torch.randn(2, 4, 30)
    P = sinkhorn_log(S, torch.tensor(0.5), iters=3).exp()
    assert P.shape == (2, 5, 30)
    torch.testing.assert_close(P.sum(dim=1), torch.ones(2, 30))
    Pc = sinkhorn_log(S, torch.tensor(0.5), iters=200).exp()
    n, m = 30, 4
    torch.testing.assert_close(Pc.sum(dim=2)[:, :m], torch.full((2, m), 1.0), atol=1e-4, rtol=0)  # (n+m)·1/(n+m)
    torch.testing.assert_close(Pc.sum(dim=2)[:, m], torch.full((2,), float(n - m)), atol=1e-3, rtol=0)
    with pytest.raises(ValueError, match="more features than clusters"):
        sinkhorn_log(torch.randn(1, 8, 8), torch.tensor(1.0))


def test_cricavpr_descriptors_depend_on_the_batch_and_the_policy_is_pinned(models):
    x = torch.randn(3, 3, 224, 224)
    with torch.inference_mode():
        alone = models["cricavpr"](x[:1])
        together = models["cricavpr"](x)[:1]
    assert not torch.allclose(alone, together, atol=1e-4)   # the reference: cross-image attention
    with pytest.raises(ValueError, match="224"), torch.inference_mode():
        models["cricavpr"](torch.randn(1, 3, 322, 322))


def test_anyloc_vlad_against_a_hand_computation():
    torch.manual_seed(2)
    m = build_anyloc(arch="vits14", layer=5, clusters=4).eval()
    m.centers.copy_(torch.randn(4, 384))
    x = torch.randn(1, 3, 56, 70)
    with torch.inference_mode():
        f = m.facet(x)[0]                                          # 20 × 384, unit rows
        y = m(x)[0]
        # the value third of block 5's qkv, computed directly
        t = m.backbone.prepare_tokens(x)
        for blk in m.backbone.blocks[:5]:
            t = blk(t)
        v = m.backbone.blocks[5].attn.qkv(m.backbone.blocks[5].norm1(t))[0, 1:, 768:]
    torch.testing.assert_close(f, torch.nn.functional.normalize(v, dim=-1))
    c = m.centers
    cn = c / c.norm(dim=1, keepdim=True)
    assign = (f @ cn.T).argmax(1)
    want = torch.zeros(4, 384)
    for i, k in enumerate(assign.tolist()):
        want[k] += f[i] - c[k]
    want = torch.stack([w / w.norm() if w.norm() > 0 else w for w in want]).flatten()
    torch.testing.assert_close(y, want / want.norm(), atol=1e-5, rtol=1e-5)
    assert y.shape == (4 * 384,)


def test_preprocessing_sizes(tmp_path):
    for name, want in [("salad", (322, 322)), ("boq-dinov2", (322, 322)), ("cricavpr", (224, 224)),
                       ("megaloc", (240, 320)), ("anyloc", (238, 308))]:
        spec = PRESETS[name].weights
        (tmp_path / spec.filename).write_bytes(b"")   # located only, never loaded
        kw = {"centers": str(tmp_path / "c.pt")} if name == "anyloc" else {}
        if name == "anyloc":
            (tmp_path / "c.pt").write_bytes(b"")
        d = create(name, weights=str(tmp_path / spec.filename), **kw)
        x = d.preprocess([np.full((240, 320, 3), 128, np.uint8)])
        assert tuple(x.shape[-2:]) == want, name   # (H, W)
        np.testing.assert_allclose(x[0, :, 0, 0].numpy(), (128 / 255 - np.array([0.485, 0.456, 0.406]))
                                   / np.array([0.229, 0.224, 0.225]), atol=1e-5)
    assert create("cricavpr", weights=str(tmp_path / "CricaVPR.pth")).batch_size == 16


def test_anyloc_needs_both_files_and_loads_them(tmp_path, monkeypatch):
    monkeypatch.setenv("TOPOBENCH_WEIGHTS", str(tmp_path))
    with pytest.raises(UserError, match="dinov2_vitg14_pretrain.pth"):
        create("anyloc")
    (tmp_path / "anyloc").mkdir()
    (tmp_path / "anyloc" / "dinov2_vitg14_pretrain.pth").write_bytes(b"")
    with pytest.raises(UserError, match=r"dinov2_vitg14_l31_value_c32_urban_c_centers\.pt.*descriptor\.centers"):
        create("anyloc", domain="urban")
    with pytest.raises(UserError, match="domain"):
        create("anyloc", domain="underwater")
    # the loading path on a small ViT: backbone file (official keys, no prefix) strict, centres into the buffer
    torch.manual_seed(3)
    src = build_dinov2("vits14")
    torch.save(src.state_dict(), tmp_path / "backbone.pth")
    torch.save(torch.randn(4, 384), tmp_path / "centers.pt")
    m = build_anyloc(arch="vits14", layer=5, clusters=4)
    load_strict(m.backbone, tmp_path / "backbone.pth")
    from topobench.plugins.descriptors.anyloc import load_anyloc_centers

    load_anyloc_centers(m, tmp_path / "centers.pt")
    torch.testing.assert_close(m.centers, torch.load(tmp_path / "centers.pt"))
    torch.save(torch.randn(5, 384), tmp_path / "bad.pt")
    with pytest.raises(UserError, match="cluster centres"):
        load_anyloc_centers(m, tmp_path / "bad.pt")
