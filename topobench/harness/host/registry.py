"""The plugin registry (lazy placeholders and "did you mean", after lm-evaluation-harness) and its host.

Every plugin — the built-ins included — registers through the ``topobench_register`` hook. Third-party
packages are discovered through the entry-point group ``topobench``. A broken third-party plugin is
reported by ``bench plugins`` and skipped with a warning; ``TOPOBENCH_STRICT_PLUGINS=1`` makes it fatal.

A name is never taken over silently: a second package registering a name that is already registered (a
third-party ``effnet-gem``) is refused with a warning naming both packages, and ``bench plugins`` lists it as
refused, unless the user lets it replace the first with ``TOPOBENCH_ALLOW_OVERRIDE=name1,name2`` (or
``kind:name``). Registration is transactional per plugin: a hook that raises halfway registers nothing.
"""

from __future__ import annotations

import difflib
import importlib
import importlib.metadata as md
import os
import warnings
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import pluggy

from topobench.harness.errors import PluginNotFound, UserError
from topobench.harness.host import hookspecs

if TYPE_CHECKING:   # annotations only: the registry stores the specs a plugin hands it
    from topobench.plugins.weights import WeightSpec

__all__ = ["KINDS", "Entry", "Registry", "get_registry", "PluginLoadWarning", "ENTRY_POINT_GROUP", "OVERRIDE_ENV"]

KINDS = ("descriptor", "ff3d", "method", "dataset")
ENTRY_POINT_GROUP = "topobench"
#: names (or ``kind:name``) whose registration by a second package may replace the first, comma-separated
OVERRIDE_ENV = "TOPOBENCH_ALLOW_OVERRIDE"


class PluginLoadWarning(UserWarning):
    """A third-party plugin failed to load and was skipped."""


@dataclass
class Entry:
    """One registered name: a (lazy) factory plus its preset configuration ("presets are data") and the weight
    files it needs (:class:`~topobench.plugins.weights.WeightSpec`, which ``bench weights`` lists, verifies and
    fetches). How ``bench weights verify`` checks that a file loads is the factory's optional
    ``verify_weights(path, spec, conf) -> str | None`` (see ``topobench.harness.commands.weights_admin``)."""

    kind: str
    name: str
    factory: Callable[..., Any] | str
    conf: dict[str, Any] = field(default_factory=dict)
    package: str = "?"
    version: str = "?"
    status: Callable[[dict[str, Any]], str] | None = None
    description: str = ""
    weights: tuple[WeightSpec, ...] = ()
    #: ``"package version"`` of the entry this one replaced (allowed by :data:`OVERRIDE_ENV`), else ""
    replaces: str = ""

    def load(self) -> Callable[..., Any]:
        """Resolve a ``"module:attr"`` placeholder to the factory (imports happen here, not at registration)."""
        if isinstance(self.factory, str):
            module, _, attr = self.factory.partition(":")
            obj: Any = importlib.import_module(module)
            for part in attr.split(".") if attr else []:
                obj = getattr(obj, part)
            self.factory = obj
        return self.factory

    def default_conf(self) -> dict[str, Any]:
        """The factory's ``default_conf`` (hloc-style) updated with this preset's values."""
        factory = self.load()
        base = dict(getattr(factory, "default_conf", {}) or {})
        base.update(self.conf)
        return base

    def create(self, **overrides: Any) -> Any:
        """Instantiate with the preset's configuration and the user's overrides. A third-party plugin's object
        carries :meth:`code_identity` (``_topobench_plugin``), which the caches key on beside its fingerprint."""
        conf = self.default_conf()
        conf.update(overrides)
        obj = self.load()(**conf)
        if self.package != _OWN:
            try:
                obj._topobench_plugin = self.code_identity()
            except (AttributeError, TypeError):   # __slots__ or a frozen object: keyed by its fingerprint alone
                pass
        return obj

    def code_identity(self) -> dict[str, Any]:
        """Which code this entry runs: its distribution's name and version; for a third-party plugin from an
        editable or unversioned install also the sha256 of its top-level package's source (an edit is another
        identity). The built-ins: topobench's name and version (their caches stay keyed by their fingerprints)."""
        ident: dict[str, Any] = {"package": self.package, "version": self.version}
        if self.package != _OWN and (self.version in _UNVERSIONED or _editable(self.package)):
            ident["source_sha256"] = _source_sha256(self.factory if not isinstance(self.factory, str)
                                                    else self.load())
        return ident

    def status_text(self) -> str:
        """"ready", or what is missing (for example "needs weights: <file>"). An entry without its own probe
        that registered weight files is "ready" when its first file is found (``weights`` in its config, or
        where :class:`~topobench.plugins.weights.WeightSpec` looks)."""
        if self.status is None and not self.weights:
            return "ready"
        try:
            if self.status is None:
                from topobench.plugins.weights import weights_status

                return weights_status(self.weights[0])(self.default_conf())
            return self.status(self.default_conf())
        except Exception as exc:  # a status probe must never break `bench plugins`
            return f"error: {exc}"


class Registry:
    """Names → :class:`Entry` for each plugin kind."""

    def __init__(self) -> None:
        self._entries: dict[str, dict[str, Entry]] = {k: {} for k in KINDS}
        self.broken: list[tuple[str, str]] = []
        #: refused registrations: (kind, name, "package version" refused, "package version" holding the name)
        self.refused: list[tuple[str, str, str, str]] = []
        self._package = ("topobench", _own_version())
        #: the plugin manager and its plugins as ``(name, module, (package, version))``, in registration order
        self._pm: pluggy.PluginManager | None = None
        self._plugins: list[tuple[str, Any, tuple[str, str]]] = []

    # --------------------------------------------------------------------- registration (the hook's API)
    def _add(self, kind: str, name: str, factory: Callable[..., Any] | str, conf: dict[str, Any] | None,
             status: Callable[[dict[str, Any]], str] | None, description: str,
             weights: Iterable[WeightSpec] = ()) -> None:
        if not name or not isinstance(name, str):
            raise ValueError(f"a {kind} needs a non-empty string name")
        specs = tuple(weights or ())
        for spec in specs:   # duck-typed: the registry does not import the plugins' weights module
            if not isinstance(getattr(spec, "filename", None), str) or not callable(getattr(spec, "locations", None)):
                raise ValueError(f"{kind} {name}: weights must be WeightSpec objects "
                                 f"(topobench.plugins.weights), not {type(spec).__name__}")
        old = self._entries[kind].get(name)
        replaces = ""
        if old is not None and old.package != self._package[0]:
            held, new = f"{old.package} {old.version}", f"{self._package[0]} {self._package[1]}"
            if not _override_allowed(kind, name):
                self.refused.append((kind, name, new, held))
                msg = (f"{kind} {name!r} of {new} refused: the name is registered by {held} (set {OVERRIDE_ENV}="
                       f"{name} to let {self._package[0]} replace it)")
                if _strict():
                    raise UserError(msg)
                warnings.warn(f"topobench plugin {msg}", PluginLoadWarning, stacklevel=3)
                return
            replaces = held
        self._entries[kind][name] = Entry(kind, name, factory, dict(conf or {}), self._package[0],
                                          self._package[1], status, description, specs, replaces)

    def add_descriptor(self, name: str, factory: Callable[..., Any] | str, conf: dict[str, Any] | None = None,
                       *, status: Callable[[dict[str, Any]], str] | None = None, description: str = "",
                       weights: Iterable[WeightSpec] = ()) -> None:
        """Register a descriptor factory (called with the preset's and the CLI's keyword config); ``weights``:
        the files it needs (listed, verified and fetched by ``bench weights``)."""
        self._add("descriptor", name, factory, conf, status, description, weights)

    def add_ff3d(self, name: str, factory: Callable[..., Any] | str, conf: dict[str, Any] | None = None,
                 *, status: Callable[[dict[str, Any]], str] | None = None, description: str = "",
                 weights: Iterable[WeightSpec] = ()) -> None:
        """Register an FF3D model factory (``weights`` as for :meth:`add_descriptor`)."""
        self._add("ff3d", name, factory, conf, status, description, weights)

    def add_method(self, name: str, factory: Callable[..., Any] | str, conf: dict[str, Any] | None = None,
                   *, status: Callable[[dict[str, Any]], str] | None = None, description: str = "",
                   weights: Iterable[WeightSpec] = ()) -> None:
        """Register a localization method factory (``weights`` as for :meth:`add_descriptor`)."""
        self._add("method", name, factory, conf, status, description, weights)

    def add_dataset(self, name: str, factory: Callable[..., Any] | str, conf: dict[str, Any] | None = None,
                    *, status: Callable[[dict[str, Any]], str] | None = None, description: str = "",
                    weights: Iterable[WeightSpec] = ()) -> None:
        """Register a dataset factory (``weights`` as for :meth:`add_descriptor`)."""
        self._add("dataset", name, factory, conf, status, description, weights)

    # ------------------------------------------------------------------------------------------ lookup
    def names(self, kind: str) -> list[str]:
        return sorted(self._entries[kind])

    def entries(self, kind: str | None = None, *, by_name: bool = True) -> Iterator[Entry]:
        """The entries of ``kind`` (all kinds, in :data:`KINDS` order), by name or (``by_name=False``) in the
        order they were registered."""
        for k in KINDS if kind is None else (kind,):
            for name in sorted(self._entries[k]) if by_name else list(self._entries[k]):
                yield self._entries[k][name]

    def get(self, kind: str, name: str) -> Entry:
        """The entry for ``name``, or a :class:`PluginNotFound` that suggests the closest registered names."""
        if kind not in self._entries:
            raise ValueError(f"unknown plugin kind {kind!r}")
        try:
            return self._entries[kind][name]
        except KeyError:
            known = self.names(kind)
            close = difflib.get_close_matches(name, known, n=3, cutoff=0.5)
            hint = f" Did you mean {' or '.join(repr(c) for c in close)}?" if close else ""
            raise PluginNotFound(
                f"unknown {kind} {name!r}.{hint} Registered: {', '.join(known) or 'none'}."
            ) from None

    def create(self, kind: str, name: str, **overrides: Any) -> Any:
        return self.get(kind, name).create(**overrides)

    # --------------------------------------------------------------------- further hooks
    def call_each(self, hook: str, **kwargs: Any) -> None:
        """Fire ``hook`` (a hook specification of :mod:`topobench.harness.host.hookspecs`) plugin by plugin, in the
        order of registration. A third-party plugin whose implementation raises is reported as broken (a
        warning; fatal with ``TOPOBENCH_STRICT_PLUGINS=1``) and the others still run; the built-in
        plugin's failure is raised."""
        if self._pm is None:
            return
        pm = self._pm
        for name, plugin, pkg in self._plugins:
            caller = pm.subset_hook_caller(hook, remove_plugins=[p for p in pm.get_plugins() if p is not plugin])
            try:
                caller(**kwargs)
            except Exception as exc:  # noqa: BLE001 - any error of a third-party plugin
                if name == "topobench":
                    raise
                _report_broken(self, f"{name} ({pkg[0]} {pkg[1]})", exc)


def _own_version() -> str:
    from topobench._version import __version__

    return __version__


def _dist_of(ep: md.EntryPoint) -> tuple[str, str]:
    dist = getattr(ep, "dist", None)
    if dist is None:
        return ep.value.split(":")[0].split(".")[0], "?"
    return dist.metadata["Name"] or "?", dist.version or "?"


_OWN = "topobench"
_UNVERSIONED = {"", "?", "0", "0.0", "0.0.0", "unknown"}
_SOURCE_MEMO: dict[str, str] = {}


def _editable(package: str) -> bool:
    """Whether ``package`` was installed in editable (develop) mode (PEP 660's ``direct_url.json``)."""
    try:
        text = md.distribution(package).read_text("direct_url.json")
    except md.PackageNotFoundError:
        return True   # no distribution to name a version: as unversioned
    if not text:
        return False
    import json

    try:
        return bool(json.loads(text).get("dir_info", {}).get("editable"))
    except (ValueError, AttributeError):
        return False


def _source_sha256(obj: Any) -> str:
    """sha256 over the ``.py`` files of the top-level package that defines ``obj`` (names and contents, in
    sorted order), once per process per package."""
    import hashlib
    import sys
    from pathlib import Path

    top = (getattr(obj, "__module__", None) or getattr(obj, "__name__", "") or "?").split(".")[0]
    if top in _SOURCE_MEMO:
        return _SOURCE_MEMO[top]
    mod = sys.modules.get(top) or importlib.import_module(top)
    root = Path(getattr(mod, "__file__", "") or ".")
    files = sorted(root.parent.rglob("*.py")) if root.name == "__init__.py" else [root]
    h = hashlib.sha256()
    for f in files:
        h.update(str(f.relative_to(root.parent)).encode() + b"\0" + f.read_bytes() + b"\0")
    _SOURCE_MEMO[top] = h.hexdigest()
    return _SOURCE_MEMO[top]


def _override_allowed(kind: str, name: str) -> bool:
    """Whether :data:`OVERRIDE_ENV` lets a second package replace ``name`` (given as ``name`` or ``kind:name``)."""
    allowed = {t.strip() for t in os.environ.get(OVERRIDE_ENV, "").split(",") if t.strip()}
    return name in allowed or f"{kind}:{name}" in allowed


def _strict() -> bool:
    return os.environ.get("TOPOBENCH_STRICT_PLUGINS", "").strip().lower() in {"1", "true", "yes"}


def build_registry(*, entry_points: bool = True) -> Registry:
    """Build a fresh registry: the built-in plugin, then every entry point of group ``topobench``."""
    from topobench.plugins import builtin

    pm = pluggy.PluginManager("topobench")
    pm.add_hookspecs(hookspecs)
    registry = Registry()
    plugins: list[tuple[str, Any, tuple[str, str]]] = [("topobench", builtin, ("topobench", _own_version()))]
    if entry_points:
        for ep in md.entry_points(group=ENTRY_POINT_GROUP):
            if ep.value.split(":")[0] == builtin.__name__:
                continue
            pkg = _dist_of(ep)
            try:
                plugins.append((ep.name, ep.load(), pkg))
            except Exception as exc:  # noqa: BLE001 - any import error of a third-party plugin
                _report_broken(registry, f"{ep.name} ({pkg[0]} {pkg[1]})", exc)
    for name, plugin, pkg in plugins:
        try:
            pm.register(plugin, name=name)
        except Exception as exc:  # noqa: BLE001
            _report_broken(registry, f"{name} ({pkg[0]} {pkg[1]})", exc)
            continue
        registry._package = pkg
        caller = pm.subset_hook_caller("topobench_register", remove_plugins=[p for p in pm.get_plugins()
                                                                              if p is not plugin])
        saved = ({k: dict(v) for k, v in registry._entries.items()}, len(registry.refused))
        try:
            caller(registry=registry)
        except Exception as exc:  # noqa: BLE001
            if plugin is builtin:
                raise
            # transactional: a hook that raised halfway leaves none of its names registered
            registry._entries, registry.refused[saved[1]:] = saved[0], []
            _report_broken(registry, f"{name} ({pkg[0]} {pkg[1]})", exc)
            continue
        registry._plugins.append((name, plugin, pkg))
    registry._package = ("topobench", _own_version())
    registry._pm = pm
    return registry


def _report_broken(registry: Registry, label: str, exc: BaseException) -> None:
    msg = f"{type(exc).__name__}: {exc}"
    if _strict():
        raise UserError(f"plugin {label} failed to load: {msg}") from exc
    if (label, msg) in registry.broken:   # a hook fired again (a parser built twice in one process)
        return
    registry.broken.append((label, msg))
    warnings.warn(f"topobench plugin {label} failed to load and was skipped: {msg}", PluginLoadWarning,
                  stacklevel=2)


_REGISTRY: Registry | None = None


def get_registry(*, refresh: bool = False) -> Registry:
    """The process-wide registry, built on first use."""
    global _REGISTRY
    if _REGISTRY is None or refresh:
        _REGISTRY = build_registry()
    return _REGISTRY
