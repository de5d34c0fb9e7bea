"""Built-in plugins: descriptors, FF3D models and methods (registered by :mod:`topobench.plugins.builtin`)."""
