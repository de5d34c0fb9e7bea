"""``bench plugins``: the registered plugins as a table that fits the terminal (≤ 100 columns), one plugin's
full detail, or JSON for scripts.

The table has one row per plugin: kind, name, a short status (``ready``, ``needs weights``, ``needs package``,
``needs data``), the package that provides it and a one-line description cut to the width; a registration
refused because its name was taken by another package has a row of its own with status ``refused``; what is
missing and where it is looked for is
in ``bench plugins NAME`` (and in ``--format json``'s ``detail``).
"""

from __future__ import annotations

import difflib
import json
import shutil
import textwrap
from collections.abc import Iterable, Mapping
from typing import Any

from topobench.harness.errors import UserError
from topobench.harness.host.registry import Entry, Registry

__all__ = ["MAX_WIDTH", "short_status", "plugin_rows", "render_table", "render_detail", "render_broken", "to_json",
           "table_width", "detail", "find_entries"]

MAX_WIDTH = 100
MIN_WIDTH = 60
_OWN = "topobench"


def short_status(full: str) -> str:
    """``ready`` / ``needs weights`` / ``needs package`` / ``needs data`` / ``error``: the part before the colon
    of a status probe's text (``needs weights: model.safetensors in …``)."""
    head = full.split(":", 1)[0].strip()
    return head if head else "ready"


def table_width(columns: int | None = None) -> int:
    """The table's width: the terminal's (``COLUMNS`` first; 80 on a pipe), at most :data:`MAX_WIDTH`."""
    cols = columns if columns is not None else shutil.get_terminal_size((80, 24)).columns
    return max(MIN_WIDTH, min(MAX_WIDTH, cols))


def plugin_rows(registry: Registry, kind: str | None = None) -> list[dict[str, Any]]:
    """One dict per plugin (``kind`` filters): kind, name, package, version, status, detail, description; then
    one per refused registration (status ``refused``, ``detail`` naming the package that holds the name)."""
    rows = []
    for e in registry.entries(kind):
        full = e.status_text()
        desc = e.description + (f" (replaces {e.replaces}'s)" if e.replaces else "")
        rows.append({"kind": e.kind, "name": e.name, "package": e.package, "version": e.version,
                     "status": short_status(full), "detail": full, "description": desc})
    for k, name, new, held in getattr(registry, "refused", ()):
        if kind is None or k == kind:
            package, _, version = new.partition(" ")
            rows.append({"kind": k, "name": name, "package": package, "version": version, "status": "refused",
                         "detail": f"refused: the name is registered by {held}",
                         "description": f"refused: the name is registered by {held}; TOPOBENCH_ALLOW_OVERRIDE="
                                        f"{name} lets {package} replace it"})
    return rows


def _cut(text: str, width: int) -> str:
    text = " ".join(text.split())
    return text if len(text) <= width else text[:max(width - 1, 0)].rstrip() + "…"


def render_table(rows: Iterable[Mapping[str, Any]], width: int) -> str:
    """Fixed columns (kind, name, status, package) and the description cut to what is left of ``width``; a
    third-party plugin's description starts with its package and version."""
    rows = list(rows)
    heads = ("kind", "name", "status", "package")
    w = {h: max([len(h)] + [len(str(r[h])) for r in rows]) for h in heads}
    desc_w = max(width - sum(w.values()) - 2 * len(heads), 10)

    def line(cells: list[str]) -> str:
        return "  ".join(c.ljust(w[h]) for h, c in zip(heads, cells[:4], strict=True)) + "  " + cells[4]

    out = [line(["kind", "name", "status", "package", "description"]).rstrip(),
           line(["-" * w[h] for h in heads] + ["-" * desc_w])]
    for r in rows:
        desc = r["description"] if r["package"] == _OWN else f"({r['package']} {r['version']}) {r['description']}"
        out.append(line([r["kind"], r["name"], r["status"], r["package"], _cut(desc, desc_w)]).rstrip())
    return "\n".join(out)


def render_broken(label: str, msg: str, width: int) -> str:
    """A third-party plugin that failed to load: one line, cut to ``width`` (the full message is the warning's)."""
    return _cut(f"broken plugin {label}: {msg}", width)


def find_entries(registry: Registry, name: str, kind: str | None = None) -> list[Entry]:
    """Every plugin called ``name`` (of ``kind``), or a :class:`UserError` that suggests close names."""
    found = [e for e in registry.entries(kind) if e.name == name]
    if not found:
        names = sorted({e.name for e in registry.entries(kind)})
        close = difflib.get_close_matches(name, names, n=3, cutoff=0.5)
        hint = f"; did you mean {' or '.join(repr(c) for c in close)}?" if close else "; 'bench plugins' lists them"
        raise UserError(f"no plugin named {name!r}{' of kind ' + kind if kind else ''}{hint}")
    return found


def _factory(e: Entry) -> str:
    f = e.factory
    return f if isinstance(f, str) else f"{f.__module__}:{getattr(f, '__qualname__', repr(f))}"


def _weights_info(spec: Any, conf: Mapping[str, Any], section: str) -> dict[str, Any]:
    from topobench.plugins.weights import find_weights

    try:
        found = find_weights(spec, conf.get("weights"), section=section)
    except UserError as exc:
        found = f"not usable: {exc}"
    return {"file": spec.filename, "published_at": spec.source, "licence": spec.licence, "sha256": spec.sha256,
            "found_at": None if found is None else str(found),
            "looked_for_in": [str(p) for p in spec.locations(conf.get("weights"))]}


def detail(e: Entry, weights: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Everything known about one plugin: the row's fields, factory, configuration, install hint, weights."""
    full = e.status_text()
    try:
        conf = e.default_conf()
    except Exception as exc:  # noqa: BLE001 - the detail view reports a plugin that cannot load
        conf = {"<error>": f"{type(exc).__name__}: {exc}"}
    status = short_status(full)
    info: dict[str, Any] = {"kind": e.kind, "name": e.name, "package": e.package, "version": e.version,
                            "status": status, "detail": full, "description": e.description, "factory": _factory(e),
                            "config": conf, "install": None, "weights": None}
    if status == "needs package":
        info["install"] = full.split(":", 1)[1].strip()
    elif status == "needs data":
        info["install"] = f"point it at the dataset: {full.split(':', 1)[1].strip()} (see README 'Real datasets')"
    spec = (weights or {}).get(e.name)
    if spec is not None:
        info["weights"] = _weights_info(spec, conf, e.kind)
    return info


def render_detail(info: Mapping[str, Any], width: int = MAX_WIDTH) -> str:
    """``bench plugins NAME``: one field per line, long values wrapped (paths kept whole)."""
    def field(label: str, value: Any) -> list[str]:
        text = str(value)
        lines = textwrap.wrap(text, width - 17, break_long_words=False, break_on_hyphens=False) or [""]
        return [f"  {label:<14} {lines[0]}"] + [f"  {'':<14} {ln}" for ln in lines[1:]]

    out = [f"{info['kind']} {info['name']}  ({info['package']} {info['version']})"]
    out += field("status", info["detail"])
    out += field("description", info["description"])
    out += field("factory", info["factory"])
    if info["install"]:
        out += field("install", info["install"])
    w = info["weights"]
    if w:
        out += field("weights", w["file"] + (f"  (sha256 {w['sha256'][:16]}…)" if w["sha256"] else ""))
        out += field("found at", w["found_at"] or "not found")
        out += field("published at", w["published_at"])
        out += field("licence", w["licence"])
        out += field("looked for in", w["looked_for_in"][0])
        for p in w["looked_for_in"][1:]:
            out += field("", p)
    conf = info["config"]
    if conf:
        out += field("config", ", ".join(f"{k}={v!r}" for k, v in conf.items()))
        out += field("", f"(override with --set {info['kind']}.KEY=VALUE)")
    return "\n".join(out)


def to_json(items: list[dict[str, Any]]) -> str:
    return json.dumps(items, indent=1, default=str)
