"""The library calls behind the remaining commands: leaderboards, plots and reports from results (``outputs``),
dataset checks and world previews, the ``bench plugins`` listing and ``bench weights``.

May import: ``specs``/``errors``, ``host``, ``store``, ``running``, ``studies``, ``leaderboard``, ``localization``,
``notebook`` and ``plugins.weights``.
"""
