"""What the harness keeps on disk: the content-keyed cache (and its FF3D/descriptor wrappers), image keys, the
stamp files that make input verification cheap, and the result files (``result.json`` + ``frames.csv``).

May import: ``specs``/``errors``, ``host``, ``hashing`` and ``localization.images``.
"""
