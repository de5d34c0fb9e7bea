"""Running grids: the runner (one run), its evaluation loop (start frames and scoring), its inputs check, the
plugin boundary (contract checks and call timeouts), plan, scheduler and Ray executor (many runs), process
lifecycle, progress and stage timing, and ``run_grid``
(``bench run`` as a call).

May import: ``specs``/``errors``, ``host``, ``store``, ``_version``, ``metrics``, ``geometry``, ``localization`` and
``leaderboard`` (the table it prints).
"""
