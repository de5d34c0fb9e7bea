"""The synthetic world gets progress and its artifact store from the context the harness binds (issue 19):
``--cache-dir`` applies to worlds, with the same world keys."""

from pathlib import Path

import pytest

from topobench.datasets.synthetic import dataset as D
from topobench.harness.errors import UserError
from topobench.harness.specs import ArtifactStore, PluginContext, default_cache_dir
from topobench.harness.store.cache import Cache

SMALL = {"route_fraction": 0.12, "width": 64, "height": 48}


def test_a_bound_world_is_generated_into_the_store_reporting_progress_once(tmp_path):
    calls: list[tuple[str, int, int]] = []
    ds = D.SyntheticDataset(**SMALL).bind(PluginContext(lambda *a: calls.append(a), ArtifactStore(tmp_path)))
    assert ds.directory == tmp_path / "worlds" / f"indoor-{ds.config.fingerprint}"
    assert calls and calls[-1][1] == calls[-1][2] and calls[-1][0] == "rendering synthetic-indoor"
    again: list = []
    warm = D.SyntheticDataset(**SMALL).bind(PluginContext(lambda *a: again.append(a), Cache(tmp_path)))
    assert warm.directory == ds.directory and len(warm.query("night")) == len(ds.query("night"))
    assert again == []                                   # a warm load generates nothing


def test_cache_dir_applies_to_worlds_and_keeps_their_key(tmp_path, monkeypatch):
    """``bench run --cache-dir C`` puts the world under C/worlds (it followed only $TOPOBENCH_CACHE before);
    the world's directory name — its key — is the same either way."""
    from topobench.cli import main

    seen: list[Path] = []

    def generate(cfg, root, progress=None):
        seen.append(Path(root) / f"{cfg.kind}-{cfg.fingerprint}")
        raise UserError("stop before any work")

    monkeypatch.setattr(D, "generate", generate)
    args = ["run", "--method", "allom", "--query", "night", "--seeds", "0", "--quiet", "--out", str(tmp_path / "r"),
            *[f"--set=dataset.{k}={v}" for k, v in SMALL.items()]]
    assert main([*args, "--cache-dir", str(tmp_path / "c")]) == 2
    assert main(args) == 2
    name = f"indoor-{D.SyntheticDataset(**SMALL).config.fingerprint}"
    assert seen == [tmp_path / "c" / "worlds" / name, default_cache_dir() / "worlds" / name]
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize("store", [None, "bound"])
def test_world_verification_goes_through_the_store(tmp_path, store, monkeypatch):
    checked: list[Path] = []

    class Counting(ArtifactStore):
        def verified_hashes(self, directory, files):
            checked.append(directory)
            return super().verified_hashes(directory, files)

    ds = D.SyntheticDataset(**SMALL, root=str(tmp_path / "w"))
    if store:
        ds.bind(PluginContext(store=Counting(tmp_path)))
    ds.map_sequences()
    assert checked == ([ds.directory] if store else [])


@pytest.mark.parametrize("command", ["aliasing", "datasets check", "world preview", "plot map"])
def test_every_command_that_reads_a_world_binds_it(tmp_path, monkeypatch, command):
    """Outside ``bench run`` too, a world is generated into the command's cache with the process's progress
    printer (an unbound world would render silently and re-read every image on each check); ``bench aliasing``
    honours ``--cache-dir`` for the world as its runs do."""
    from topobench.cli import main

    bound: list[tuple[object, object]] = []

    def generate(cfg, root, progress=None):
        bound.append((Path(root), progress))
        raise UserError("stop before any work")

    monkeypatch.setattr(D, "generate", generate)
    monkeypatch.setenv("TOPOBENCH_CACHE", str(tmp_path / "default"))
    sets = [f"--set=dataset.{k}={v}" for k, v in SMALL.items()]
    args = {"aliasing": ["aliasing", "--query", "night", "--quiet", "--cache-dir", str(tmp_path / "c"),
                         "--out", str(tmp_path / "r"), *sets],
            "datasets check": ["datasets", "check", "--dataset", "synthetic-indoor", *sets],
            "world preview": ["world", "preview", "--output", str(tmp_path / "w.png"), *sets],
            "plot map": ["plot", "map", "--output", str(tmp_path / "m.png"), *sets]}[command]
    assert main(args) == 2
    root = tmp_path / ("c" if command == "aliasing" else "default") / "worlds"
    assert [r for r, _ in bound] == [root]
    assert bound[0][1] is not None                          # the progress printer, not silence
