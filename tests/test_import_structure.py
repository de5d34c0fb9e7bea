"""Static import structure of ``topobench`` and ``scripts/`` (issues 19 and 27), read with :mod:`ast` — nothing is
imported.

What counts as an import: every ``import`` / ``from … import`` statement of a module, at module level, in class
bodies and **inside functions** (a deferred import still closes a circle of dependencies). ``from pkg import name``
counts as an import of ``pkg.name`` when that is a module, else of ``pkg``; relative imports are resolved. Imports
under ``if TYPE_CHECKING:`` never run: they count for circles (a reader still meets them; a small protocol in the
contracts serves better) and are left out of the direction rules.

Rules checked:

1. no import circle among ``topobench`` modules, nor among the scripts of one ``scripts/`` folder (which import
   their siblings by file name), TYPE_CHECKING imports included;
2. the contracts (``harness/specs.py``, ``harness/errors.py``) import nothing of topobench but each other;
3. the harness's rooms, in the order of :data:`ROOMS`, import only rooms before them (and the contracts);
   nothing imports a deprecated alias (:data:`ALIASES`);
4. ``topobench/leaderboard`` and ``topobench/localization`` import nothing from ``topobench.plugins`` or the CLI, and
   ``localization`` takes nothing of the harness but its contracts;
5. plugins (``topobench.plugins``, ``topobench.datasets``) import from the harness only its contracts (``hookimpl``
   comes from ``topobench`` itself), so never the CLI, the cache or the scheduler.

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
#: the contracts: what a plugin may import from the harness, themselves importing nothing else of topobench
CONTRACTS = ("topobench.harness.specs", "topobench.harness.errors")
#: the harness's rooms, each allowed to import the ones before it (``topobench/harness/__init__.py``)
ROOMS = ("host", "store", "running", "studies", "commands")
#: deprecated aliases at the harness's top level (old path → new), kept for one release
ALIASES = {"topobench.harness.sweeps": "topobench.harness.studies.sweeps",
           "topobench.harness.aliasing": "topobench.harness.studies.aliasing",
           "topobench.harness.weights_admin": "topobench.harness.commands.weights_admin",
           "topobench.harness.metrics": "topobench.metrics"}
#: at most this many lines in a harness module (issue 27)
MAX_LINES = 450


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


def imports_of(name: str, path: Path, known: dict[str, Path], *, type_checking: bool = False,
               prefix: str = "topobench") -> list[tuple[str, int]]:
    """``(imported module, line)`` of every import in ``path`` of a module named ``prefix`` or below it; those
    under ``if TYPE_CHECKING:`` only with ``type_checking``."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: list[tuple[str, int]] = []

    def visit(node: ast.AST) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and _is_type_checking(child.test) and not type_checking:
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
    return [(m, line) for m, line in found if m == prefix or m.startswith(prefix + ".")]


def import_graph(root: Path = ROOT, *, type_checking: bool = False) -> dict[str, dict[str, int]]:
    """importer → {imported module: first line}; imported names are reduced to known modules (a name of a
    package's ``__init__`` counts as the package)."""
    known = modules(root)
    graph: dict[str, dict[str, int]] = defaultdict(dict)
    for name, path in known.items():
        for target, line in imports_of(name, path, known, type_checking=type_checking):
            while target not in known and "." in target:   # ``import a.b.attr`` style leftovers
                target = target.rpartition(".")[0]
            if target != name:
                graph[name].setdefault(target, line)
    return graph


def script_graph(root: Path = ROOT) -> dict[str, dict[str, int]]:
    """The imports among the scripts of each folder under ``scripts/``: a script puts its own folder on
    ``sys.path`` and imports a sibling by its file name (``import ff3d_families as V``). Nodes are
    ``folder/stem``; every import counts, TYPE_CHECKING ones included."""
    graph: dict[str, dict[str, int]] = defaultdict(dict)
    for folder in sorted({p.parent for p in (root / "scripts").rglob("*.py")}):
        siblings = {p.stem: p for p in sorted(folder.glob("*.py"))}
        rel = folder.relative_to(root).as_posix()
        for stem, path in siblings.items():
            for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), filename=str(path))):
                names = ([a.name for a in node.names] if isinstance(node, ast.Import) else
                         [node.module or ""] if isinstance(node, ast.ImportFrom) and node.level == 0 else [])
                for n in names:
                    top = n.split(".")[0]
                    if top in siblings and top != stem:
                        graph[f"{rel}/{stem}"].setdefault(f"{rel}/{top}", node.lineno)
    return graph


def room_of(module: str) -> str | None:
    """``contracts``, a room of :data:`ROOMS`, or None for a module outside the harness (or its package)."""
    if _under(module, CONTRACTS):
        return "contracts"
    parts = module.split(".")
    if parts[:2] == ["topobench", "harness"] and len(parts) > 2 and parts[2] in ROOMS:
        return parts[2]
    return None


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
    """Direction rules 2 to 5: (importer, imported) → line."""
    out = {}
    order = ("contracts", *ROOMS)
    for src, targets in graph.items():
        for dst, line in targets.items():
            if _under(src, FROM_SHARED) and _under(dst, ("topobench.plugins",) + CLI):
                out[(src, dst)] = line
            if _under(src, ("topobench.localization",)) and _under(dst, ("topobench.harness",)) \
                    and not _under(dst, CONTRACTS):
                out[(src, dst)] = line
            if _under(src, PLUGINS) and _under(dst, ("topobench.harness",) + CLI) and not _under(dst, CONTRACTS):
                out[(src, dst)] = line
            if _under(src, CONTRACTS) and dst.startswith("topobench") and not _under(dst, CONTRACTS):
                out[(src, dst)] = line
            if dst in ALIASES:
                out[(src, dst)] = line
            rs, rd = room_of(src), room_of(dst)
            if rs is not None and rd is not None and order.index(rd) > order.index(rs):
                out[(src, dst)] = line
    return out


def test_no_import_circle():
    found = circles(import_graph(type_checking=True)) + circles(script_graph())
    assert not found, "import circles (imports inside functions and under TYPE_CHECKING count): " + "; ".join(
        " ↔ ".join(c) for c in found)


def test_the_contracts_import_nothing_of_topobench_even_for_annotations():
    graph = import_graph(type_checking=True)
    found = {(src, dst) for src in CONTRACTS for dst in graph.get(src, {}) if not _under(dst, CONTRACTS)}
    assert not found, f"the contracts import other topobench modules: {sorted(found)}"


def test_the_harness_top_level_holds_rooms_contracts_and_aliases_only():
    harness = ROOT / "topobench" / "harness"
    modules_there = {p.stem for p in harness.glob("*.py")} - {"__init__"}
    allowed = {m.rpartition(".")[2] for m in CONTRACTS} | {m.rpartition(".")[2] for m in ALIASES}
    assert modules_there <= allowed, f"modules at topobench/harness/ that belong in a room: {modules_there - allowed}"
    rooms = {p.name for p in harness.iterdir() if (p / "__init__.py").exists()}
    assert rooms == set(ROOMS), rooms
    for room in ROOMS:
        doc = ast.get_docstring(ast.parse((harness / room / "__init__.py").read_text(encoding="utf-8")))
        assert doc and "May import" in doc, f"harness/{room}/__init__.py: say what lives there, what it may import"
    long = {str(p.relative_to(ROOT)): n for p in harness.rglob("*.py")
            if (n := len(p.read_text(encoding="utf-8").splitlines())) > MAX_LINES}
    assert not long, f"harness modules over {MAX_LINES} lines: {long}"


def test_deprecated_aliases_warn_and_are_the_new_modules():
    import importlib
    import sys
    import warnings

    for old, new in ALIASES.items():
        sys.modules.pop(old, None)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            module = importlib.import_module(old)
        assert module is importlib.import_module(new)
        msgs = [str(w.message) for w in caught if issubclass(w.category, DeprecationWarning)]
        assert any(old in m and new in m for m in msgs), (old, msgs)
        assert all(w.filename == __file__ for w in caught if old in str(w.message)), \
            "the warning must point at the import that named the old path"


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
    # a TYPE_CHECKING import closes a circle for rule 1 only
    assert import_graph(tmp_path, type_checking=True)["topobench.plugins.p"] == {"topobench.leaderboard.t": 3}
    assert circles(import_graph(tmp_path, type_checking=True)) == [
        ["topobench.harness.a", "topobench.harness.b"], ["topobench.leaderboard.t", "topobench.plugins.p"]]


def test_the_checks_see_rooms_contracts_aliases_and_script_circles(tmp_path):
    pkg = tmp_path / "topobench"
    for sub in ("", "harness", "harness/store", "harness/running", "localization"):
        (pkg / sub).mkdir(exist_ok=True)
        (pkg / sub / "__init__.py").write_text("")
    (pkg / "harness" / "specs.py").write_text("def f():\n    from topobench.harness.store import cache\n")
    (pkg / "harness" / "errors.py").write_text("")
    (pkg / "harness" / "metrics.py").write_text("")
    (pkg / "harness" / "store" / "cache.py").write_text("from topobench.harness.running import runner\n"
                                                        "from topobench.harness import errors\n")
    (pkg / "harness" / "running" / "runner.py").write_text("from topobench.harness.store import cache\n"
                                                           "import topobench.harness.metrics\n")
    (pkg / "localization" / "images.py").write_text("from topobench.harness.store import cache\n"
                                                    "from topobench.harness import specs\n")
    assert violations(import_graph(tmp_path)) == {
        ("topobench.harness.specs", "topobench.harness.store.cache"): 2,        # the contracts are a leaf
        ("topobench.harness.store.cache", "topobench.harness.running.runner"): 1,   # store is before running
        ("topobench.harness.running.runner", "topobench.harness.metrics"): 2,   # a deprecated alias
        ("topobench.localization.images", "topobench.harness.store.cache"): 1}  # science takes no storage
    scripts = tmp_path / "scripts" / "tools"
    scripts.mkdir(parents=True)
    (scripts / "a.py").write_text("import sys\nimport b as B\n")
    (scripts / "b.py").write_text("def f():\n    from a import x\n")
    (scripts / "c.py").write_text("import a\n")
    assert circles(script_graph(tmp_path)) == [["scripts/tools/a", "scripts/tools/b"]]


def test_moved_names_are_re_exported_from_their_old_modules():
    from topobench.localization import retrieval, topomap
    from topobench.plugins.descriptors import catalog, official
    from topobench.plugins.methods import ours, vpr_ff3d

    assert ours.TopoMap is topomap.TopoMap
    assert vpr_ff3d.retrieve is retrieval.retrieve and vpr_ff3d.unit_rows is retrieval.unit_rows
    assert official.build_preset is catalog.build_preset
    assert {n: p["weights"] for n, p in official.PRESETS.items()} == {n: p.weights for n, p in catalog.PRESETS.items()}
