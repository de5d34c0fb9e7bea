"""Declared lineage of the synthetic world's code: which code makes the same pixels as an earlier one.

A world's fingerprint (:attr:`~topobench.datasets.synthetic.generator.WorldConfig.fingerprint`) hashes the
code of ``world.py``, ``renderer.py`` and ``generator.py`` (their AST, without comments, formatting and
docstrings), so any change to them makes a new world, a new directory and new keys everywhere the
fingerprint enters. A change that provably makes the same pixels, trajectories and manifest — a
restructuring — may instead map its module's new code hash to the old one here: the world keeps its
fingerprint and is not generated again. The map names exact hashes, so the next edit of that module makes a
new world again unless it is declared too. This module itself is not hashed.

Each entry needs its proof in the commit that adds it: the pinned fingerprints of
``tests/datasets/test_synthetic.py`` unchanged, and a world generated before and after with the same
``content_sha256``.
"""

from __future__ import annotations

__all__ = ["SAME_PIXELS"]

#: sha256 of a module's code (``generator._code_of``) → sha256 of the earlier code that makes the same pixels
SAME_PIXELS: dict[str, str] = {
    # generator.py, issue 19: key_of and default_cache_dir come from the specs instead of the cache (the same
    # functions), and this lookup; nothing else changed
    "d65e7d0566e3b41b21ac19f2cb7d673340fe65c06f4d11b21a2aac80ac8aeaf2":
        "367b5b8a649aa884600e54e0143f5b3c5d0aa5b029ef2d7c0514ef319f9001a2",
}
