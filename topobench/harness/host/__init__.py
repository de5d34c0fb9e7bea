"""The plugin host: hook specifications, the registry of descriptors / FF3D models / methods / datasets, and the
configuration (Table 1 defaults, ``--set`` parsing, validation of every plugin's keys).

May import: ``harness.specs``/``errors``, and ``topobench.plugins`` (the built-in plugin, weights) through the registry.
"""
