"""The harness: everything between the plugins and ``bench``, as five rooms and the plugin contracts.

- ``specs``, ``errors``: the contracts plugins implement and receive (a leaf: they import nothing of topobench).
- ``host/``: the plugin host (hooks, registry) and the configuration (Table 1 defaults, validation).
- ``store/``: what is kept on disk: the content-keyed cache, image keys, input stamps, result files.
- ``running/``: planning and running grids: runner, plan, scheduler, Ray, lifecycle, progress, ``run_grid``.
- ``studies/``: experiments made of many runs or replays: sweeps, aliasing, perf and its gate, the filter replay.
- ``commands/``: the library calls behind the remaining commands (leaderboard/plot/report, datasets, plugins, weights).

Each room may import the rooms above it in this list (and specs/errors), never one below;
``tests/test_import_structure.py`` checks it. The modules ``sweeps``, ``aliasing``, ``weights_admin`` and
``metrics`` at this level are deprecated aliases of their new paths.
"""
