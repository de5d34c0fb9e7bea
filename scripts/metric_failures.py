"""Why the metric observation failed, per method and query: the share of evaluated frames by cause.

Reads the ``metric_status`` column that ``ours`` and ``vpr-ff3d`` write to ``frames.csv`` (one row per evaluated
frame) and sorts it into the causes DESIGN §6 names: too few references (``alg:reference_selection`` kept fewer
than two), registration failure (the FF3D model raised ``FF3DFailure``: e.g. opencv-sfm could not register the
views) and degenerate alignment (the Sim(2) fit of ``eq:metric_model_call``'s output failed).

    python scripts/metric_failures.py results/ [--where method=ours]
"""

from __future__ import annotations

import argparse
import sys
from collections import defaultdict
from pathlib import Path

from topobench.harness.store.results import iter_results

CAUSES = ("ok", "too few references", "registration failure", "degenerate alignment", "other")


def cause(status: object) -> str:
    s = str(status)
    if s == "ok":
        return "ok"
    if s.startswith("too few references"):
        return "too few references"
    if s.startswith("FF3DFailure"):
        return "registration failure"
    if s.startswith("DegenerateAlignment"):
        return "degenerate alignment"
    return "other"


def breakdown(roots: list[Path], where: dict[str, str]) -> dict[tuple[str, str], dict[str, int]]:
    counts: dict[tuple[str, str], dict[str, int]] = defaultdict(lambda: dict.fromkeys(CAUSES, 0))
    for r in iter_results(*roots):
        if any(str(r.run.get(k)) != v for k, v in where.items()):
            continue
        f = r.frames
        if "metric_status" not in f:
            continue
        if "evaluated" in f:
            f = f[f["evaluated"].astype(bool)]
        c = counts[(r.run["method"], r.run["query"])]
        for status in f["metric_status"]:
            c[cause(status)] += 1
    return counts


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("results", nargs="+", type=Path)
    ap.add_argument("--where", action="append", default=[], metavar="KEY=VALUE")
    a = ap.parse_args(argv)
    where = dict(w.split("=", 1) for w in a.where)
    rows = breakdown(a.results, where)
    print("| method | query | frames | FF3D failed [%] | too few references [%] | registration failure [%] "
          "| degenerate alignment [%] | other [%] |")
    print("|---|---|---:|---:|---:|---:|---:|---:|")
    for (m, q), c in sorted(rows.items()):
        n = sum(c.values())
        pct = {k: 100.0 * v / n for k, v in c.items()}
        print(f"| {m} | {q} | {n} | {100 - pct['ok']:.1f} | {pct['too few references']:.1f} | "
              f"{pct['registration failure']:.1f} | {pct['degenerate alignment']:.1f} | {pct['other']:.1f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
