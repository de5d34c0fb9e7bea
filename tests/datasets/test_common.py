"""The real-dataset base (topobench/datasets/common.py): the template method around the adapters' hooks."""

from pathlib import Path

import numpy as np
import pytest

from topobench.datasets.common import NamedSplitDataset, Traversal
from topobench.harness.errors import UserError
from topobench.harness.specs import Frame


class Fake(NamedSplitDataset):
    """Three frames per traversal, one skipped item each; ``restrict`` keeps the first ``keep`` frames."""

    name = "fake"

    def __init__(self, map_names: list[str], query_names: list[str], keep: int = 3) -> None:
        self.map_names, self.query_names, self.keep = map_names, query_names, keep
        self.read: list[str] = []
        self.restricted: list[list[str]] = []

    def read_traversal(self, name: str, problems):
        self.read.append(name)
        problems.add("unreadable things", f"{name}/x.bin")
        frames = [Frame(k, float(k), Path(f"{name}/{k}.png"), np.array([k, 0.0, 0.0]), np.zeros(3)) for k in range(3)]
        return Traversal(frames, np.eye(3), condition=name.upper(), extras={"ids": [10, 11, 12]})

    def restrict(self, traversals):
        self.restricted.append(list(traversals))
        return {n: Traversal(t.frames[: self.keep], t.intrinsics, t.condition, extras=t.extras)
                for n, t in traversals.items()}


def test_the_base_reads_each_traversal_once_and_builds_the_sequences(capsys):
    ds = Fake(["a", "b"], ["b", "c"], keep=2)
    (a, b), (b2, c) = ds.map_sequences(), ds.query_sequences()
    assert ds.read == ["a", "b", "c"] and b2 is b
    assert ds.restricted == [["a", "b", "c"]]           # the adapter sees every traversal together
    assert [len(s) for s in (a, b, c)] == [2, 2, 2] and c.condition == "C" and c.name == "c"
    assert c.extras == {"ids": [10, 11, 12]} and np.array_equal(c.intrinsics, np.eye(3))
    assert list(ds.problems) == ["a", "b", "c"] and ds.problems["b"].counts == {"unreadable things": 1}
    warnings = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("warning:")]
    assert warnings == [f"warning: {n}: skipped 1 unreadable things (e.g. {n}/x.bin)" for n in "abc"]
    assert ds.notes == []


def test_load_sequence_alone_starts_fresh_problems(capsys):
    ds = Fake([], [])
    for _ in range(2):
        s = ds.load_sequence("z")
    assert len(s) == 3 and ds.problems["z"].counts == {"unreadable things": 1}   # not counted twice
    assert capsys.readouterr().err.count("warning: z:") == 2                      # reported per load


@pytest.mark.parametrize("bad", ["../x", "a/b", " a", "."])
def test_a_path_is_not_a_sequence_name(bad):
    with pytest.raises(UserError, match="is not a sequence name"):
        Fake(["a"], [bad]).query_sequences()
