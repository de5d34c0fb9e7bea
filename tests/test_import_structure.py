"""Static import structure of ``topobench`` (issue 19), read with :mod:`ast` — nothing is imported.

What counts as an import: every ``import`` / ``from … import`` statement of a module, at module level, in class
bodies **and inside functions** (a deferred import still closes a circle of dependencies). Imports under
``if TYPE_CHECKING:`` are excluded (annotations only: they never run). ``from pkg import name`` counts as an
import of ``pkg.name`` when that is a module, else of ``pkg``; relative imports are resolved.

Rules checked:

1. no import circle among ``topobench`` modules;
2. ``topobench/leaderboard`` and ``topobench/localization`` (stored results and shared science) import nothing
   from ``topobench.plugins`` or the CLI (``topobench.cli``, ``topobench.cli``);
3. plugins (``topobench.plugins``, ``topobench.datasets``) import from ``topobench.harness`` only its specs,
   errors and hook specification (``hookimpl``), so never the CLI, the cache or the scheduler; the built-in
   plugin's ``Registry`` annotation is a TYPE_CHECKING import.

Known violations that other work still has to remove are listed in :data:`KNOWN`, each with its issue: the
test fails on any violation not listed there, and on a listed one that has disappeared (so the list shrinks).
"""

from __future__ import annotations

import ast
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: (importer, imported) pairs tolerated for now, each with the issue that removes it
KNOWN: dict[tuple[str, str], str] = {}

FROM_SHARED = ("topobench.leaderboard", "topobench.localization")
PLUGINS = ("topobench.plugins", "topobench.datasets")
CLI = ("topobench.cli",)
#: what a plugin may import from the harness
PLUGIN_API = ("topobench.harness.specs", "topobench.harness.errors", "topobench.harness.hookspecs")


def _under(name: str, prefixes: tuple[str, ...]) -> bool:
    return any(name == p or name.startswith(p + ".") for p in prefixes)


def modules(root: Path = ROOT) -> dict[str, Path]:
    """Dotted module name → file, for every ``.py`` file of the package under ``root``."""
    out = {}
    for path in sorted((root / "topobench").rglob("*.py")):
        parts = path.relative_to(root).with_suffix("").parts
        out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return out


def _is_type_checking(test: ast.expr) -> bool:
    return any(isinstance(n, ast.Name) and n.id == "TYPE_CHECKING" or isinstance(n, ast.Attribute) and
               n.attr == "TYPE_CHECKING" for n in ast.walk(test))


def imports_of(name: str, path: Path, known: dict[str, Path]) -> list[tuple[str, int]]:
    """``(imported topobench module, line)`` of every import in ``path`` outside ``if TYPE_CHECKING:``."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: list[tuple[str, int]] = []

    def visit(node: ast.AST) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and _is_type_checking(child.test):
                for stmt in child.orelse:
                    visit_one(stmt)
                continue
            visit_one(child)

    def visit_one(node: ast.AST) -> None:
        if isinstance(node, ast.Import):
            found.extend((a.name, node.lineno) for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")
                base = ".".join(parts[:len(parts) - node.level + 1] + ([node.module] if node.module else []))
            for a in node.names:
                full = f"{base}.{a.name}"
                found.append((full if full in known else base, node.lineno))
        else:
            visit(node)

    visit(ast.parse(path.read_text(encoding="utf-8"), filename=str(path)))
    return [(m, line) for m, line in found if m == "topobench" or m.startswith("topobench.")]


def import_graph(root: Path = ROOT) -> dict[str, dict[str, int]]:
    """importer → {imported module: first line}; imported names are reduced to known modules (a name of a
    package's ``__init__`` counts as the package)."""
    known = modules(root)
    graph: dict[str, dict[str, int]] = defaultdict(dict)
    for name, path in known.items():
        for target, line in imports_of(name, path, known):
            while target not in known and "." in target:   # ``import a.b.attr`` style leftovers
                target = target.rpartition(".")[0]
            if target != name:
                graph[name].setdefault(target, line)
    return graph


def circles(graph: dict[str, dict[str, int]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []
    for start in sorted(graph):
        if start in index:
            continue
        work = [(start, iter(sorted(graph.get(start, {}))))]
        index[start] = low[start] = len(index)
        stack.append(start)
        on_stack.add(start)
        while work:
            v, it = work[-1]
            w = next(it, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = len(index)
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(graph.get(w, {})))))
                elif w in on_stack:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    w = stack.pop()
                    on_stack.discard(w)
                    comp.append(w)
                    if w == v:
                        break
                if len(comp) > 1:
                    out.append(sorted(comp))
    return out


def violations(graph: dict[str, dict[str, int]]) -> dict[tuple[str, str], int]:
    """Direction rules 2 and 3: (importer, imported) → line."""
    out = {}
    for src, targets in graph.items():
        for dst, line in targets.items():
            if _under(src, FROM_SHARED) and _under(dst, ("topobench.plugins",) + CLI):
                out[(src, dst)] = line
            if _under(src, PLUGINS) and _under(dst, ("topobench.harness",) + CLI) and not _under(dst, PLUGIN_API):
                out[(src, dst)] = line
    return out


def test_no_import_circle():
    found = circles(import_graph())
    assert not found, "import circles (imports inside functions count; TYPE_CHECKING ones do not): " + "; ".join(
        " ↔ ".join(c) for c in found)


def test_dependencies_point_one_way():
    found = violations(import_graph())
    new = {k: v for k, v in found.items() if k not in KNOWN}
    assert not new, "imports against the direction rule: " + ", ".join(
        f"{src} → {dst} (line {line})" for (src, dst), line in sorted(new.items()))
    gone = sorted(set(KNOWN) - set(found))
    assert not gone, f"known violations that no longer exist (remove them from KNOWN): {gone}"


def test_the_checks_see_circles_and_wrong_way_imports(tmp_path):
    """The checker itself, on a throw-away package: a circle through a deferred import, a TYPE_CHECKING import
    that does not count, a relative import, and a leaderboard module importing a plugin."""
    pkg = tmp_path / "topobench"
    for sub in ("", "leaderboard", "plugins", "harness"):
        (pkg / sub).mkdir(exist_ok=True)
        (pkg / sub / "__init__.py").write_text("")
    (pkg / "harness" / "a.py").write_text("from topobench.harness import b\n")
    (pkg / "harness" / "b.py").write_text("def f():\n    from . import a\n")
    (pkg / "plugins" / "p.py").write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n"
                                          "    from topobench.leaderboard import t\n")
    (pkg / "leaderboard" / "t.py").write_text("import topobench.plugins.p\n")
    (pkg / "plugins" / "q.py").write_text("from topobench.harness import a\n")
    graph = import_graph(tmp_path)
    assert circles(graph) == [["topobench.harness.a", "topobench.harness.b"]]
    assert violations(graph) == {("topobench.leaderboard.t", "topobench.plugins.p"): 1,
                                 ("topobench.plugins.q", "topobench.harness.a"): 1}
    assert "topobench.leaderboard.t" not in graph["topobench.plugins.p"]


def test_moved_names_are_re_exported_from_their_old_modules():
    from topobench.localization import retrieval, topomap
    from topobench.plugins.descriptors import catalog, official
    from topobench.plugins.methods import ours, vpr_ff3d

    assert ours.TopoMap is topomap.TopoMap
    assert vpr_ff3d.retrieve is retrieval.retrieve and vpr_ff3d.unit_rows is retrieval.unit_rows
    assert official.build_preset is catalog.build_preset
    assert {n: p["weights"] for n, p in official.PRESETS.items()} == {n: p.weights for n, p in catalog.PRESETS.items()}
