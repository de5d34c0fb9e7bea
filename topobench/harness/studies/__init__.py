"""Studies made of many runs or of replays: parameter sweeps and ablations, the perceptual-aliasing study, the
latency measurements (``bench perf``) and the regression gate (``bench perf compare``), and the replay of a recorded
filter stream.

May import: ``specs``/``errors``, ``host``, ``store``, ``running``, ``leaderboard``, ``localization`` and ``testing``
(the rendered views that time the FF3D models of a sweep).
"""
