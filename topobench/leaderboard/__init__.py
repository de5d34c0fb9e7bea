"""Leaderboards, matrices and plots over stored results (reads ``results/`` only)."""
