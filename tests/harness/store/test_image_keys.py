"""Lazy images and the image-key manifest (issue 22): an FF3D cache hit decodes nothing, and the FF3D cache keys
are exactly those of arrays (the sha1 of the pixels)."""

from __future__ import annotations

import hashlib

import cv2
import numpy as np
import pytest

from topobench.harness.running.timing import StageTimer
from topobench.harness.specs import FF3DModel, FF3DOutput
from topobench.harness.store.cache import Cache, key_of
from topobench.harness.store.cached import CachedFF3D
from topobench.harness.store.imagekeys import ImageKeys, LazyQueryFrame, pixel_hash
from topobench.localization.images import LazyImage, file_source, resize_lazy, resize_with_intrinsics


class _Counting(FF3DModel):
    name = "counting"
    input_size = (32, 24)
    fingerprint = {"family": "counting"}

    def __init__(self) -> None:
        self.seen: list[list[np.ndarray]] = []

    def infer(self, images, intrinsics=None):
        assert all(isinstance(im, np.ndarray) for im in images)
        self.seen.append(images)
        return FF3DOutput(np.stack([np.eye(4) * (1 + i) for i in range(len(images))]))


def _png(tmp_path, name, seed, shape=(48, 64, 3)):
    img = np.random.default_rng(seed).integers(0, 256, shape, dtype=np.uint8)
    path = tmp_path / name
    cv2.imwrite(str(path), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    return path, img


def _lazy(path, keys=None, decodes=None):
    src = file_source(path)

    def load():
        if decodes is not None:
            decodes.append(path)
        return cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB)

    return LazyImage(src, load, keys.shape(src) if keys is not None else None)


K = np.array([[50.0, 0, 31.5], [0, 50.0, 23.5], [0, 0, 1]])


def test_lazy_keys_equal_array_keys_and_a_hit_decodes_nothing(tmp_path):
    (pa, a), (pb, b) = _png(tmp_path, "a.png", 0), _png(tmp_path, "b.png", 1)
    cache = Cache(tmp_path / "cache")
    model = _Counting()
    # the array path (what every cache entry so far was keyed with): resized query + a reference
    qa, Ka = resize_with_intrinsics(a, K, model.input_size)
    CachedFF3D(model, cache).infer([qa, b], np.stack([Ka, K]))
    assert len(model.seen) == 1
    key_arrays = key_of("ff3d", model.fingerprint, [pixel_hash(qa), pixel_hash(b)],
                        pixel_hash(np.stack([Ka, K]).astype(np.float64)))
    assert cache.get_arrays("ff3d", key_arrays) is not None

    for run in range(2):     # run 0 fills the manifest (decoding), run 1 decodes nothing
        keys, decodes, timer = ImageKeys(cache), [], StageTimer()
        ff3d = CachedFF3D(model, cache, keys, timer)
        q, Kq = resize_lazy(_lazy(pa, keys, decodes), K, model.input_size)
        assert isinstance(q, LazyImage) and np.array_equal(Kq, Ka)
        out = ff3d.infer([q, _lazy(pb, keys, decodes)], np.stack([Kq, K]))
        assert ff3d.hits == 1 and len(model.seen) == 1          # the entry the arrays made: same key
        assert np.array_equal(out.poses[1], 2 * np.eye(4))
        assert decodes == ([pa, pb] if run == 0 else [])
        keys.flush()
    assert np.array_equal(q.array(), qa)


def test_a_miss_decodes_and_hands_the_model_arrays(tmp_path):
    (pa, a), (pb, b) = _png(tmp_path, "a.png", 2), _png(tmp_path, "b.png", 3)
    cache = Cache(tmp_path / "cache")
    model, timer = _Counting(), StageTimer()
    ff3d = CachedFF3D(model, cache, ImageKeys(cache), timer)
    with timer("ff3d"):
        ff3d.infer([_lazy(pa), _lazy(pb)])
    assert [np.array_equal(x, y) for x, y in zip(model.seen[0], [a, b], strict=True)] == [True, True]
    assert timer.totals["decode"] > 0 and timer.totals["ff3d"] >= 0
    # the same call with arrays is a hit: the lazy images were keyed by their pixels
    CachedFF3D(model, cache).infer([a, b])
    assert len(model.seen) == 1


def test_manifest_persists_and_no_cache_stores_nothing(tmp_path):
    pa, a = _png(tmp_path, "a.png", 4)
    cache = Cache(tmp_path / "cache")
    keys = ImageKeys(cache)
    im = _lazy(pa)
    assert keys.pixel_key(im) == pixel_hash(a)
    keys.flush()
    again = ImageKeys(cache)
    src = file_source(pa)
    assert again.lookup(src) == [pixel_hash(a), *a.shape] and again.shape(src) == a.shape
    assert ImageKeys(Cache(tmp_path / "cache", overwrite=True)).lookup(src) is None
    off = Cache(tmp_path / "off", enabled=False)
    k2 = ImageKeys(off)
    k2.pixel_key(_lazy(pa))
    k2.flush()
    assert not (tmp_path / "off").exists()
    # a derived image's source names its step; its decoded parent is recorded too
    keys = ImageKeys(cache)
    r, _ = resize_lazy(_lazy(pa), None, (32, 24))
    assert r.source == f"{src}|resize 32x24" and r.shape == (24, 32, 3)
    assert keys.pixel_key(r) == pixel_hash(cv2.resize(a, (32, 24), interpolation=cv2.INTER_AREA))


def test_lazy_query_frame_is_a_query_frame(tmp_path):
    from topobench.harness.specs import QueryFrame

    pa, a = _png(tmp_path, "a.png", 5)
    decodes: list = []
    q = LazyQueryFrame(3, 0.5, _lazy(pa, decodes=decodes), np.zeros(3), None, np.ones(4, np.float32))
    assert isinstance(q, QueryFrame) and q.index == 3 and decodes == []
    assert np.array_equal(q.image, a) and np.array_equal(q.image, a) and decodes == [pa]
    with pytest.raises(AttributeError):
        q.index = 4   # frozen like QueryFrame
    plain = LazyQueryFrame(1, 0.0, a, np.zeros(3), None)
    assert plain.lazy_image is None and plain.image is a


def test_file_source_is_the_sha256_of_the_bytes(tmp_path):
    pa, _ = _png(tmp_path, "a.png", 6)
    assert file_source(pa) == hashlib.sha256(pa.read_bytes()).hexdigest() == file_source(data=pa.read_bytes())


def test_the_fast_npz_reader_matches_numpy_and_defers_what_it_does_not_know(tmp_path):
    import io

    from topobench.harness.store.cache import _read_npz

    arrays = {"poses": np.random.default_rng(0).normal(size=(7, 4, 4)), "s": np.array("failure text"),
              "b": np.array([True, False]), "e": np.zeros((0, 3)), "be": np.arange(4, dtype=">i4"), "x": np.array(2.5)}
    buf = io.BytesIO()
    np.savez(buf, __key__=np.array("k"), **arrays)
    got = _read_npz(buf.getvalue())
    assert set(got) == {"__key__", *arrays} and str(got["__key__"]) == "k"
    for k, v in arrays.items():
        assert got[k].dtype == v.dtype and got[k].shape == v.shape and np.array_equal(got[k], v)
        assert got[k].flags.writeable
    for special in ({"f": np.asfortranarray(np.ones((2, 3)))},):
        b2 = io.BytesIO()
        np.savez(b2, **special)
        assert _read_npz(b2.getvalue()) is None            # numpy's reader decides
    b3 = io.BytesIO()
    np.savez_compressed(b3, a=np.arange(3))
    assert _read_npz(b3.getvalue()) is None
    corrupt = bytearray(buf.getvalue())
    corrupt[120] ^= 1
    with pytest.raises(ValueError):
        _read_npz(bytes(corrupt))
    # through the cache: a corrupt entry is dropped and reported, as before
    cache = Cache(tmp_path / "c")
    cache.put_arrays("ff3d", "k" * 64, {"poses": arrays["poses"]})
    assert np.array_equal(cache.get_arrays("ff3d", "k" * 64)["poses"], arrays["poses"])
    path = cache._path("ff3d", "k" * 64)
    raw = bytearray(path.read_bytes())
    raw[-200] ^= 1
    path.write_bytes(bytes(raw))
    assert cache.get_arrays("ff3d", "k" * 64) is None and not path.exists()


@pytest.mark.parametrize("fingerprint", [
    {"family": "counting"},
    {"z": 1, "a": {"nested": [1.5, None, True], "ü": "naïve"}, "path": __import__("pathlib").Path("/w/x.pt")},
])
@pytest.mark.parametrize("with_k", [False, True])
def test_the_call_key_is_key_of_its_parts(tmp_path, fingerprint, with_k):
    """CachedFF3D.key serialises the fingerprint once; it must stay the key every stored entry has."""
    model = _Counting()
    model.fingerprint = fingerprint
    ff3d = CachedFF3D(model, Cache(tmp_path / "c"))
    images = [np.full((4, 5, 3), i, np.uint8) for i in range(3)]
    Ks = np.stack([K] * 3) if with_k else None
    want = key_of("ff3d", fingerprint, [pixel_hash(im) for im in images],
                  pixel_hash(Ks.astype(np.float64)) if with_k else None)
    assert ff3d.key(images, Ks) == want
    assert ff3d.key(images[::-1], Ks) != want     # the order of the images is part of the key


def test_preload_reads_every_stored_shard(tmp_path):
    cache = Cache(tmp_path / "cache")
    keys = ImageKeys(cache)
    sources = [hashlib.sha256(bytes([i])).hexdigest() for i in range(20)]
    for i, src in enumerate(sources):
        keys.record(src, np.full((2, 3, 3), i, np.uint8))
    keys.flush()
    fresh = ImageKeys(cache)
    assert fresh.preload() == 20
    assert len(fresh._shards) == len({s[:2] for s in sources})
    assert [fresh.lookup(s)[0] for s in sources] == [keys.lookup(s)[0] for s in sources]
    assert ImageKeys(Cache(tmp_path / "empty")).preload() == 0          # no image_keys/ directory yet
