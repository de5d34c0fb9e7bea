"""``bench report``: one static, offline HTML page (leaderboard, descriptor × FF3D matrix, plots).

The page references only files written next to it (``<name>_files/``), loads nothing from the network and
reflows on a phone (viewport meta, scrollable tables, images scaled to the width).
"""

from __future__ import annotations

import base64
import hashlib
import html
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path

from topobench.harness.store.results import RunResult
from topobench.leaderboard.escape import cell

__all__ = ["write_report"]

_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;margin:0 auto;max-width:68em;padding:0 1em;
line-height:1.45;color:#222}
h1{font-size:1.5em}h2{font-size:1.2em;margin-top:2em;border-bottom:1px solid #ddd}h3{font-size:1em}
.scroll{overflow-x:auto;-webkit-overflow-scrolling:touch}
table{border-collapse:collapse;font-size:.85em;white-space:nowrap}
th,td{border:1px solid #ccc;padding:.25em .5em;text-align:right}th{background:#f4f4f4}
.l1 :is(td,th):nth-child(-n+1),.l2 :is(td,th):nth-child(-n+2),.l3 :is(td,th):nth-child(-n+3),
.l4 :is(td,th):nth-child(-n+4),.l5 :is(td,th):nth-child(-n+5){text-align:left}
img{max-width:100%;height:auto;border:1px solid #eee}
.note{color:#555;font-size:.85em}
"""
#: The page runs no script and loads only its own figures and its inline style sheet (by its hash): a name in
#: the results that slipped past the escaping still could not run or fetch anything.
CSP = ("default-src 'none'; img-src 'self' data:; "
       f"style-src 'sha256-{base64.b64encode(hashlib.sha256(_CSS.encode()).digest()).decode()}'; "
       "base-uri 'none'; form-action 'none'")


def _tables_html(text: str, labels: int = 2) -> str:
    """Wrap each rendered table in a horizontally scrollable block whose first ``labels`` columns (the group
    fields) are left-aligned, the numbers right-aligned; notes after it in a paragraph."""
    head, sep, notes = text.partition("</table>")
    out = f'<div class="scroll l{min(max(labels, 1), 5)}">{head}{sep}</div>'
    if notes.strip():
        out += f'<p class="note">{notes.strip()}</p>'
    return out


def write_report(results: Sequence[RunResult], path: Path, title: str = "topobench report",
                 max_query_plots: int = 12) -> Path:
    """Write the report for ``results`` to ``path`` (HTML) and its figures to ``<stem>_files/``."""
    from topobench.leaderboard.plots import plot_errors_over_frames, plot_recall, plot_trajectory
    from topobench.leaderboard.table import leaderboard, matrix, render, render_matrix, results_frame, tolerance_note

    path = Path(path)
    files = path.parent / f"{path.stem}_files"
    files.mkdir(parents=True, exist_ok=True)
    results = [r for r in results if r.status == "ok"]
    df = results_frame(results)
    datasets = ", ".join(cell(d, "html") for d in sorted(df["dataset"].unique()))
    parts = [f"<h1>{html.escape(title)}</h1>",
             f'<p class="note">{len(results)} runs; datasets: {datasets}; '
             "aggregation: runs → mean over seeds per query → equal-weight mean over a dataset's queries.</p>"]
    note = tolerance_note(df, "html")
    if note:
        parts.append(f'<p class="note">{note}</p>')

    parts.append("<h2>Leaderboard (paper Table 2 layout)</h2>")
    board = leaderboard(df, latency=True)    # one row per method × descriptor × FF3D × differing config
    by = board.attrs["row_keys"]
    lb_html = render(board, "html", by=by)
    parts.append(_tables_html(lb_html, labels=1 + len(by)))   # dataset + the row-key fields

    parts.append("<h2>Descriptor × FF3D matrix (AUC<sub>avg</sub>)</h2>")
    for block in render_matrix(matrix(df, "descriptor", "ff3d", "auc_avg"), "html").split("<h3>"):
        if block.strip():
            title_part, _, table = block.partition("</h3>")
            parts.append(f"<h3>{title_part}</h3>" + _tables_html(table, labels=1))

    parts.append("<h2>Recall curves</h2>")
    img = plot_recall(results, files / "recall.png", fields=by)
    parts.append(_img(img, path, "recall R_loc(λr, λδ) per method"))

    parts.append("<h2>Position error over frames (lowest seed of each)</h2>")
    by_query: dict[tuple[str, str], dict[tuple, RunResult]] = defaultdict(dict)
    for r in sorted(results, key=lambda r: (-1 if r.run.get("seed") is None else r.run["seed"])):
        by_query[(r.run["dataset"], r.run["query"])].setdefault(tuple(r.run.get(f) for f in by), r)
    for k, ((ds, q), runs) in enumerate(sorted(by_query.items())):
        if k >= max_query_plots:
            parts.append(f'<p class="note">… {len(by_query) - k} more queries not shown.</p>')
            break
        img = plot_errors_over_frames(list(runs.values()), files / f"errors_{_slug(ds)}_{_slug(q)}.png", fields=by)
        parts.append(f"<h3>{cell(ds, 'html')}: {cell(q, 'html')}</h3>" + _img(img, path, f"errors on {q}"))

    parts.append("<h2>Trajectories (best run of each group)</h2>")
    best: dict[tuple, RunResult] = {}
    for r in results:
        key = tuple(r.run.get(f) for f in by)
        if key not in best or r.metrics["auc"] > best[key].metrics["auc"]:
            best[key] = r
    for key, r in sorted(best.items(), key=lambda kv: str(kv[0])):
        name = "_".join(_slug(v) for v in key)
        img = plot_trajectory(r, files / f"trajectory_{name}.png")
        parts.append(f"<h3>{cell(' / '.join(map(str, key)), 'html')}: {cell(r.run['query'], 'html')}, seed "
                     f"{r.run.get('seed')}</h3>" + _img(img, path, "trajectory"))

    page = ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<meta http-equiv=\"Content-Security-Policy\" content=\"{CSP}\">"
            "<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">"
            f"<title>{html.escape(title)}</title><style>{_CSS}</style></head><body>\n"
            + "\n".join(parts) + "\n</body></html>\n")
    path.write_text(page, encoding="utf-8")
    return path


def _img(img: Path, page: Path, alt: str) -> str:
    rel = img.relative_to(page.parent).as_posix()
    return f'<p><img src="{html.escape(rel)}" alt="{cell(alt, "html")}" loading="lazy"></p>'


def _slug(v: object, limit: int = 60) -> str:
    """A file-name part for ``v``: letters, digits and dots; a longer one is cut and given a hash of the whole
    (every figure's name stays under the file system's 255 bytes and distinct)."""
    import re

    slug = re.sub(r"[^A-Za-z0-9.]+", "-", str(v)).strip("-") or "none"
    return slug if len(slug) <= limit else f"{slug[:limit]}-{hashlib.sha256(str(v).encode()).hexdigest()[:8]}"
