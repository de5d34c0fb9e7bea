"""The built-in plugin: registers the core's own features through the same hook as third-party plugins."""

from __future__ import annotations

from topobench import hookimpl
from topobench.harness.registry import Registry


@hookimpl
def topobench_register(registry: Registry) -> None:
    """Register every built-in descriptor, FF3D model, method and dataset (lazily, by import path)."""
    for register in _REGISTRARS:
        register(registry)


def _methods(registry: Registry) -> None:
    pass


def _datasets(registry: Registry) -> None:
    ds = "topobench.datasets.synthetic.dataset:SyntheticDataset"
    registry.add_dataset("synthetic-indoor", ds, conf={"kind": "indoor"},
                         description="embedded rendered office floor (COLD-like), generated on first use")
    registry.add_dataset("synthetic-outdoor", ds, conf={"kind": "outdoor"},
                         description="embedded rendered streets (4Seasons/RobotCar-like), generated on first use")


_REGISTRARS = [_methods, _datasets]
