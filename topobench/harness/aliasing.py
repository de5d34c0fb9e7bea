"""Deprecated alias of :mod:`topobench.harness.studies.aliasing`
(moved after 0.1.0; kept for one release, with a DeprecationWarning)."""

from topobench._deprecation import moved

moved(__name__, "topobench.harness.studies.aliasing")
