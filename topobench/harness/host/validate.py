"""One validation pass before any work: the declared type and range of every core config key, the
constraints between keys, seeds, names and output directories.

Every violation is a :class:`~topobench.harness.errors.UserError` of one line naming the key, the value and
what is allowed (exit code 2). ``bench run --show-config`` prints the declared ranges beside each key.
Plugins declare the ranges of their own keys the same way, as a class attribute ``conf_specs`` (a mapping
of key → :class:`Spec`), checked by :func:`check_plugin_conf`.
"""

from __future__ import annotations

import difflib
import os
import tempfile
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from topobench.harness.errors import UserError
from topobench.harness.specs import Spec  # the declared ranges are data of the specs (plugins declare them)

__all__ = ["Spec", "CORE_SPECS", "CROSS_CHECKS", "check_core", "check_value", "check_plugin_conf", "parse_seeds",
           "require_names", "check_names", "writable_dir", "cache_writable", "output_file", "describe"]


def _p(lo_open: bool = False, hi_open: bool = False) -> Spec:
    return Spec(float, 0.0, 1.0, lo_open, hi_open)


#: Every core key of :data:`topobench.harness.host.config.DEFAULTS` with its type and range (paper
#: ``tab:experimental_parameters``; the sweeps of ``sec:experiments`` lie inside them). Every size-like key has an
#: upper bound too, far above any sweep, so that a slip (``filter.n_particles=10**9``: 22 GiB; ``2**63``) is one
#: line before any work instead of an allocation, an OverflowError or hours of EM.
CORE_SPECS: dict[str, Spec] = {
    "map.min_cluster_size": Spec(int, 2, 100_000),            # HDBSCAN needs clusters of at least two points
    "map.min_samples": Spec(int, 1, 100_000),
    "map.tau_diversity": Spec(float, 0.0, 2.0),      # a cosine distance
    "map.min_representatives": Spec(int, 1, 100_000),
    "map.jpeg_quality": Spec(int, 1, 100),
    "filter.n_particles": Spec(int, 1, 1_000_000),     # 10**6 particles: ~70 MiB of state
    "filter.beta": _p(),
    "filter.alpha": _p(),                            # eq:fused_log_lik: 0 and 1 are the two pure terms
    "filter.sigma_g": Spec(float, 0.0, 1e6, lo_open=True),
    "filter.tau_cl": _p(),
    "filter.tau_vpr": _p(lo_open=True),              # eq:init_vpr_regions takes its logarithm
    "filter.resample_fraction": _p(),
    "filter.init_noise_factor": Spec(float, 0.0, 1e6),
    "filter.pose_regularizer": Spec(float, 0.0, 1e6),
    "filter.mode_cell": Spec(float, 0.0, 1e6, lo_open=True),
    "filter.mode": Spec(str, choices=("place", "global")),
    "references.k": Spec(int, 1, 256),                # K + 1 images per FF3D call
    "references.d_min": Spec(float, 0.0, 2.0),       # cosine distances
    "references.d_max": Spec(float, 0.0, 2.0, lo_open=True),
    "appearance.density": Spec(str, choices=("distance1d", "isotropic")),
    "retrieval.index": Spec(str, choices=("exact", "hnsw")),
    "alignment.rotation": Spec(str, choices=("auto", "positions", "headings", "joint")),
    "alignment.inlier_sigmas": Spec(float, 0.0, 1e6, lo_open=True),
    "alignment.prior_scale": Spec(float, 0.0, 1e3, lo_open=True),      # metres
    "evaluation.starts": Spec(int, 1, 10_000),        # start frames per query (harness.running.evaluation)
    "allom.n_places": Spec(int, 0, 1000),                  # 0: chosen by Davies–Bouldin over [places_min, places_max]
    "allom.places_min": Spec(int, 2, 200),                # Davies–Bouldin compares at least two places
    "allom.places_max": Spec(int, 2, 200),          # one K-Means per K in the range
    "allom.n_particles": Spec(int, 1, 1_000_000),
    "allom.weighting": Spec(str, choices=("exp", "fidelity")),
    "allom.em_max_iter": Spec(int, 1, 10_000),
    "allom.em_tol": Spec(float, 0.0, 1e12),
    "allom.pca_max_dim": Spec(int, 1, 8192),
    "allom.window": Spec(float, 0.0, 1e4, lo_open=True),
    "timeout.descriptor": Spec(float, 0.0, 86400.0),   # seconds per call, 0 = no limit
    "timeout.ff3d": Spec(float, 0.0, 86400.0),
    "timeout.method": Spec(float, 0.0, 86400.0),
}

#: Constraints between keys: (left key, operator, right key). alg:reference_selection needs a non-empty
#: distance band; ALLOM's Davies–Bouldin search a non-empty range.
CROSS_CHECKS: tuple[tuple[str, str, str], ...] = (
    ("references.d_min", "<", "references.d_max"),
    ("allom.places_min", "<=", "allom.places_max"),
)


def describe(key: str) -> str:
    """The declared range of a core key, for ``--show-config``."""
    spec = CORE_SPECS.get(key)
    if spec is None:
        return ""
    extra = [f"{a} {op} {b}" for a, op, b in CROSS_CHECKS if key in (a, b)]
    return spec.allowed() + ("; " + "; ".join(extra) if extra else "")


def check_value(key: str, value: Any, spec: Spec, raw: str | None = None) -> None:
    if not spec.ok(value):
        shown = raw if raw is not None else repr(value)
        raise UserError(f"--set {key}={shown}: expected {spec.allowed()}")


def check_core(core: Mapping[str, Mapping[str, Any]], raw: Mapping[str, str] | None = None) -> None:
    """Check every core key against :data:`CORE_SPECS` and :data:`CROSS_CHECKS` (``raw``: the user's text of
    the overridden keys, quoted in the message)."""
    raw = raw or {}
    flat = {f"{s}.{k}": v for s, sec in core.items() for k, v in sec.items()}
    for key, spec in CORE_SPECS.items():
        if key in flat:
            check_value(key, flat[key], spec, raw.get(key))
    for a, op, b in CROSS_CHECKS:
        va, vb = flat.get(a), flat.get(b)
        if va is None or vb is None:
            continue
        good = va < vb if op == "<" else va <= vb
        if not good:
            raise UserError(f"{a}={va!r} and {b}={vb!r}: expected {a} {op} {b}")


def check_plugin_conf(section: str, name: str, cls: Any, conf: Mapping[str, Any]) -> None:
    """Check a plugin's resolved keys against its declared ``conf_specs`` (keys it does not declare are only
    type-checked, by :func:`topobench.harness.host.config.parse_value`)."""
    for key, spec in (getattr(cls, "conf_specs", None) or {}).items():
        if key in conf and conf[key] is not None and not spec.ok(conf[key]):
            raise UserError(f"--set {section}.{key}={conf[key]!r}: expected {spec.allowed()} (for {section} {name})")
    for key, value in conf.items():   # an undeclared integer key still fits a 64-bit integer (no OverflowError)
        if type(value) is int and not -2**63 <= value < 2**63:
            raise UserError(f"--set {section}.{key}={value}: out of range (for {section} {name}); expected an integer "
                            "within ±2^63")


def parse_seeds(text: str) -> list[int]:
    """``0,1,2`` → ``[0, 1, 2]``: non-empty, integers ≥ 0, no duplicates kept."""
    items = [s.strip() for s in (text or "").split(",")]
    if not any(items):
        raise UserError(f"--seeds {text!r}: expected comma-separated integers ≥ 0, e.g. 0,1,2")
    out: list[int] = []
    for s in items:
        if not s:
            continue
        try:
            v = int(s)
        except ValueError:
            raise UserError(f"--seeds {text!r}: {s!r} is not an integer; expected integers ≥ 0, e.g. 0,1,2") from None
        if v < 0 or v >= 2**63:
            raise UserError(f"--seeds {text!r}: {s} is out of range; expected integers in [0, 2^63)")
        if v not in out:
            out.append(v)
    return out


def require_names(flag: str, text: str | None, names: Sequence[str]) -> list[str]:
    """A comma list that must name at least one item (``--method ''`` or ``,,`` is an error)."""
    if not names:
        raise UserError(f"{flag} {text!r}: expected a comma list of at least one name")
    return list(names)


def check_names(flag: str, given: Iterable[str], known: Sequence[str], what: str) -> None:
    """Each given name must be in ``known``; otherwise one line with a did-you-mean."""
    for name in given:
        if name not in known:
            close = difflib.get_close_matches(name, list(known), n=3, cutoff=0.5)
            hint = f" Did you mean {' or '.join(repr(c) for c in close)}?" if close else ""
            raise UserError(f"{flag} {name!r}: not {what}.{hint} Known: {', '.join(known)}.")


def writable_dir(path: Path, flag: str) -> Path:
    """Make sure ``path`` is (or can become) a directory this process can write into: a probe file written
    and removed in it or, when it is missing, in the nearest existing folder above it (nothing is created).
    One line naming the flag and the path otherwise."""
    path = Path(path)
    if path.is_symlink() and not path.exists():
        raise UserError(f"{flag} {path}: a symbolic link to {os.readlink(path)}, which does not exist")
    if path.exists() and not path.is_dir():
        raise UserError(f"{flag} {path}: exists and is not a directory")
    # probe the directory, or the nearest existing folder above it: nothing is created before the work starts
    probe = path
    while not probe.exists():
        if probe.parent == probe:
            break
        probe = probe.parent
    if not probe.is_dir():
        raise UserError(f"{flag} {path}: {probe} is not a directory")
    try:
        with tempfile.TemporaryFile(prefix=".write-probe-", dir=probe):
            pass
    except OSError as exc:
        raise UserError(f"{flag} {path}: not a writable directory ({exc.strerror or exc})") from None
    return path


def cache_writable(root: Path, flag: str = "--cache-dir") -> None:
    """Every folder the cache already has under ``root`` (its kinds and their shards) must be writable: a read-only
    one is refused before any work (one line naming it), not met as a failed write halfway through a grid."""
    root = Path(root)
    if not root.is_dir():
        return
    for kind in sorted(p for p in root.iterdir() if p.is_dir() and not p.is_symlink()):
        for d in (kind, *sorted(p for p in kind.iterdir() if p.is_dir() and not p.is_symlink())):
            if not os.access(d, os.W_OK | os.X_OK):
                raise UserError(f"{flag} {root}: the cache folder {d} is read-only; make it writable, point "
                                "--cache-dir elsewhere, or run with --no-cache")


def output_file(path: Path, flag: str = "-o") -> Path:
    """An output file path checked before any work: not a directory, its directory a writable one (created,
    with its parents, when missing)."""
    path = Path(path)
    if path.is_dir():
        raise UserError(f"{flag} {path}: is a directory; give a file name inside it")
    parent = path.parent if str(path.parent) else Path(".")
    for above in (parent, *parent.parents):
        if above.exists():
            if not above.is_dir():
                raise UserError(f"{flag} {path}: {above} is not a directory")
            break
    try:
        parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(prefix=".write-probe-", dir=parent):
            pass
    except OSError as exc:
        raise UserError(f"{flag} {path}: cannot write into {parent} ({exc.strerror or exc})") from None
    if path.exists() and not os.access(path, os.W_OK):
        raise UserError(f"{flag} {path}: the file exists and is not writable")
    return path
