"""Static import structure of ``topobench`` and ``scripts/`` (issues 19 and 27), read with :mod:`ast` — nothing is
imported.

What counts as an import: every ``import`` / ``from … import`` statement of a module, at module level, in class
bodies and **inside functions** (a deferred import still closes a circle of dependencies). ``from pkg import name``
counts as an import of ``pkg.name`` when that is a module, else of ``pkg``; ``from topobench import run_grid`` (a
lazy name of the package, ``topobench._LAZY``) counts as an import of the module that defines it; relative imports
are resolved. Imports under ``if TYPE_CHECKING:`` never run: they count for circles (a reader still meets them; a
small protocol in the contracts serves better) and are left out of the direction rules.

Rules checked:

1. no import circle among ``topobench`` modules, nor among the scripts of one ``scripts/`` folder (which import
   their siblings by file name), TYPE_CHECKING imports included;
2. every part of the package imports only the parts :data:`ALLOWED` names for it (the contracts nothing, the
   harness's rooms only the rooms before them, localization no storage, plugins only the contracts of the
   harness, …); each harness room's docstring states exactly its list, and nothing imports a deprecated alias;
3. the contracts are a leaf at run time too: importing them loads nothing of topobench but them, the package
   itself and ``topobench.harness`` (a module's parent packages run before it).

Known violations that other work still has to remove are listed in :data:`KNOWN`, each with its issue: the
test fails on any violation not listed there, and on a listed one that has disappeared (so the list shrinks).
"""

from __future__ import annotations

import ast
import re
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: (importer, imported) pairs tolerated for now, each with the issue that removes it
KNOWN: dict[tuple[str, str], str] = {}

#: the contracts: what a plugin may import from the harness
CONTRACTS = ("topobench.harness.specs", "topobench.harness.errors")
#: the harness's rooms, in order: each may import only rooms before it (``topobench/harness/__init__.py``)
ROOMS = ("host", "store", "running", "studies", "commands")
#: deprecated aliases at the harness's top level (old path → new), kept for one release
ALIASES = {"topobench.harness.sweeps": "topobench.harness.studies.sweeps",
           "topobench.harness.aliasing": "topobench.harness.studies.aliasing",
           "topobench.harness.weights_admin": "topobench.harness.commands.weights_admin",
           "topobench.harness.metrics": "topobench.metrics"}
#: at most this many lines in a harness module (issue 27)
MAX_LINES = 450

#: part → what it may import besides itself, as names relative to ``topobench`` (a name allows its submodules;
#: ``contracts`` stands for :data:`CONTRACTS`, ``topobench`` for the package's own ``__init__``). A part is a
#: harness room (``harness.<room>``), the contracts, or a top-level module or package of ``topobench``.
ALLOWED: dict[str, tuple[str, ...]] = {
    "contracts": (),
    "_version": (),
    "_deprecation": (),
    "hashing": (),
    "geometry": (),
    "topobench": ("_version",),
    "metrics": ("geometry",),
    "localization": ("contracts", "geometry", "hashing"),
    "datasets": ("contracts", "geometry", "hashing"),
    "plugins": ("topobench", "contracts", "geometry", "hashing", "localization", "datasets"),
    "testing": ("contracts", "geometry", "localization", "datasets"),
    "harness.host": ("_version", "contracts", "plugins"),
    "harness.store": ("contracts", "harness.host", "hashing", "localization.images"),
    "harness.running": ("_version", "contracts", "harness.host", "harness.store", "metrics", "geometry",
                        "localization", "leaderboard"),
    "harness.studies": ("contracts", "harness.host", "harness.store", "harness.running", "leaderboard",
                        "localization", "testing"),
    "harness.commands": ("contracts", "harness.host", "harness.store", "harness.running", "harness.studies",
                         "leaderboard", "localization", "notebook", "plugins.weights"),
    "leaderboard": ("contracts", "harness.host", "harness.store", "metrics", "geometry", "localization"),
    "notebook": ("contracts", "harness.store", "leaderboard"),
    "cli": ("_version", "contracts", "harness", "plugins.weights", "testing"),
}
#: the deprecated aliases may import only the module that replaces them
ALIAS_ALLOWED = ("_deprecation",)


def _under(name: str, prefixes: tuple[str, ...]) -> bool:
    return any(name == p or name.startswith(p + ".") for p in prefixes)


def modules(root: Path = ROOT) -> dict[str, Path]:
    """Dotted module name → file, for every ``.py`` file of the package under ``root``."""
    out = {}
    for path in sorted((root / "topobench").rglob("*.py")):
        parts = path.relative_to(root).with_suffix("").parts
        out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return out


def lazy_names(root: Path = ROOT) -> dict[str, str]:
    """``topobench._LAZY`` read from the package's ``__init__``: lazily imported public name → its module."""
    init = root / "topobench" / "__init__.py"
    if not init.exists():
        return {}
    for node in ast.walk(ast.parse(init.read_text(encoding="utf-8"))):
        targets = node.targets if isinstance(node, ast.Assign) else [node.target] if isinstance(node, ast.AnnAssign) \
            else []
        if any(isinstance(t, ast.Name) and t.id == "_LAZY" for t in targets) and node.value is not None:
            return ast.literal_eval(node.value)
    return {}


def _is_type_checking(test: ast.expr) -> bool:
    """``if TYPE_CHECKING:`` or ``if typing.TYPE_CHECKING:`` exactly (``if not TYPE_CHECKING:`` runs)."""
    return isinstance(test, ast.Name) and test.id == "TYPE_CHECKING" or \
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"


def imports_of(name: str, path: Path, known: dict[str, Path], *, type_checking: bool = False,
               lazy: dict[str, str] | None = None) -> list[tuple[str, int]]:
    """``(imported topobench module, line)`` of every import in ``path``; those under ``if TYPE_CHECKING:`` only
    with ``type_checking``. ``lazy``: the package's lazily imported names (:func:`lazy_names`)."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    lazy = lazy or {}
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
                found.append((full if full in known else lazy.get(a.name, base) if base == "topobench" else base,
                              node.lineno))
        else:
            visit(node)

    visit(ast.parse(path.read_text(encoding="utf-8"), filename=str(path)))
    return [(m, line) for m, line in found if m == "topobench" or m.startswith("topobench.")]


def import_graph(root: Path = ROOT, *, type_checking: bool = False) -> dict[str, dict[str, int]]:
    """importer → {imported module: first line}; imported names are reduced to known modules (a name of a
    package's ``__init__`` counts as the package)."""
    known = modules(root)
    lazy = lazy_names(root)
    graph: dict[str, dict[str, int]] = defaultdict(dict)
    for name, path in known.items():
        for target, line in imports_of(name, path, known, type_checking=type_checking, lazy=lazy):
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


def part_of(module: str) -> str:
    """The part of :data:`ALLOWED` that ``module`` belongs to (``contracts``, ``harness.<room>``, an alias's own
    name, or the first component below ``topobench``)."""
    if _under(module, CONTRACTS):
        return "contracts"
    parts = module.split(".")
    if module in ALIASES:
        return module
    if parts[:2] == ["topobench", "harness"]:
        return "harness" if len(parts) == 2 else f"harness.{parts[2]}"
    return "topobench" if len(parts) == 1 else parts[1]


def allowed(src: str, dst: str) -> bool:
    """Whether module ``src`` may import module ``dst`` under :data:`ALLOWED`."""
    ps, pd = part_of(src), part_of(dst)
    if dst in ALIASES:
        return False
    if ps == pd:
        return True
    names = ALIAS_ALLOWED if src in ALIASES else ALLOWED.get(ps, ())
    return any(pd == "contracts" if n == "contracts" else dst == "topobench" if n == "topobench"
               else _under(dst, (f"topobench.{n}",)) for n in names)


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
    """Rule 2: (importer, imported) → line for every import :func:`allowed` refuses."""
    return {(src, dst): line for src, targets in graph.items() for dst, line in targets.items()
            if not allowed(src, dst)}


def runtime_closure(start: str, graph: dict[str, dict[str, int]], known: dict[str, Path]) -> set[str]:
    """Every topobench module that importing ``start`` runs: its imports and their parent packages, transitively."""
    seen: set[str] = set()
    todo = [start]
    while todo:
        m = todo.pop()
        if m in seen:
            continue
        seen.add(m)
        parts = m.split(".")
        todo.extend(".".join(parts[:i]) for i in range(1, len(parts)) if ".".join(parts[:i]) in known)
        todo.extend(graph.get(m, {}))
    return seen


def may_import_line(doc: str) -> set[str]:
    """The backticked names of a room docstring's ``May import:`` sentence (``harness.`` dropped; ``specs`` and
    ``errors`` stand for the contracts)."""
    m = re.search(r"May import:(.*?)(?:\.\s*$|\.\s*\n\n|\Z)", doc, re.S)
    out = set()
    for n in re.findall(r"``([^`]+)``", m.group(1)) if m else []:
        n = n.removeprefix("topobench.").removeprefix("harness.")
        out.add("contracts" if n in ("specs", "errors") else f"harness.{n}" if n in ROOMS else n)
    return out


def test_no_import_circle():
    found = circles(import_graph(type_checking=True)) + circles(script_graph())
    assert not found, "import circles (imports inside functions and under TYPE_CHECKING count): " + "; ".join(
        " ↔ ".join(c) for c in found)


def test_dependencies_point_one_way():
    found = violations(import_graph())
    new = {k: v for k, v in found.items() if k not in KNOWN}
    assert not new, "imports that ALLOWED does not allow: " + ", ".join(
        f"{src} → {dst} (line {line})" for (src, dst), line in sorted(new.items()))
    gone = sorted(set(KNOWN) - set(found))
    assert not gone, f"known violations that no longer exist (remove them from KNOWN): {gone}"


def test_every_module_belongs_to_a_part_with_rules():
    parts = {part_of(m) for m in modules()} - set(ALIASES) - {"harness"}
    assert parts <= set(ALLOWED), f"parts without import rules in ALLOWED: {sorted(parts - set(ALLOWED))}"


def test_rooms_import_only_rooms_before_them():
    for i, room in enumerate(ROOMS):
        later = {f"harness.{r}" for r in ROOMS[i + 1:]}
        assert not later & set(ALLOWED[f"harness.{room}"]), (room, later & set(ALLOWED[f"harness.{room}"]))


def test_the_contracts_are_a_leaf_even_for_annotations_and_at_run_time():
    graph = import_graph(type_checking=True)
    found = {(src, dst) for src in CONTRACTS for dst in graph.get(src, {}) if not _under(dst, CONTRACTS)}
    assert not found, f"the contracts import other topobench modules: {sorted(found)}"
    known = modules()
    for c in CONTRACTS:
        extra = runtime_closure(c, graph, known) - set(CONTRACTS) - {"topobench", "topobench._version",
                                                                      "topobench.harness"}
        assert not extra, f"importing {c} runs {sorted(extra)}"


def test_the_harness_top_level_holds_rooms_contracts_and_aliases_only():
    harness = ROOT / "topobench" / "harness"
    modules_there = {p.stem for p in harness.glob("*.py")} - {"__init__"}
    names = {m.rpartition(".")[2] for m in CONTRACTS} | {m.rpartition(".")[2] for m in ALIASES}
    assert modules_there <= names, f"modules at topobench/harness/ that belong in a room: {modules_there - names}"
    rooms = {p.name for p in harness.iterdir() if (p / "__init__.py").exists()}
    assert rooms == set(ROOMS), rooms
    for room in ROOMS:
        doc = ast.get_docstring(ast.parse((harness / room / "__init__.py").read_text(encoding="utf-8"))) or ""
        assert may_import_line(doc) == set(ALLOWED[f"harness.{room}"]), (
            f"harness/{room}/__init__.py: its 'May import:' line must name exactly {sorted(ALLOWED['harness.' + room])}"
            f", it names {sorted(may_import_line(doc))}")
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
        sys.modules.pop(old, None)
        parent, _, leaf = old.rpartition(".")
        if getattr(sys.modules[parent], leaf, None) is module:
            delattr(sys.modules[parent], leaf)                          # as in a fresh process
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            got = getattr(__import__(parent, fromlist=[leaf]), leaf)   # ``from topobench.harness import sweeps``
        assert got is module and any(old in str(w.message) for w in caught), old


def test_the_checks_see_circles_and_wrong_way_imports(tmp_path):
    """The checker itself, on a throw-away package: a circle through a deferred import, a TYPE_CHECKING import
    that does not count, a relative import, and a leaderboard module importing a plugin."""
    pkg = tmp_path / "topobench"
    for sub in ("", "leaderboard", "plugins", "harness", "harness/host"):
        (pkg / sub).mkdir(exist_ok=True)
        (pkg / sub / "__init__.py").write_text("")
    (pkg / "harness" / "host" / "a.py").write_text("from topobench.harness.host import b\n")
    (pkg / "harness" / "host" / "b.py").write_text("def f():\n    from . import a\n")
    (pkg / "plugins" / "p.py").write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n"
                                          "    from topobench.leaderboard import t\n")
    (pkg / "leaderboard" / "t.py").write_text("import topobench.plugins.p\n")
    (pkg / "plugins" / "q.py").write_text("from topobench.harness.host import a\n")
    graph = import_graph(tmp_path)
    assert circles(graph) == [["topobench.harness.host.a", "topobench.harness.host.b"]]
    assert violations(graph) == {("topobench.leaderboard.t", "topobench.plugins.p"): 1,
                                 ("topobench.plugins.q", "topobench.harness.host.a"): 1}
    assert "topobench.leaderboard.t" not in graph["topobench.plugins.p"]
    # a TYPE_CHECKING import closes a circle for rule 1 only
    assert import_graph(tmp_path, type_checking=True)["topobench.plugins.p"] == {"topobench.leaderboard.t": 3}
    assert circles(import_graph(tmp_path, type_checking=True)) == [
        ["topobench.harness.host.a", "topobench.harness.host.b"], ["topobench.leaderboard.t", "topobench.plugins.p"]]


def test_the_checks_see_rooms_contracts_aliases_lazy_names_and_script_circles(tmp_path):
    pkg = tmp_path / "topobench"
    for sub in ("", "harness", "harness/store", "harness/running", "localization", "plugins"):
        (pkg / sub).mkdir(exist_ok=True)
        (pkg / sub / "__init__.py").write_text("")
    (pkg / "__init__.py").write_text('_LAZY = {"run_grid": "topobench.harness.running.api"}\n'
                                     "from topobench.harness.store import cache\n")
    (pkg / "harness" / "specs.py").write_text("def f():\n    from topobench.harness.store import cache\n")
    (pkg / "harness" / "errors.py").write_text("")
    (pkg / "harness" / "metrics.py").write_text("")
    (pkg / "harness" / "store" / "cache.py").write_text("from topobench.harness.running import runner\n"
                                                        "from topobench.harness import errors\n")
    (pkg / "harness" / "running" / "runner.py").write_text("from topobench.harness.store import cache\n"
                                                           "import topobench.harness.metrics\n")
    (pkg / "harness" / "running" / "api.py").write_text("")
    (pkg / "localization" / "images.py").write_text("from topobench.harness.store import cache\n"
                                                    "from topobench.harness import specs\n"
                                                    "from typing import TYPE_CHECKING\n"
                                                    "if not TYPE_CHECKING:\n"
                                                    "    from topobench.harness.running import runner\n")
    (pkg / "plugins" / "p.py").write_text("from topobench import run_grid\n")
    graph = import_graph(tmp_path)
    assert violations(graph) == {
        ("topobench", "topobench.harness.store.cache"): 2,                       # the package root: _version only
        ("topobench.harness.specs", "topobench.harness.store.cache"): 2,        # the contracts are a leaf
        ("topobench.harness.store.cache", "topobench.harness.running.runner"): 1,   # store is before running
        ("topobench.harness.running.runner", "topobench.harness.metrics"): 2,   # a deprecated alias
        ("topobench.localization.images", "topobench.harness.store.cache"): 1,  # science takes no storage
        ("topobench.localization.images", "topobench.harness.running.runner"): 5,   # `if not TYPE_CHECKING` runs
        ("topobench.plugins.p", "topobench.harness.running.api"): 1}            # a lazy name is its module
    assert "topobench.harness.store.cache" in runtime_closure("topobench.harness.errors", graph, modules(tmp_path))
    scripts = tmp_path / "scripts" / "tools"
    scripts.mkdir(parents=True)
    (scripts / "a.py").write_text("import sys\nimport b as B\n")
    (scripts / "b.py").write_text("def f():\n    from a import x\n")
    (scripts / "c.py").write_text("import a\n")
    assert circles(script_graph(tmp_path)) == [["scripts/tools/a", "scripts/tools/b"]]
    doc = "Things.\n\nMay import: ``harness.specs``/``errors``, ``host`` and ``localization.images``.\n"
    assert may_import_line(doc) == {"contracts", "harness.host", "localization.images"}


def test_moved_names_are_re_exported_from_their_old_modules():
    from topobench.localization import retrieval, topomap
    from topobench.plugins.descriptors import catalog, official
    from topobench.plugins.methods import ours, vpr_ff3d

    assert ours.TopoMap is topomap.TopoMap
    assert vpr_ff3d.retrieve is retrieval.retrieve and vpr_ff3d.unit_rows is retrieval.unit_rows
    assert official.build_preset is catalog.build_preset
    assert {n: p["weights"] for n, p in official.PRESETS.items()} == {n: p.weights for n, p in catalog.PRESETS.items()}
