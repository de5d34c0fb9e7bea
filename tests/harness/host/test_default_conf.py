"""Defaults are written once in spirit: every plugin's ``default_conf`` (what the registry resolves, what
``--show-config`` prints and what the run configuration hashes) equals its constructor's keyword defaults, so
``Plugin()`` in Python and the registered plugin on the command line compute the same thing.

Checked for every registered factory that is a class, and for every class of ``topobench.plugins`` and
``topobench.datasets`` that defines ``default_conf`` (this covers the classes a dispatching factory such as
``hub.create(preset, **conf)`` picks). Values are compared as configuration (JSON) values: a tuple default
equals a list in ``default_conf``. A parameter without a default may appear in ``default_conf`` as a
placeholder that every preset fills (``preset``); a constructor that forwards ``**conf`` to its base class
is read together with the base's signature.
"""

from __future__ import annotations

import importlib
import inspect
import json
import pkgutil
from typing import Any

import pytest

import topobench.datasets
import topobench.plugins
from topobench.harness.host.registry import build_registry

#: (class, constructor parameter) that is not configuration, each with the issue that removes it
NOT_CONFIGURATION: dict[tuple[str, str], str] = {}


def _json(value: Any) -> Any:
    return json.loads(json.dumps(value, default=str))


def constructor_defaults(cls: type) -> tuple[dict[str, Any], set[str]]:
    """(keyword defaults, parameters without default) of ``cls(...)``, following ``**conf`` up the MRO."""
    defaults: dict[str, Any] = {}
    required: set[str] = set()
    for klass in cls.__mro__:
        init = vars(klass).get("__init__")
        if init is None:
            continue
        forwards = False
        for name, p in list(inspect.signature(init).parameters.items())[1:]:
            if p.kind is p.VAR_KEYWORD:
                forwards = True
            elif p.kind is not p.VAR_POSITIONAL and name not in defaults and name not in required:
                (required.add(name) if p.default is p.empty else defaults.__setitem__(name, p.default))
        if not forwards:
            break
    return defaults, required


def _plugin_classes() -> dict[str, type]:
    out: dict[str, type] = {}
    for pkg in (topobench.plugins, topobench.datasets):
        for info in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + "."):
            module = importlib.import_module(info.name)
            for cls in vars(module).values():
                if inspect.isclass(cls) and cls.__module__ == module.__name__ and "default_conf" in vars(cls):
                    out[f"{cls.__module__}.{cls.__qualname__}"] = cls
    for entry in build_registry(entry_points=False).entries():
        factory = entry.load()
        if inspect.isclass(factory):
            out.setdefault(f"{factory.__module__}.{factory.__qualname__}", factory)
    return out


CLASSES = _plugin_classes()


def test_every_kind_is_covered():
    from topobench.harness.specs import Dataset, Descriptor, FF3DModel, Method

    for base in (Descriptor, FF3DModel, Method, Dataset):
        assert any(issubclass(c, base) for c in CLASSES.values()), base.__name__
    assert len(CLASSES) >= 25   # the official families count one class each


@pytest.mark.parametrize("name", sorted(CLASSES))
def test_default_conf_equals_the_constructor_defaults(name):
    cls = CLASSES[name]
    conf = dict(getattr(cls, "default_conf", None) or {})
    defaults, required = constructor_defaults(cls)
    extra = {k for k in defaults if (cls.__name__, k) in NOT_CONFIGURATION}
    assert set(conf) - required == set(defaults) - extra, (
        f"keys only in default_conf: {sorted(set(conf) - set(defaults) - required)}; "
        f"only in the constructor: {sorted(set(defaults) - set(conf) - extra)}")
    differ = {k: (conf[k], defaults[k]) for k in defaults if k in conf and _json(conf[k]) != _json(defaults[k])}
    assert not differ, f"default_conf vs constructor default: {differ}"


def test_every_official_preset_resolves_to_the_shared_configuration():
    """Each family module has its own class, yet every official preset resolves to the same configuration keys
    (AnyLoc's ``domain`` and ``centers`` included): the run configuration and its hash keep one shape."""
    from topobench.plugins.descriptors.base import OfficialDescriptor
    from topobench.plugins.descriptors.catalog import FAMILIES, PRESETS

    reg = build_registry(entry_points=False)
    assert len({fam.__module__ for fam in FAMILIES}) == len(FAMILIES)   # one module per family
    for name in PRESETS:
        entry = reg.get("descriptor", name)
        assert entry.load() in FAMILIES and name in entry.load().presets
        assert entry.default_conf() == {**OfficialDescriptor.default_conf, "preset": name}
