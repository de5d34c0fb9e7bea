"""``bench report`` in a real browser: headless Chromium renders the page at a desktop and a phone size
(screenshots not blank), and its DOM has every table and figure and refers to nothing outside the page's
own folder (nothing can be fetched from the network). Skips, saying why, where Chromium is not installed
(``.ci/run`` installs Debian's ``chromium`` when apt is reachable)."""

import re
import shutil
import subprocess
from html.parser import HTMLParser
from pathlib import Path
from urllib.parse import unquote, urlparse

import numpy as np
import pytest

from tests.conftest import run_bench
from tests.leaderboard.test_reports import _errors, _write

BROWSER = next((b for b in ("chromium", "chromium-browser", "google-chrome") if shutil.which(b)), None)
pytestmark = pytest.mark.skipif(BROWSER is None, reason="no headless Chromium here (Debian: apt-get install "
                                "chromium; .ci/run installs it when apt is reachable)")
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync", "--disable-extensions",
         "--disable-default-apps", "--no-pings", "--disable-domain-reliability",
         # nothing the page could name resolves, so a missed external reference fails to load instead of leaking
         "--host-resolver-rules=MAP * ~NOTFOUND"]
URL_ATTRS = ("src", "href", "srcset", "poster", "data", "action", "background", "formaction")


def chromium(tmp: Path, *args: str, timeout: int = 180) -> subprocess.CompletedProcess:
    """Headless Chromium with a fresh profile under ``tmp``."""
    profile = Path(tmp) / f"profile-{len(list(Path(tmp).glob('profile-*')))}"
    return subprocess.run([BROWSER, *FLAGS, f"--user-data-dir={profile}", *args], capture_output=True, text=True,
                          timeout=timeout)


class _Dom(HTMLParser):
    def __init__(self):
        super().__init__()
        self.tags: list[tuple[str, dict]] = []
        self.style = ""
        self._in_style = False

    def handle_starttag(self, tag, attrs):
        self.tags.append((tag, dict(attrs)))
        self._in_style = tag == "style"

    def handle_endtag(self, tag):
        self._in_style = False

    def handle_data(self, data):
        if self._in_style:
            self.style += data


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    """A report of 2 methods × 2 descriptors on 2 queries of one dataset, written by ``bench report``."""
    tmp = tmp_path_factory.mktemp("browser")
    out = tmp / "results"
    k = 0
    for method in ("ours", "vpr-ff3d"):
        for desc in ("d1", "d2"):
            for q in ("night", "sunny"):
                k += 1
                ep, et = _errors(k, scale=0.2 if method == "ours" else 0.4)
                _write(out, method, desc, "opencv-sfm", "synthetic-indoor", q, 0, ep, et)
    page = tmp / "site" / "report.html"
    proc = run_bench("report", out, "-o", page)
    assert proc.returncode == 0, proc.stderr
    return tmp, page


def _non_blank(png: Path, size: tuple[int, int]) -> None:
    import cv2

    img = cv2.imread(str(png))
    assert img is not None, f"{png} is not an image"
    assert img.shape[:2] == (size[1], size[0])
    background = np.median(img.reshape(-1, 3), axis=0)
    ink = np.abs(img.astype(int) - background).sum(axis=2) > 60
    assert ink.mean() > 0.02, f"{png}: {ink.mean():.2%} of the pixels differ from the background"
    rows = np.flatnonzero(ink.any(axis=1))
    assert rows.size and rows[-1] - rows[0] > size[1] / 3, "the content does not fill the first screen"
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 50       # text and figure colours, not a flat page


@pytest.mark.parametrize("size", [(1280, 800), (390, 844)], ids=["desktop", "phone"])
def test_screenshots_are_not_blank(report, size):
    tmp, page = report
    shot = tmp / f"shot-{size[0]}x{size[1]}.png"
    proc = chromium(tmp, "--hide-scrollbars", f"--window-size={size[0]},{size[1]}", f"--screenshot={shot}",
                    page.as_uri())
    assert shot.exists(), proc.stderr[-2000:]
    _non_blank(shot, size)


def test_dom_has_every_table_and_figure_and_nothing_external(report):
    tmp, page = report
    proc = chromium(tmp, "--dump-dom", page.as_uri())
    assert proc.returncode == 0 and "<body" in proc.stdout, proc.stderr[-2000:]
    dom = _Dom()
    dom.feed(proc.stdout)
    tags = [t for t, _ in dom.tags]
    # 1 leaderboard + one descriptor × FF3D matrix per method; recall + 2 queries' errors + 4 trajectories
    assert tags.count("table") == 1 + 2
    imgs = [a for t, a in dom.tags if t == "img"]
    assert len(imgs) == 1 + 2 + 4
    names = sorted(Path(a["src"]).name for a in imgs)
    assert names[0].startswith("errors_") and "recall.png" in names
    assert sum(n.startswith("trajectory_") for n in names) == 4
    text = proc.stdout
    for method in ("ours", "vpr-ff3d"):
        assert f"<td>{method}" in text.replace(" ", "")
    # self-contained: no script, no external stylesheet or frame, every reference a file in the page's folder
    for tag in ("script", "link", "iframe", "object", "embed", "base"):
        assert tag not in tags, f"<{tag}> in the report"
    for t, attrs in dom.tags:
        for key in URL_ATTRS:
            for ref in filter(None, re.split(r"[\s,]+", attrs.get(key) or "")):
                url = urlparse(ref)
                assert url.scheme in ("", "file") and not url.netloc, f"<{t} {key}={ref!r}> leaves the page"
                if ref.startswith("#") or re.fullmatch(r"\d+(\.\d+)?[wx]", ref):
                    continue
                target = (page.parent / unquote(url.path)).resolve()
                assert target.is_file() and page.parent in target.parents, f"{ref} is not a file beside the page"
        assert not re.search(r"https?:|//", " ".join(v or "" for k, v in attrs.items() if k == "style"))
    assert not re.search(r"url\(|@import|https?:", dom.style), "the stylesheet loads something"
