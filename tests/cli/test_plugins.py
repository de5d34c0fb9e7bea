"""``bench plugins``: a table that fits 80 and 100 columns, one plugin's detail, --kind, --format json."""

import json
import sys

from tests.conftest import run_bench, run_on_pty
from topobench.harness.commands.plugins_view import MAX_WIDTH, render_table, short_status, table_width

STATUSES = {"ready", "needs weights", "needs package", "needs data"}


def _table_lines(text):
    return [ln for ln in text.splitlines() if ln.strip()]


def test_table_fits_an_80_column_pipe_and_a_wide_terminal():
    narrow = run_bench("plugins", env={"COLUMNS": "80"})
    assert narrow.returncode == 0, narrow.stderr
    lines = _table_lines(narrow.stdout)
    assert max(len(ln) for ln in lines) <= 80
    assert lines[0].split() == ["kind", "name", "status", "package", "description"]
    rows = [ln for ln in lines[2:] if not ln.startswith("broken plugin")]
    assert len(rows) > 40                                  # every registered plugin has its row
    for ln in rows:
        kind, name, rest = ln.split(None, 2)
        assert kind in {"descriptor", "ff3d", "method", "dataset"}
        assert any(rest.startswith(s) for s in STATUSES), ln  # a short status, no cache path
        assert "/.cache/" not in ln
    wide = run_bench("plugins", env={"COLUMNS": "250"})
    assert max(len(ln) for ln in _table_lines(wide.stdout)) <= MAX_WIDTH
    assert max(len(ln) for ln in _table_lines(wide.stdout)) > 80      # a wide terminal shows more description
    # a real wide terminal (its size from the pty, no COLUMNS)
    rc, screen = run_on_pty([sys.executable, "-m", "topobench.cli", "plugins"], cols=200)
    assert rc == 0
    assert 80 < max(len(ln) for ln in _table_lines(screen.replace("\r", ""))) <= MAX_WIDTH


def test_status_words_and_the_description_cut():
    assert short_status("needs weights: model.safetensors in /x/y/") == "needs weights"
    assert short_status("ready") == "ready" and short_status("needs data: --data-root DIR") == "needs data"
    assert table_width(300) == 100 and table_width(80) == 80
    rows = [{"kind": "descriptor", "name": "d", "package": "topobench", "version": "0", "status": "ready",
             "description": "x" * 500},
            {"kind": "method", "name": "toy", "package": "toyplug", "version": "0.3.1", "status": "ready",
             "description": "a third-party method"}]
    text = render_table(rows, 80)
    assert max(len(ln) for ln in text.splitlines()) == 80 and "x…" in text
    assert "(toyplug 0.3.1) a third-party method" in text    # a third-party plugin names its package


def test_kind_filter_and_json():
    proc = run_bench("plugins", "--kind", "method", "--format", "json")
    assert proc.returncode == 0, proc.stderr
    rows = json.loads(proc.stdout)
    assert {r["kind"] for r in rows} == {"method"}
    assert {"ours", "allom", "vpr-ff3d"} <= {r["name"] for r in rows}
    assert all(r["status"] == "ready" and r["detail"] == "ready" for r in rows)
    every = json.loads(run_bench("plugins", "--format", "json").stdout)
    assert {r["status"] for r in every} <= STATUSES
    table = run_bench("plugins", "--kind", "dataset").stdout
    assert all(ln.split()[0] == "dataset" for ln in _table_lines(table)[2:])


def test_one_plugins_detail(tmp_path):
    env = {"TOPOBENCH_WEIGHTS": str(tmp_path / "w")}
    proc = run_bench("plugins", "da3-large", env=env)
    assert proc.returncode == 0, proc.stderr
    out = proc.stdout
    assert out.startswith("ff3d da3-large  (topobench")
    for label in ("status", "factory", "weights", "found at", "published at", "licence", "looked for in", "config"):
        assert f"  {label}" in out, label
    assert str(tmp_path / "w" / "da3-large" / "model.safetensors") in out     # where it looks, in full
    info = json.loads(run_bench("plugins", "da3-large", "--format", "json", env=env).stdout)[0]
    assert info["weights"]["file"] == "model.safetensors" and info["weights"]["found_at"] is None
    assert "CC BY-NC" in info["weights"]["licence"]
    # a present file is found and reported
    (tmp_path / "w" / "da3-large").mkdir(parents=True)
    (tmp_path / "w" / "da3-large" / "model.safetensors").write_bytes(b"x")
    info = json.loads(run_bench("plugins", "da3-large", "--format", "json", env=env).stdout)[0]
    assert info["weights"]["found_at"] == str(tmp_path / "w" / "da3-large" / "model.safetensors")
    cold = json.loads(run_bench("plugins", "cold", "--format", "json", env={"TOPOBENCH_DATA_COLD": ""}).stdout)[0]
    assert cold["status"] == "needs data" and "TOPOBENCH_DATA_COLD" in cold["install"]
    bad = run_bench("plugins", "oors")
    assert bad.returncode == 2 and "did you mean 'ours'" in bad.stderr
