"""What the harness keeps on disk: the content-keyed cache (and its FF3D/descriptor wrappers), image keys, the
stamp files that make input verification cheap, and the result files (``result.json`` + ``frames.csv``).

May import: ``harness.specs``/``errors``, ``harness.host``, ``topobench.hashing`` and ``localization.images``.
"""
