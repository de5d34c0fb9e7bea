"""Studies made of many runs or of replays: parameter sweeps and ablations, the perceptual-aliasing study, the
latency suite (``bench perf``) and the replay of a recorded filter stream.

May import: ``harness.specs``/``errors``, ``host``, ``store``, ``running``, ``leaderboard``, ``localization``.
"""
