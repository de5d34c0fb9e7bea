"""``bench weights list|verify|fetch`` as library calls over the registry: every registered plugin's weight files
(:class:`~topobench.plugins.weights.WeightSpec`, registered with ``registry.add_descriptor(..., weights=[...])``
and the like), built-in and third-party alike — what each needs, where it is looked for, whether it is found,
its checksum and whether it loads, and downloads on request.

How a file is checked to load is the plugin's: its factory's optional
``verify_weights(path, spec, conf) -> str | None`` (``conf``: the entry's resolved configuration) loads it the
way the plugin will — strictly into the architecture (official descriptors, DA3), counting the tensors the
configuration drops (ZipMap) — and raises :class:`~topobench.harness.errors.UserError` when it does not fit;
the note it returns is shown (None: "strict load ok"). A factory without it gets the checksum check only.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from topobench.harness.errors import UserError
from topobench.plugins import weights as W

if TYPE_CHECKING:
    from topobench.harness.host.registry import Entry, Registry
    from topobench.plugins.weights import WeightSpec

__all__ = ["WeightRow", "WeightCheck", "FetchResult", "weight_entries", "list_weights", "verify_weights",
           "verify_one", "fetch_one", "fetch_weights", "NO_VERIFIER"]

#: the load check's text for a plugin whose factory has no ``verify_weights``
NO_VERIFIER = "not checked here: the plugin defines no verify_weights"


@dataclass(frozen=True)
class WeightRow:
    """One weight file of a registered plugin (``bench weights list``): where it was found, if anywhere."""

    kind: str
    name: str
    spec: WeightSpec
    found: Path | None

    def cells(self) -> tuple[str, ...]:
        """kind, preset, file, found at, published at, licence."""
        return (self.kind, self.name, self.spec.filename, str(self.found) if self.found else "not found",
                self.spec.source, self.spec.licence)


@dataclass(frozen=True)
class WeightCheck:
    """``bench weights verify`` of one file: its sha256 against the published one (``checksum``: "ok",
    "MISMATCH", or "-" when none is published) and the plugin's load check (``load``; ``load_failed``)."""

    kind: str
    name: str
    spec: WeightSpec
    path: Path | None
    sha256: str | None = None
    checksum: str = "-"
    load: str = ""
    load_failed: bool = False

    @property
    def failed(self) -> bool:
        """A present file whose checksum does not match or that does not load (an absent file is not a failure)."""
        return self.checksum == "MISMATCH" or self.load_failed

    def cells(self) -> tuple[str, ...]:
        """kind, preset, file, checksum, architecture."""
        if self.path is None:
            return (self.kind, self.name, "not found", "-",
                    f"put {self.spec.filename} in {self.spec.locations()[0].parent}/")
        published = f"published: {self.checksum}" if self.spec.sha256 else "no published checksum"
        return (self.kind, self.name, str(self.path), f"sha256 {(self.sha256 or '')[:16]}… ({published})", self.load)


@dataclass(frozen=True)
class FetchResult:
    """``bench weights fetch`` of one file: where it is now, and whether it was downloaded (else already present)."""

    kind: str
    name: str
    spec: WeightSpec
    path: Path
    fetched: bool


def weight_entries(registry: Registry, presets: Iterable[str] | None = None) -> list[tuple[Entry, WeightSpec]]:
    """(entry, spec) for every weight file registered, in registration order (kinds in ``KINDS`` order);
    ``presets``: only these names (an unknown one alone is a :class:`UserError` listing the names)."""
    pairs = [(e, s) for e in registry.entries(by_name=False) for s in e.weights]
    wanted = None if presets is None else set(presets)
    chosen = [(e, s) for e, s in pairs if wanted is None or e.name in wanted]
    if not chosen:
        names = ", ".join(dict.fromkeys(e.name for e, _ in pairs))
        raise UserError(f"--preset {','.join(presets or [])}: no such preset; presets: {names}")
    return chosen


def list_weights(registry: Registry, presets: Iterable[str] | None = None) -> list[WeightRow]:
    """What each registered plugin needs and where it was found (nothing is read but the file system)."""
    return [WeightRow(e.kind, e.name, s, W.find_weights(s)) for e, s in weight_entries(registry, presets)]


def verify_one(entry: Entry, spec: WeightSpec) -> WeightCheck:
    """The checksum and the plugin's load check of one file, if found."""
    path = W.find_weights(spec)
    if path is None:
        return WeightCheck(entry.kind, entry.name, spec, None)
    sha = W.sha256_of(path)
    checksum = "-" if not spec.sha256 else ("ok" if sha == spec.sha256 else "MISMATCH")
    verifier: Callable[..., Any] | None = getattr(entry.load(), "verify_weights", None)
    failed = False
    if verifier is None:
        load = NO_VERIFIER
    else:
        try:
            load = verifier(path, spec, entry.default_conf()) or "strict load ok"
        except UserError as exc:
            load, failed = f"FAILS: {exc}", True
    return WeightCheck(entry.kind, entry.name, spec, path, sha, checksum, load, failed)


def verify_weights(registry: Registry, presets: Iterable[str] | None = None) -> list[WeightCheck]:
    """:func:`verify_one` for every registered weight file (of ``presets``)."""
    return [verify_one(e, s) for e, s in weight_entries(registry, presets)]


def fetch_one(entry: Entry, spec: WeightSpec, *, line: Callable[[str], Any] = print) -> FetchResult:
    """Download one file into ``$TOPOBENCH_WEIGHTS/<preset>/`` unless it is found already (possibly a preset
    sharing it): :func:`topobench.plugins.weights.fetch_weights` (``line`` reports the download)."""
    found = W.find_weights(spec)
    if found is not None:
        return FetchResult(entry.kind, entry.name, spec, found, False)
    return FetchResult(entry.kind, entry.name, spec, W.fetch_weights(spec, line=line), True)


def fetch_weights(registry: Registry, presets: Iterable[str], *,
                  line: Callable[[str], Any] = print) -> list[FetchResult]:
    """:func:`fetch_one` for every weight file of ``presets`` (a download that fails raises, after the earlier
    ones are in place)."""
    return [fetch_one(e, s, line=line) for e, s in weight_entries(registry, presets)]
