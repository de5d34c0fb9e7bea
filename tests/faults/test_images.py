"""Issue 29, images: a 16-bit PNG holding 8-bit values decodes to those values (it was all black: OpenCV keeps
the high byte), a real 16-bit image is scaled to 8 bits, and a file whose header declares more pixels than
``MAX_IMAGE_PIXELS`` (a decompression bomb: 30000×30000 in a few hundred bytes) is refused before decoding,
by ``Frame.load_image`` (every dataset), ``decode_image`` (the maps' stored images) and ``bench datasets check``."""

from __future__ import annotations

import struct
import time
import zlib

import cv2
import numpy as np
import pytest

from tests.datasets.fixtures import write_cold
from topobench.harness.specs import load_image
from topobench.localization.images import decode_image

DECODERS = {"load_image": load_image, "decode_image": decode_image}


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)


def bomb_png(width: int, height: int) -> bytes:
    """A valid PNG header declaring ``width × height`` RGB pixels, with one compressed row of data."""
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    idat = zlib.compress(b"\0" * (1 + 3 * width), 9)
    return b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", ihdr) + _chunk(b"IDAT", idat) + _chunk(b"IEND", b"")


@pytest.mark.parametrize("decoder", list(DECODERS))
def test_a_16_bit_png_of_8_bit_values_keeps_them(tmp_path, decoder):
    rgb = np.random.default_rng(0).integers(0, 256, (12, 16, 3), dtype=np.uint16)
    path = tmp_path / "deep.png"
    assert cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    assert cv2.imread(str(path), cv2.IMREAD_UNCHANGED).dtype == np.uint16       # really a 16-bit file
    got = DECODERS[decoder](path)
    assert got.dtype == np.uint8 and got.shape == (12, 16, 3)
    assert np.array_equal(got, rgb.astype(np.uint8))


@pytest.mark.parametrize("decoder", list(DECODERS))
def test_a_full_range_16_bit_png_is_scaled_to_8_bits(tmp_path, decoder):
    rgb = np.random.default_rng(1).integers(0, 65536, (12, 16, 3), dtype=np.uint16)
    rgb[0, 0] = 65535
    path = tmp_path / "deep.png"
    cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    got = DECODERS[decoder](path)
    assert np.array_equal(got, np.round(rgb / 257.0).astype(np.uint8))          # 65535 → 255, 257·k → k


def test_a_16_bit_grey_png_is_three_channels(tmp_path):
    grey = np.arange(12 * 16, dtype=np.uint16).reshape(12, 16)
    path = tmp_path / "grey.png"
    cv2.imwrite(str(path), grey)
    got = load_image(path)
    assert got.shape == (12, 16, 3) and np.array_equal(got[..., 1], grey.astype(np.uint8))


@pytest.mark.parametrize("decoder", list(DECODERS))
def test_a_decompression_bomb_is_refused_before_decoding(tmp_path, decoder):
    path = tmp_path / "bomb.png"
    path.write_bytes(bomb_png(30000, 30000))
    assert path.stat().st_size < 2000
    t0 = time.perf_counter()
    with pytest.raises(ValueError, match=r"30000×30000 pixels.*over the limit"):
        DECODERS[decoder](path)
    assert time.perf_counter() - t0 < 1.0                 # nothing was decoded (allocating 2.7 GB takes longer)


def test_the_limit_is_the_header_not_the_file_size(tmp_path):
    from topobench.harness.specs import MAX_IMAGE_PIXELS

    side = int(MAX_IMAGE_PIXELS ** 0.5)
    path = tmp_path / "edge.png"
    path.write_bytes(bomb_png(side + 1, side + 1))
    with pytest.raises(ValueError, match="over the limit"):
        load_image(path)
    ok = tmp_path / "ok.png"
    cv2.imwrite(str(ok), np.zeros((4, 4, 3), np.uint8))
    assert load_image(ok).shape == (4, 4, 3)


def test_datasets_check_names_a_bomb_in_a_dataset(tmp_path, bench):
    write_cold(tmp_path / "cold")
    img = sorted((tmp_path / "cold" / "freiburg" / "seq2_cloudy2" / "std_cam").iterdir())[4]
    img.write_bytes(bomb_png(30000, 30000))
    t0 = time.perf_counter()
    proc = bench("datasets", "check", "--dataset", "cold-aliasing", "--data-root", tmp_path / "cold",
                 "--set", "dataset.width=64", "--set", "dataset.height=48")
    assert time.perf_counter() - t0 < 60
    assert proc.returncode == 0 and "Traceback" not in proc.stderr, proc.stderr
    line = next(ln for ln in proc.stdout.splitlines() if "cannot be decoded" in ln)
    assert img.name in line and "ValueError" in line, line        # the size refusal, not a failed decode
