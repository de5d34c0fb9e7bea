"""All defaults in one place (paper ``tab:experimental_parameters``) and typed ``--set key=value`` overrides.

Core keys are ``section.key``; plugin keys are ``descriptor.*``, ``ff3d.*``, ``dataset.*`` and
``method.*`` and are validated against the chosen plugin's own ``default_conf``.
"""

from __future__ import annotations

import copy
import hashlib
import json
from collections.abc import Iterable, Mapping
from typing import Any

from topobench.harness.errors import UserError

__all__ = ["DEFAULTS", "CHOICES", "NOTES", "PLUGIN_SECTIONS", "parse_sets", "resolve", "config_hash", "flatten",
           "format_config", "parse_value"]

#: Table 1 of the paper plus the documented decisions of DESIGN §6. Never cut these to save time.
DEFAULTS: dict[str, dict[str, Any]] = {
    "map": {
        "min_cluster_size": 50,        # HDBSCAN minimum cluster size
        "min_samples": 15,             # HDBSCAN local density
        "tau_diversity": 0.075,        # FPS diversity threshold (alg:representative_selection)
        "min_representatives": 2,
        "jpeg_quality": 95,            # map-image format
    },
    "filter": {
        "n_particles": 200,            # N_p
        "beta": 0.5,                   # share of VPR-initialised particles
        "alpha": 0.7,                  # fusion weight (eq:fused_log_lik)
        "sigma_g": 0.2,                # metric likelihood width (eq:met_lik)
        "tau_cl": 0.1,                 # candidate-place belief ratio (eq:selected_clusters)
        "tau_vpr": 0.8,                # VPR acceptance ratio (eq:init_vpr_regions)
        "resample_fraction": 0.5,      # resample when N_eff < fraction · N_p (eq:effective_sample_size)
        "init_noise_factor": 4.0,      # initial Gaussian spread = factor × per-frame motion noise
        "pose_regularizer": 1e-6,      # added to each place's pose covariance
        "mode_cell": 0.5,              # dominant-mode grid cell, in units of the dataset position tolerance
        "mode": "place",               # output pose: place (heaviest place, then its densest group) | global
    },
    "references": {
        "k": 9,                        # K
        "d_min": 0.10,
        "d_max": 0.50,
    },
    "retrieval": {
        "index": "exact",              # vpr-ff3d's top-K over the full map: exact (the paper's baseline) | hnsw
    },
    "appearance": {
        "density": "distance1d",       # DESIGN §6: distance1d (ALLOM's form) | isotropic = D × distance1d + const:
                                       # under eq:norm_liks they differ only in the frame-0 place set (τ_vpr)
    },
    "alignment": {
        "rotation": "auto",            # auto (each method's own: ours positions = the paper; vpr-ff3d headings,
                                       # measured best on the validation world) | positions | headings | joint
        "inlier_sigmas": 3.0,          # Sim(2) fit's gate k, in units of its scale (R&L's 1-D 2.5 carried to 2-D)
        "prior_scale": 0.034,          # σ₀ [m]: a good reference's residual, per axis; gates fits of < 7 points
    },
    "evaluation": {
        "starts": 1,                   # K start frames per query, spread evenly; 1 = the paper's protocol (frame 0)
    },
    "allom": {
        "n_places": 0,                 # 0 = chosen by the Davies–Bouldin minimum over places_range
        "places_min": 10,              # the authors' K in every shipped example
        "places_max": 30,
        "n_particles": 100,            # ALLOM's own code uses 100
        "weighting": "fidelity",       # fidelity (ALLOM's shifted log-likelihood, default) | exp
        "em_max_iter": 100,
        "em_tol": 10.0,
        "pca_max_dim": 128,
        "window": 2.0,
    },
    "timeout": {                       # seconds per plugin call (0 = no limit); not part of a run's id
        "descriptor": 600.0,           # one describe() batch
        "ff3d": 600.0,                 # one infer() call
        "method": 600.0,               # a method's step to its next estimate (its FF3D calls included)
    },
}

CHOICES: dict[str, tuple[str, ...]] = {
    "appearance.density": ("distance1d", "isotropic"),
    "alignment.rotation": ("auto", "positions", "headings", "joint"),
    "filter.mode": ("place", "global"),
    "retrieval.index": ("exact", "hnsw"),
    "allom.weighting": ("exp", "fidelity"),
}

PLUGIN_SECTIONS = ("descriptor", "ff3d", "dataset", "method")

#: Printed beside a key by ``--show-config``: what a reader of Table 1 needs to know about it.
NOTES: dict[str, str] = {
    "filter.sigma_g": "Table 1's value; it cancels exactly under eq:norm_liks's z-normalisation "
                      "(eq:met_lik is affine in d²), so it changes no result",
    "alignment.prior_scale": "chosen on the validation world (dataset.seed=1, vpr-ff3d): the P90 of the per-fit "
                             "scales of its 340 LMedS fits of >= 7 inliers (median 0.006 m); fits of 2-6 "
                             "references keep their largest set within k·σ₀, larger ones floor their scale at σ₀",
    "appearance.density": "isotropic = D × distance1d + (D/2) log D: eq:norm_liks removes the difference, "
                          "so the two differ only in the frame-0 place set (eq:init_vpr_regions' τ_vpr ratio)",
    "references.d_min": "a cosine distance in the descriptor's own scale",
    "references.d_max": "a cosine distance in the descriptor's own scale",
    "map.tau_diversity": "a cosine distance in the descriptor's own scale",
    "retrieval.index": "exact: the float64 top-K (float32 screening within a proven error bound); hnsw: faiss's "
                       "approximate graph (pip install faiss-cpu), recall below 1 possible",
}


def flatten(conf: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in conf.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(flatten(v, key + "."))
        else:
            out[key] = v
    return out


def parse_value(text: str, default: Any, key: str) -> Any:
    """Parse ``text`` to the type of ``default`` (bool, int, float, str, list, None → JSON or string)."""
    t = text.strip()
    try:
        if isinstance(default, bool):
            low = t.lower()
            if low in {"1", "true", "yes", "on"}:
                return True
            if low in {"0", "false", "no", "off"}:
                return False
            raise ValueError
        if isinstance(default, int):
            return int(t)
        if isinstance(default, float):
            return float(t)
        if isinstance(default, (list, tuple)):
            return [type(default[0])(x) if default else x for x in t.split(",")] if t else []
        if default is None:
            return _untyped(t, text, key)
        return t
    except ValueError:
        kind = type(default).__name__
        raise UserError(f"--set {key}={text}: expected a value of type {kind}") from None


#: plugin keys (their last part) that name a file or a folder: a string, never a JSON list, object or boolean
PATH_KEYS = frozenset({"weights", "centers", "root", "data_root", "rtk_root", "sdk_root", "config"})


def _untyped(t: str, text: str, key: str) -> Any:
    """A key whose default is None: JSON, else the text; a path key (:data:`PATH_KEYS`, ``*_path|_dir|_file``)
    takes a string (a number is its text) or ``null``."""
    shown = text if len(text) <= 40 else text[:37] + "..."
    name = key.rpartition(".")[2]
    is_path = name in PATH_KEYS or name.endswith(("_path", "_dir", "_file", "_root"))
    try:
        value = json.loads(t)
    except json.JSONDecodeError:
        return t
    except RecursionError:
        raise UserError(f"--set {key}={shown}: nested too deeply to be a value") from None
    if is_path and isinstance(value, (int, float)) and not isinstance(value, bool):
        return t
    if is_path and value is not None and not isinstance(value, str):
        raise UserError(f"--set {key}={shown}: expected a path (a string), not a JSON {type(value).__name__}")
    return value


def parse_sets(items: Iterable[str]) -> dict[str, str]:
    """Split ``key=value`` strings; a malformed item is a :class:`UserError`."""
    out: dict[str, str] = {}
    for item in items:
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or not key or "." not in key:
            raise UserError(f"malformed --set {item!r}: expected section.key=value, e.g. filter.n_particles=500")
        out[key] = value
    return out


def resolve(sets: Mapping[str, str], plugin_confs: Mapping[str, Mapping[str, Any]] | None = None
            ) -> tuple[dict[str, dict[str, Any]], dict[str, dict[str, Any]]]:
    """Apply raw overrides to the defaults.

    Returns ``(core, plugin_overrides)``: the resolved core configuration and, per plugin section, the typed
    overrides for the plugin. ``plugin_confs`` gives each plugin section's valid keys and defaults; a
    section absent from it accepts no keys.
    """
    core = copy.deepcopy(DEFAULTS)
    plugin_confs = plugin_confs or {}
    plugin: dict[str, dict[str, Any]] = {s: {} for s in PLUGIN_SECTIONS}
    valid = sorted(flatten(DEFAULTS))
    for key, raw in sets.items():
        section, _, name = key.partition(".")
        if section in PLUGIN_SECTIONS:
            conf = plugin_confs.get(section, {})
            if name not in conf:
                known = ", ".join(f"{section}.{k}" for k in sorted(conf)) or "none"
                raise UserError(f"unknown config key {key!r} for the chosen {section}; valid keys: {known}")
            plugin[section][name] = parse_value(raw, conf[name], key)
            continue
        if section not in core or name not in core[section]:
            raise UserError(f"unknown config key {key!r}; valid keys: {', '.join(valid)} "
                            f"(plugin keys: {', '.join(s + '.*' for s in PLUGIN_SECTIONS)})")
        value = parse_value(raw, core[section][name], key)
        if key in CHOICES and value not in CHOICES[key]:
            raise UserError(f"--set {key}={raw}: expected one of {', '.join(CHOICES[key])}")
        core[section][name] = value
    from topobench.harness.host.validate import check_core

    check_core(core, {k: v for k, v in sets.items() if k.partition(".")[0] not in PLUGIN_SECTIONS})
    return core, plugin


def config_hash(obj: Any, n: int = 12) -> str:
    """A short, stable content hash of a JSON-serialisable object."""
    blob = json.dumps(obj, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:n]


def format_config(core: Mapping[str, Any], plugin: Mapping[str, Mapping[str, Any]] | None = None,
                  plugin_specs: Mapping[str, Mapping[str, Any]] | None = None) -> str:
    """``key = value    # allowed range; note`` per key (the ranges of :mod:`topobench.harness.host.validate`)."""
    from topobench.harness.host.validate import describe

    def line(key: str, value: Any, allowed: str) -> str:
        notes = [n for n in (allowed, NOTES.get(key, "")) if n]
        return f"{key} = {value!r}" + (f"    # {'; '.join(notes)}" if notes else "")

    lines = [line(k, v, describe(k)) for k, v in flatten(core).items()]
    for section, conf in (plugin or {}).items():
        specs = (plugin_specs or {}).get(section, {})
        lines += [line(f"{section}.{k}", v, specs[k].allowed() if k in specs else "") for k, v in conf.items()]
    return "\n".join(lines)
