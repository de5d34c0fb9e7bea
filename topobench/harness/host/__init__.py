"""The plugin host: hook specifications, the registry of descriptors / FF3D models / methods / datasets, and the
configuration (Table 1 defaults, ``--set`` parsing, validation of every plugin's keys).

May import: ``specs``/``errors``, ``_version`` and ``plugins`` (the built-in plugin and the weights' specs,
through the registry).
"""
