"""Experiment files: ``bench run|ablation|aliasing --config exp.toml`` (read with the standard library's
``tomllib``).

A file holds what the command's flags hold, by the flags' names (``data_root`` or ``data-root``), plus the
``--set`` overrides as tables::

    method = ["ours", "vpr-ff3d"]     # a comma list is a TOML list (or one comma string)
    query = "night"
    seeds = [0, 1, 2]
    workers = 2
    out = "results/main"

    [set.filter]                      # --set filter.n_particles=500
    n_particles = 500

The file's values are the command's defaults: a flag given on the command line wins, and ``--set`` flags are
applied after the file's. Relative paths are relative to the working directory, as on the command line. An
unknown key or a value of the wrong type is one line naming the file and the key, with a did-you-mean (exit 2).
After a grid, the resolved content (the file and the flags together) is written as ``experiment.toml`` into
``--out`` and into every result directory of the grid, so ``bench run --config results/<run>/experiment.toml``
runs the same grid again (finished runs are resumed).
"""

from __future__ import annotations

import argparse
import difflib
import math
import tomllib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from topobench.harness.errors import UserError

__all__ = ["parse_args", "resolved_toml", "write_resolved", "show_config_toml", "LIST_KEYS"]

#: flags that take a comma list (a TOML list or one comma string)
LIST_KEYS = frozenset({"method", "descriptor", "ff3d", "dataset", "query", "seeds", "values", "gpus"})
#: flags an experiment file does not hold (what to do with the file itself, not the experiment)
SKIP = frozenset({"help", "config", "show_config", "format", "version", "debug", "experiment_config"})
FILE_NAME = "experiment.toml"


def _subparser(parser: argparse.ArgumentParser, command: str | None) -> argparse.ArgumentParser | None:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction) and command in action.choices:
            return action.choices[command]
    return None


def _keys(sub: argparse.ArgumentParser) -> dict[str, argparse.Action]:
    return {a.dest: a for a in sub._actions if a.dest not in SKIP and a.dest != argparse.SUPPRESS
            and not isinstance(a, argparse._SubParsersAction)}


def parse_args(parser: argparse.ArgumentParser, argv: Sequence[str]) -> argparse.Namespace:
    """``parser.parse_args(argv)``; when the command was given ``--config FILE``, the file's values become
    the command's defaults and ``argv`` is parsed again (so flags override the file). The resolved content is
    kept in ``args.experiment`` (TOML text) for the handler to store with its results."""
    args = parser.parse_args(argv)
    sub = _subparser(parser, getattr(args, "command", None))
    if sub is None or not sub.get_default("experiment_config"):   # only the commands that declare experiment files
        return args
    if getattr(args, "config", None):
        values = load(Path(args.config), sub)
        sub.set_defaults(**values)
        args = parser.parse_args(argv)
    args.experiment = resolved_toml(args, sub)
    return args


def _did_you_mean(key: str, known) -> str:
    close = difflib.get_close_matches(key, sorted(known), n=1, cutoff=0.6)
    return f"; did you mean {close[0]!r}?" if close else f"; valid keys: {', '.join(sorted(known))}"


def _kind(action: argparse.Action) -> str:
    if isinstance(action, (argparse._StoreTrueAction, argparse._StoreFalseAction)):
        return "bool"
    if action.dest == "set":
        return "set"
    if action.dest in LIST_KEYS:
        return "list"
    if action.type in (int, float):
        return action.type.__name__
    if action.dest == "workers":
        return "workers"
    return "str"


def _scalar(v: Any) -> bool:
    return isinstance(v, (str, int, float)) and not (isinstance(v, float) and not math.isfinite(v))


def load(path: Path, sub: argparse.ArgumentParser) -> dict[str, Any]:
    """The file's values as the command's argparse defaults, each checked (one-line :class:`UserError`)."""
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise UserError(f"--config {path}: no such file") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError, IsADirectoryError) as exc:
        raise UserError(f"--config {path}: not a TOML file ({' '.join(str(exc).split())})") from None
    keys = _keys(sub)
    out: dict[str, Any] = {}
    for raw_key, value in data.items():
        key = raw_key.replace("-", "_")
        if key not in keys:
            raise UserError(f"{path}: unknown key {raw_key!r} for bench {sub.prog.split()[-1]}"
                            f"{_did_you_mean(key, keys)}")
        kind, where = _kind(keys[key]), f"{path}: {raw_key} = {value!r}"
        if kind == "set":
            out["set"] = _sets(path, value)
        elif kind == "bool":
            if not isinstance(value, bool):
                raise UserError(f"{where}: expected true or false")
            out[key] = value
        elif kind == "list":
            if isinstance(value, list) and value and all(_scalar(v) and not isinstance(v, bool) for v in value):
                out[key] = ",".join(str(v) for v in value)
            elif isinstance(value, str) or (isinstance(value, int) and not isinstance(value, bool) and key == "seeds"):
                out[key] = str(value)
            else:
                raise UserError(f"{where}: expected a list of names (or one comma string)")
        elif kind in ("int", "float"):
            ok = isinstance(value, (int, float)) and not isinstance(value, bool)
            if not ok or (kind == "int" and not float(value).is_integer()):
                raise UserError(f"{where}: expected {'an integer' if kind == 'int' else 'a number'}")
            out[key] = int(value) if kind == "int" else float(value)
        elif kind == "workers":
            if isinstance(value, bool) or not isinstance(value, (int, str)):
                raise UserError(f"{where}: expected an integer ≥ 1 or \"auto\"")
            out[key] = str(value)
        else:
            choices = keys[key].choices
            if not isinstance(value, str):
                raise UserError(f"{where}: expected a string")
            if choices and value not in choices:
                raise UserError(f"{where}: expected one of {', '.join(choices)}{_did_you_mean(value, choices)}")
            out[key] = value
    return out


def _sets(path: Path, table: Any) -> list[str]:
    """``[set.section] key = value`` → ``section.key=value`` strings; core keys checked against the defaults
    (a typo gets a did-you-mean), plugin keys (``descriptor``, ``ff3d``, ``dataset``, ``method``) by the run's
    own validation pass once the plugins are known."""
    from topobench.harness.host.config import DEFAULTS, PLUGIN_SECTIONS, flatten, resolve

    if not isinstance(table, dict):
        raise UserError(f"{path}: set = {table!r}: expected tables, e.g. [set.filter] n_particles = 500")
    items: dict[str, str] = {}
    core = flatten(DEFAULTS)
    for section, keys in table.items():
        if not isinstance(keys, dict):
            raise UserError(f"{path}: set.{section} = {keys!r}: expected a table of keys, e.g. [set.{section}]")
        if section not in DEFAULTS and section not in PLUGIN_SECTIONS:
            raise UserError(f"{path}: unknown section [set.{section}]"
                            f"{_did_you_mean(section, list(DEFAULTS) + list(PLUGIN_SECTIONS))}")
        for name, value in keys.items():
            key = f"{section}.{name}"
            if section in DEFAULTS and key not in core:
                raise UserError(f"{path}: unknown key set.{key}{_did_you_mean(key, core)}")
            if isinstance(value, list) and all(_scalar(v) for v in value):
                text = ",".join(str(v) for v in value)
            elif isinstance(value, bool):
                text = "true" if value else "false"
            elif _scalar(value):
                text = str(value)
            else:
                raise UserError(f"{path}: set.{key} = {value!r}: expected a number, string, boolean or list")
            items[key] = text
    try:
        resolve({k: v for k, v in items.items() if k.partition(".")[0] not in PLUGIN_SECTIONS})
    except UserError as exc:
        raise UserError(f"{path}: [set] {exc}") from None
    return [f"{k}={v}" for k, v in items.items()]


# -------------------------------------------------------------------------------------------------- writing
def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    s = str(v)
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'


def _key(k: str) -> str:
    return k if k.replace("_", "").replace("-", "").isalnum() else _value(k)


def _as_toml(dest: str, kind: str, value: Any) -> str | None:
    if value is None:
        return None
    if kind == "list":
        items = [s.strip() for s in str(value).split(",") if s.strip()]
        if dest == "seeds" and all(s.isdigit() for s in items):
            return _value([int(s) for s in items])
        return _value(items) if items else None
    if kind == "workers" and str(value).isdigit():
        return _value(int(value))
    return _value(value)


def _set_tables(items: Sequence[str]) -> list[str]:
    tables: dict[str, dict[str, str]] = {}
    for item in items:
        key, _, raw = item.partition("=")
        section, _, name = key.strip().partition(".")
        tables.setdefault(section, {})[name] = raw
    lines: list[str] = []
    for section, keys in tables.items():
        lines += ["", f"[set.{_key(section)}]"] + [f"{_key(n)} = {_value(_typed(v))}" for n, v in keys.items()]
    return lines


def _typed(raw: str) -> Any:
    """A ``--set`` value as TOML writes it best: a number or boolean when it reads as one, else the text."""
    low = raw.strip().lower()
    if low in ("true", "false"):
        return low == "true"
    for cast in (int, float):
        try:
            v = cast(raw)
            if cast is float and not math.isfinite(v):
                break
            return v
        except ValueError:
            continue
    return raw


def resolved_toml(args: argparse.Namespace, sub: argparse.ArgumentParser) -> str:
    """The command's whole configuration (file and flags resolved) as an experiment file."""
    name = sub.prog.split()[-1]
    lines = [f"# bench {name} --config THIS_FILE reruns this experiment (written by topobench)"]
    for dest, action in _keys(sub).items():
        if dest == "set":
            continue
        text = _as_toml(dest, _kind(action), getattr(args, dest, None))
        if text is not None:
            lines.append(f"{dest} = {text}")
    lines += _set_tables(getattr(args, "set", None) or [])
    return "\n".join(lines) + "\n"


def write_resolved(text: str, directories: Sequence[Path | str | None]) -> list[Path]:
    """Write the resolved experiment into each directory that exists (``--out`` and the result directories)."""
    written = []
    for d in dict.fromkeys(Path(p) for p in directories if p):
        if d.is_dir():
            path = d / FILE_NAME
            path.write_text(text)
            written.append(path)
    return written


def show_config_toml(args: argparse.Namespace, sub: argparse.ArgumentParser) -> str:
    """``bench run --show-config --format toml``: a complete experiment file — every flag with its value and
    its help as a comment, every core key (paper Table 1) with its default, range and note in ``[set.*]``
    tables, and the chosen plugins' keys as commented lines."""
    from topobench.harness.host.config import NOTES, flatten, parse_sets, resolve
    from topobench.harness.host.registry import get_registry
    from topobench.harness.host.validate import describe
    from topobench.harness.running.grid import split_list
    from topobench.harness.running.runner import Resolved, RunSpec

    lines = ["# An experiment file for bench run --config FILE (flags given on the command line override it).",
             "# Lists are TOML lists; [set.SECTION] tables are the --set overrides (paper Table 1 defaults)."]
    for dest, action in _keys(sub).items():
        if dest == "set":
            continue
        text = _as_toml(dest, _kind(action), getattr(args, dest, None))
        helptext = " ".join((action.help or "").split())
        lines.append((f"{dest} = {text}" if text is not None else f"# {dest} = ") +
                     (f"    # {helptext}" if helptext else ""))
    sets = parse_sets(getattr(args, "set", None) or [])
    core, _ = resolve({k: v for k, v in sets.items() if k.split(".")[0] in flatten_sections()})
    section = None
    for key, value in flatten(core).items():
        sec, _, name = key.partition(".")
        if sec != section:
            lines += ["", f"[set.{sec}]"]
            section = sec
        notes = "; ".join(n for n in (describe(key), NOTES.get(key, "")) if n)
        lines.append(f"{name} = {_value(value)}" + (f"    # {notes}" if notes else ""))
    first = {k: split_list(str(getattr(args, k)))[0] for k in ("method", "descriptor", "ff3d", "dataset")}
    res = Resolved(RunSpec.probe(first["method"], first["descriptor"], first["ff3d"], first["dataset"], sets),
                   get_registry())
    for sec, conf in res.plugin_conf.items():
        if not conf:
            continue
        lines += ["", f"# [set.{sec}]    keys of {sec} {res.entries[sec].name!r}; uncomment to override"]
        for name, value in conf.items():
            lines.append(f"# {name} = {_value(value) if value is not None else '(none)'}")
    explicit = [i for i in (getattr(args, "set", None) or []) if i.split(".")[0] in res.plugin_conf]
    lines += _set_tables(explicit)
    return "\n".join(lines) + "\n"


def flatten_sections() -> Mapping[str, Any]:
    from topobench.harness.host.config import DEFAULTS

    return DEFAULTS
