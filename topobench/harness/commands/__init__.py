"""The library calls behind the remaining commands: leaderboards, plots and reports from results (``outputs``),
dataset checks and world previews, the ``bench plugins`` listing and ``bench weights``.

May import: every room before it (``host``, ``store``, ``running``, ``studies``), ``leaderboard`` and
``plugins.weights``.
"""
