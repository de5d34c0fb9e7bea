"""The filter of method 'ours' with simulated observations (test code, not a registered plugin):
a known corridor map and a metric observation = true pose + noise."""

from types import SimpleNamespace

import numpy as np

from topobench.geometry import se2
from topobench.harness.host.config import resolve
from topobench.harness.running.timing import StageTimer
from topobench.harness.specs import QueryFrame
from topobench.localization.images import encode_jpeg
from topobench.localization.topomap import cluster_places, place_models
from topobench.plugins.methods.ours import Ours, TopoMap


def _descriptors(x, period=None, dim=16, seed=0, scale=1.0):
    rng = np.random.default_rng(seed)
    freq = rng.uniform(0.2, 1.2, dim // 2) * scale
    phase = rng.uniform(0, 2 * np.pi, dim // 2)
    xx = np.asarray(x) % period if period else np.asarray(x)
    d = np.concatenate([np.cos(np.outer(xx, freq) + phase), np.sin(np.outer(xx, freq) + phase)], axis=1)
    return (d / np.linalg.norm(d, axis=1, keepdims=True)).astype(np.float32)


def _corridor_map():
    xs = np.concatenate([np.arange(0, 20, 0.1), np.arange(0.05, 20, 0.1)])
    ys = np.concatenate([np.full(200, 0.1), np.full(200, -0.1)])
    poses = np.stack([xs, ys, np.zeros_like(xs)], 1)
    desc = _descriptors(xs)
    labels = cluster_places(poses, 50, 15)
    places = place_models(poses, desc, labels)
    reps = np.arange(0, len(poses), 10)
    jpg = encode_jpeg(np.zeros((8, 8, 3), np.uint8))
    return TopoMap(places, labels[reps], poses[reps], desc[reps], None, reps, images=[jpg] * len(reps))


class SimulatedOurs(Ours):
    """Ours whose metric observation is the true pose plus noise; or, uninformative, no metric observation and
    a constant appearance likelihood, with the initial appearance anchors given (``anchors``)."""

    def __init__(self, truth, noise, informative=True, anchors=None):
        super().__init__()
        self.truth, self.noise, self.informative, self.anchors = truth, noise, informative, anchors

    def _appearance(self, m, q):
        return super()._appearance(m, q) if self.informative else np.zeros(m.places.n_places)

    def _metric_observation(self, m, cand_places, q, q_img, q_K, context, diag):
        refs = m.reps_of(cand_places)[:9] if self.anchors is None else self.anchors
        diag["metric_status"] = "ok" if self.informative else "simulated failure"
        if not self.informative:
            return None, refs
        rng = np.random.default_rng(q.index)
        return self.truth[q.index] + rng.normal(0, self.noise), refs


def _run(method, m, truth, period=None, seed=0, steps=None, desc_fn=None):
    core, _ = resolve({})
    ds = SimpleNamespace(motion_noise=(0.025, 0.01, 0.015), tolerances=(0.5, 5.0), query_stride=1)
    ctx = SimpleNamespace(ff3d=SimpleNamespace(input_size=(8, 8)), config=core, rng=np.random.default_rng(seed),
                          timer=StageTimer(), dataset=ds)
    odo = np.zeros_like(truth)
    odo[1:] = se2.between(truth[:-1], truth[1:])
    desc = desc_fn(truth[:, 0]) if desc_fn else _descriptors(truth[:, 0], period)
    stream = [QueryFrame(i, i * 0.2, np.zeros((8, 8, 3), np.uint8), odo[i], None, desc[i])
              for i in range(len(truth) if steps is None else steps)]
    states = []
    gen = method.localize(m, stream, ctx)
    ests = []
    for e in gen:
        ests.append(e)
        states.append(e.diagnostics)
    return ests


def test_filter_converges_and_tracks():
    truth = np.stack([np.linspace(1, 15, 120), np.full(120, 0.05), np.zeros(120)], 1)
    m = _corridor_map()
    ests = _run(SimulatedOurs(truth, [0.05, 0.05, 0.02]), m, truth)
    err = np.array([np.hypot(*(e.pose[:2] - truth[e.index, :2])) for e in ests])
    yaw = np.degrees(np.abs([se2.wrap(e.pose[2] - truth[e.index, 2]) for e in ests]))
    assert np.median(err[10:]) < 0.15 and err[10:].max() < 0.5
    assert np.percentile(yaw[10:], 90) < 5.0


def test_identical_seeds_identical_output():
    truth = np.stack([np.linspace(1, 5, 30), np.zeros(30), np.zeros(30)], 1)
    m = _corridor_map()
    a = _run(SimulatedOurs(truth, [0.05, 0.05, 0.02]), m, truth, seed=3)
    b = _run(SimulatedOurs(truth, [0.05, 0.05, 0.02]), m, truth, seed=3)
    c = _run(SimulatedOurs(truth, [0.05, 0.05, 0.02]), m, truth, seed=4)
    np.testing.assert_array_equal([e.pose for e in a], [e.pose for e in b])
    assert not np.array_equal([e.pose for e in a], [e.pose for e in c])


def _aliased_map():
    """Two identical 10 m halves: descriptor = [f(x mod 10), ±0.45] (mode A / mode B), so a query descriptor
    [f(x mod 10), 0] is exactly equidistant from both, while A and B differ enough (δ ≈ 0.34) to both be
    selected as references. f has high spatial frequency: representatives 1 m apart are dissimilar."""
    xs = np.concatenate([np.arange(0, 20, 0.1), np.arange(0.05, 20, 0.1)])
    poses = np.stack([xs, np.zeros_like(xs), np.zeros_like(xs)], 1)
    desc = _aliased_desc(xs, np.where(xs < 10, 0.45, -0.45))
    labels = np.floor(xs / 2.5).astype(np.int64)  # hand-made places of 2.5 m
    places = place_models(poses, desc, labels)
    reps = []
    for j in range(places.n_places):
        members = np.flatnonzero(labels == j)
        reps += [members[np.argmin(xs[members])], members[np.argmax(xs[members])]]
    reps = np.array(reps)
    jpg = encode_jpeg(np.zeros((8, 8, 3), np.uint8))
    return TopoMap(places, labels[reps], poses[reps], desc[reps], None, reps, images=[jpg] * len(reps))


def _aliased_desc(x, side):
    f = _descriptors(np.asarray(x) % 10.0, dim=32, seed=1, scale=6.0)
    d = np.concatenate([f, np.asarray(side, np.float32).reshape(-1, 1) * np.ones((len(f), 1))], axis=1)
    return (d / np.linalg.norm(d, axis=1, keepdims=True)).astype(np.float32)


def test_aliased_start_keeps_both_modes():
    """Symmetric (aliased) start, uninformative observations: after 20 steps each of the two symmetric modes
    still holds at least 20 % of the weight."""
    import topobench.localization.filter as pf

    truth = np.stack([np.linspace(2, 3.5, 21), np.zeros(21), np.zeros(21)], 1)
    m = _aliased_map()
    twins = np.flatnonzero(np.isclose(m.rep_pose[:, 0] % 10.0, 2.45))  # the same spot in both halves
    assert len(twins) == 2
    method = SimulatedOurs(truth, 0.0, informative=False, anchors=twins)
    captured = {}
    real = pf.dominant_mode

    def spy(x, w, c, cell, **kw):  # observe the particle set at each pose-estimation step
        captured["x"], captured["w"] = x.copy(), w.copy()
        return real(x, w, c, cell=cell, **kw)

    pf.dominant_mode = spy
    try:
        ests = _run(method, m, truth, desc_fn=lambda x: _aliased_desc(x, np.zeros(len(x))))
    finally:
        pf.dominant_mode = real
    assert len(ests) == 21
    x, w = captured["x"], captured["w"]
    half_a, half_b = w[x[:, 0] < 10].sum(), w[x[:, 0] >= 10].sum()  # the two symmetric modes
    assert half_a >= 0.2 and half_b >= 0.2, (half_a, half_b)
