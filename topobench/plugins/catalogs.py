"""What the descriptor and FF3D catalogs share: a family's presets table (:func:`preset_table`) and the index of
families (plugin classes with a ``presets`` table) by preset name (:class:`Catalog`)."""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any, TypeVar

from topobench.harness.errors import UserError

__all__ = ["Catalog", "preset_table"]

P = TypeVar("P")


def preset_table(*presets: P) -> dict[str, P]:
    """Presets by name, in the given order (a family module's ``PRESETS``); each has a ``name``."""
    return {p.name: p for p in presets}  # type: ignore[attr-defined]


class Catalog:
    """Presets of ``families`` by name, in the families' order; ``what`` names them in errors."""

    def __init__(self, families: Iterable[type[Any]], what: str) -> None:
        self.families = tuple(families)
        self.what = what
        self.presets: dict[str, Any] = {name: p for fam in self.families for name, p in fam.presets.items()}
        self._class_of = {name: fam for fam in self.families for name in fam.presets}

    def family_of(self, preset: str) -> type[Any]:
        """The class that builds ``preset``."""
        try:
            return self._class_of[preset]
        except KeyError:
            raise UserError(f"unknown {self.what} preset {preset!r}; presets: {', '.join(self.presets)}") from None

    def create(self, preset: str, **conf: Any) -> Any:
        """The plugin of ``preset`` with configuration ``conf`` (the keys of its class's ``default_conf``)."""
        return self.family_of(preset)(preset, **conf)
