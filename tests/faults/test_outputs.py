"""Issue 29, outputs: result names that hold every special character of every format cannot be turned against
the reader of a leaderboard (every ``--format``, the ``--matrix`` view), of the report or of a figure. HTML is
checked by parsing it (no ``<script>`` element, no ``on*`` attribute, the names shown as text), markdown by its
cell count, LaTeX by its unescaped specials, CSV by what a spreadsheet would evaluate."""

from __future__ import annotations

import csv
import io
import json
import re
import time
import warnings
from html.parser import HTMLParser

import numpy as np
import pandas as pd
import pytest

from topobench.harness.store.results import RunResult, make_run, write_result
from topobench.metrics import summarize

#: one name per run field, together holding the specials of every format (and a terminal escape, a newline, a
#: bidirectional override); two datasets with different tolerances, so that the tolerance note names them too
METHOD = '=HYPERLINK("http://x")<script>alert(1)</script>'
DESCRIPTOR = "+d<img src=x onerror=alert(1)>|a|b"
FF3D = "-f\n| x | y |\\textbf{x} & 100% $1 #2 _ {b} ~ ^"
DATASETS = {"@ds<svg onload=alert(1)>$x^$": (0.5, 5.0), "ds2 $ \x1b[31mred\x1b[0m\u202eevil": (5.0, 10.0)}
QUERY = "q$y^$`c`*em*[l](javascript:alert(1))\r\n<b onclick=alert(1)>x</b>"
NAMES = [METHOD, DESCRIPTOR, FF3D, *DATASETS, QUERY]


def _write(out, method, dataset, seed, query=QUERY, tolerances=None):
    r, d = tolerances or DATASETS[dataset]
    rng = np.random.default_rng(seed)
    n = 21
    e_p, e_th = rng.exponential(0.3 * r, n), rng.exponential(0.3 * d, n)
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    gt = np.stack([10 * np.cos(t), 5 * np.sin(t), t], 1)
    frames = pd.DataFrame({"index": np.arange(n), "timestamp": np.arange(n) * 0.1, "x": gt[:, 0] + e_p,
                           "y": gt[:, 1], "yaw": gt[:, 2], "gt_x": gt[:, 0], "gt_y": gt[:, 1], "gt_yaw": gt[:, 2],
                           "e_p": e_p, "e_theta_deg": e_th, "evaluated": [False] + [True] * (n - 1)})
    metrics = summarize(e_p[1:], e_th[1:], r, d) | {"map_size_mib": 1.0 + seed, "tolerance_r": r,
                                                     "tolerance_delta": d}
    run = make_run(method, DESCRIPTOR, FF3D, dataset, query, seed, {})
    timing = {"descriptor_s": 0.1, "filter_s": 0.1, "total_s": 1.0, "n_query_frames": n}
    write_result(out, RunResult(run, metrics, timing, {}), frames)


@pytest.fixture
def hostile(tmp_path):
    out = tmp_path / "results"
    for k, (method, ds) in enumerate((m, d) for m in (METHOD, "plain") for d in DATASETS):
        _write(out, method, ds, k)
    return out


class _Page(HTMLParser):
    """Every start tag with its attributes, and the page's text."""

    def __init__(self) -> None:
        super().__init__(convert_charrefs=True)
        self.tags: list[tuple[str, dict[str, str | None]]] = []
        self.text: list[str] = []

    def handle_starttag(self, tag, attrs):
        self.tags.append((tag, dict(attrs)))

    def handle_startendtag(self, tag, attrs):
        self.tags.append((tag, dict(attrs)))

    def handle_data(self, data):
        self.text.append(data)


def assert_inert_html(page: str, images_under: str | None = None) -> _Page:
    p = _Page()
    p.feed(page)
    p.close()
    names = [t for t, _ in p.tags]
    assert "script" not in names and "svg" not in names, names
    handlers = [(t, a) for t, attrs in p.tags for a in attrs if a.lower().startswith("on")]
    assert not handlers, handlers
    for t, attrs in p.tags:
        if t == "img":   # only the report's own figures
            assert images_under is not None and str(attrs["src"]).startswith(images_under), attrs
        if t == "a" or "href" in attrs:
            raise AssertionError(f"a link in the page: {t} {attrs}")
    text = "".join(p.text)
    assert "<script>alert(1)</script>" in text and "<img src=x onerror=alert(1)>" in text   # shown, as text
    return p


def _bench_out(bench, *args) -> str:
    proc = bench(*args)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "Traceback" not in proc.stderr
    return proc.stdout


_UNESCAPED_PIPE = re.compile(r"(?<!\\)\|")


def assert_markdown_cells(text: str) -> None:
    rows = [ln for ln in text.splitlines() if ln.startswith("|")]
    assert len(rows) >= 3, text
    widths = {len(_UNESCAPED_PIPE.findall(ln)) for ln in rows}
    assert len(widths) == 1, rows             # no name split a cell or a row
    ours = text.replace("<u>", "").replace("</u>", "")      # the smallest map's own underline
    assert not re.search(r"(?<!\\)<", ours), text          # no other markup: every < is escaped
    assert "\x1b" not in text and "\u202e" not in text and "\r" not in text


_LATEX_COMMANDS = re.compile(r"\\(textbackslash|textasciitilde|textasciicircum|textless|textgreater|textbar)\{\}")


def assert_latex_escaped(text: str) -> None:
    body = _LATEX_COMMANDS.sub("", text)
    body = re.sub(r"\\(textbf|underline)\{([^{}]*)\}", r"\2", body)
    body = body.replace("\\\\", "")                             # row ends
    body = re.sub(r"\\(begin|end)\{tabular\}(\{[lrc]*\})?", "", body).replace("\\hline", "")
    for ch in "$#%^~_":
        assert not re.search(r"(?<!\\)" + re.escape(ch), body), (ch, text)
    assert "\x1b" not in text and "\n|" not in text
    rows = [ln for ln in text.splitlines() if ln.rstrip().endswith("\\\\")]
    amps = {len(re.findall(r"(?<!\\)&", ln)) for ln in rows}
    assert len(amps) == 1, rows                               # no name added a column
    assert body.count("{") - body.count("\\{") == body.count("}") - body.count("\\}")


def assert_csv_inert(text: str) -> None:
    rows = list(csv.reader(io.StringIO(text)))
    cells = [c for row in rows for c in row]
    for c in cells:
        if c[:1] in ("=", "+", "@") or (c[:1] == "-" and c != "-"):
            try:
                float(c)
            except ValueError:
                raise AssertionError(f"a CSV cell a spreadsheet would evaluate: {c!r}") from None
    assert "'" + METHOD in cells and "'" + DESCRIPTOR in cells


@pytest.mark.parametrize("fmt", ["html", "markdown", "latex", "csv", "json", "plain"])
@pytest.mark.parametrize("view", ["table", "matrix"])
def test_every_leaderboard_format_escapes_hostile_names(hostile, bench, fmt, view):
    extra = ["--matrix", "descriptor,ff3d"] if view == "matrix" else ["--by", "method,descriptor,ff3d,query"]
    out = _bench_out(bench, "leaderboard", hostile, "--format", fmt, *extra)
    if fmt == "html":
        assert_inert_html(out)
    elif fmt == "markdown":
        assert_markdown_cells(out)
    elif fmt == "latex":
        assert_latex_escaped(out)
    elif fmt == "csv":
        assert_csv_inert(out)
    elif fmt == "json":
        data = json.loads(out)
        shown = json.dumps(data, ensure_ascii=False)
        assert METHOD in (data if view == "matrix" else [r["method"] for r in data]) or METHOD in shown
    else:
        assert "\x1b" not in out and "\u202e" not in out and "\r" not in out
        assert "\\x1b[31mred" in out or view == "matrix"


def test_the_report_is_inert_and_forbids_scripts(hostile, bench, tmp_path):
    page_path = tmp_path / "site" / "report.html"
    _bench_out(bench, "report", hostile, "-o", page_path)
    page = page_path.read_text()
    p = assert_inert_html(page, images_under="report_files/")
    csp = [a.get("content") for t, a in p.tags if t == "meta"
           and str(a.get("http-equiv", "")).lower() == "content-security-policy"]
    assert len(csp) == 1, p.tags[:5]
    rules = {d.split()[0]: d.split()[1:] for d in str(csp[0]).split(";") if d.strip()}
    assert rules["default-src"] == ["'none'"] and "script-src" not in rules          # no script at all
    assert rules["img-src"] == ["'self'", "data:"]
    assert "'unsafe-inline'" not in rules["style-src"]
    assert len(list((tmp_path / "site" / "report_files").glob("*.png"))) >= 4      # the figures were drawn
    text = "".join(p.text)
    for ds in DATASETS:   # the "datasets:" note and the tolerance note, escaped but readable
        assert ds.split("$")[0].replace("\x1b", "\\x1b") in text.replace("\x1b", "\\x1b")


@pytest.mark.parametrize("kind", ["errors", "recall", "trajectory"])
def test_a_dollar_in_a_name_does_not_break_a_figure(hostile, bench, tmp_path, kind):
    where = ["--where", "method=plain"] if kind != "recall" else []
    if kind == "errors":
        where += ["--where", f"dataset={next(iter(DATASETS))}"]
    target = hostile if kind != "trajectory" else next(p for p in hostile.iterdir() if p.name.startswith("plain"))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        _bench_out(bench, "plot", kind, target, *where, "-o", tmp_path / f"{kind}.svg")
    assert (tmp_path / f"{kind}.svg").stat().st_size > 1000
    glyphs = [str(w.message) for w in caught if "missing from font" in str(w.message)]
    assert not glyphs, glyphs            # control characters are shown as escapes, not as missing glyphs


# ------------------------------------------------------------------------------------------ own campaign
def _one(out, method, query="q", seed=0):
    _write(out, method, "synthetic-indoor", seed, query=query, tolerances=(0.5, 5.0))


@pytest.mark.parametrize("name, shown", [("ours\u200b", "ours\\u200b"), ("abc\u202etxt.exe", "abc\\u202etxt.exe"),
                                         ("\x1b[2J\x1b[31mpwn", "\\x1b[2J\\x1b[31mpwn"), ("a\x00b", "a\\x00b")])
@pytest.mark.parametrize("fmt", ["plain", "markdown", "html"])
def test_invisible_and_terminal_characters_are_shown_as_escapes(tmp_path, bench, name, shown, fmt):
    """A zero-width space makes a name look like the built-in ``ours``, a bidirectional override reorders it,
    an ANSI sequence clears the reader's terminal, a NUL ends a C string: each is shown as its escape."""
    _one(tmp_path / "r", name)
    _one(tmp_path / "r", "ours", seed=1)
    out = _bench_out(bench, "leaderboard", tmp_path / "r", "--format", fmt)
    assert not any(c in out for c in "\u200b\u202e\x1b\x00"), repr(out)
    assert (shown if fmt != "markdown" else shown.replace("\\", "\\\\").replace("[", "\\[")) in out, (shown, out)


def test_a_name_starting_with_an_underscore_stays_in_the_legend(tmp_path, bench):
    from topobench.leaderboard.escape import mathtext

    assert not mathtext("_hidden").startswith("_")          # matplotlib leaves "_…" labels out of legends
    _one(tmp_path / "r", "_hidden")
    _one(tmp_path / "r", "plain", seed=1)
    import matplotlib.axes

    from topobench.harness.store.results import iter_results
    from topobench.leaderboard.plots import plot_recall

    shown = []
    real = matplotlib.axes.Axes.legend
    matplotlib.axes.Axes.legend = lambda ax, *a, **k: shown.extend(ax.get_legend_handles_labels()[1]) or real(
        ax, *a, **k)
    try:
        plot_recall(list(iter_results(tmp_path / "r")), tmp_path / "r.png")
    finally:
        matplotlib.axes.Axes.legend = real
    assert any("_hidden" in s for s in shown) and len(shown) == 2, shown


def test_a_huge_name_is_cut_in_figures_and_file_names(tmp_path, bench):
    _one(tmp_path / "r", "m", query="q" * 20_000)
    t0 = time.perf_counter()
    _bench_out(bench, "report", tmp_path / "r", "-o", tmp_path / "site" / "r.html")
    assert time.perf_counter() - t0 < 60               # drawing 20,000 glyphs per title took ~15 s per figure
    names = [p.name for p in (tmp_path / "site" / "r_files").iterdir()]
    assert names and all(len(n) < 120 for n in names), names
