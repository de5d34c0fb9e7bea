"""The query stream's odometry and the per-frame diagnostics row: fast paths with the general path's values."""

from __future__ import annotations

import numpy as np
import pytest

from topobench.geometry import se2
from topobench.harness.running import runner as R
from topobench.harness.specs import Frame, Sequence


def _sequence(tmp_path, n=60, seed=0):
    rng = np.random.default_rng(seed)
    odo = np.column_stack([rng.normal(0.2, 0.1, n), rng.normal(0, 0.05, n), rng.normal(0, 1.5, n)])  # |θ| > π too
    odo[5] = [-0.0, 0.0, -0.0]
    frames = [Frame(i, 0.1 * i, tmp_path / f"{i:04d}.png", np.zeros(3), odo[i]) for i in range(n)]
    return Sequence("q", frames)


def _general(seq, stride):
    """The stream's odometry as the general loop composes it: ``u_t`` = the increments since the last
    yielded frame, each step one ``se2.compose`` (identity for frame 0)."""
    out, acc = [], se2.identity()
    for i, f in enumerate(seq.frames):
        acc = se2.compose(acc, f.odometry) if i else se2.identity()
        if i % stride == 0:
            out.append((f.index, acc.copy()))
            acc = se2.identity()
    return out


@pytest.mark.parametrize("stride", [1, 2, 3])
def test_stream_odometry_is_the_composition_bit_for_bit(tmp_path, stride, monkeypatch):
    monkeypatch.setattr(R, "frame_key", lambda path, transform="": str(path))    # no image files needed
    seq = _sequence(tmp_path)
    got = [(q.index, q.odometry) for q in R.query_stream(seq, np.zeros((len(seq.frames), 4), np.float32), stride)]
    want = _general(seq, stride)
    assert [i for i, _ in got] == [i for i, _ in want]
    for (_, a), (_, b) in zip(got, want, strict=True):
        assert a.tobytes() == b.tobytes()       # signed zeros included
    if stride == 1:
        assert not np.shares_memory(got[1][1], got[2][1])


@pytest.mark.parametrize("value", [[], [3, 1, 2], [1.5, -0.0, 1e-300, float("nan"), float("inf")], [1, 2.5],
                                   [True, 2], [2**70, 3], [np.int64(3), 4], (1, 2), np.array([[1, 2], [3, 4]]),
                                   [0.1 + 0.2, 1 / 3]])
def test_flat_diag_lists_read_as_numpys_flattening(value):
    want = ";".join(str(x) for x in np.asarray(value).ravel().tolist())
    assert R._flat_diag({"k": value}) == {"k": want}
