"""Latency of the offline plugins: ms per image for each descriptor, ms per 10-view opencv-sfm call (cold:
empty feature cache; warm: the references' features cached, as in a run where representatives repeat)."""

import numpy as np
import pytest

from topobench.harness.host.registry import build_registry
from topobench.testing import rendered_view_set


@pytest.fixture(scope="module")
def views():
    return rendered_view_set(10)


@pytest.fixture(scope="module")
def registry():
    return build_registry(entry_points=False)


@pytest.mark.parametrize("name", ["densevlad", "effnet-gem"])
def test_descriptor_per_image(benchmark, views, registry, name):
    images, _, _ = views
    d = registry.create("descriptor", name)
    if d.needs_fit:
        d.fit(images, rng=np.random.default_rng(0))
    d.describe(images[:1])  # load weights outside the timing
    benchmark(d.describe, images[:1])


def test_opencv_sfm_10_views_warm(benchmark, views, registry):
    images, _, K = views
    model = registry.create("ff3d", "opencv-sfm")
    model.infer(images, K)
    benchmark(model.infer, images, K)


def test_opencv_sfm_10_views_cold(benchmark, views, registry):
    images, _, K = views

    def cold():
        model = registry.create("ff3d", "opencv-sfm")
        return model.infer(images, K)

    benchmark.pedantic(cold, rounds=3, iterations=1)
