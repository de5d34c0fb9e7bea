"""``bench weights``: what each official preset needs, where it looks, verify and fetch."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from topobench.cli._common import Subparsers
from topobench.harness.errors import UserError


def add_parser(sub: Subparsers) -> None:
    wt = sub.add_parser("weights", help="official model weights: what each preset needs, where it looks, verify")
    wt.add_argument("action", choices=["list", "verify", "fetch"],
                    help="list: what each preset needs and where it looks; verify: checksum + strict load of the "
                    "files found; fetch: download the --preset files that have a direct URL (not with "
                    "TOPOBENCH_OFFLINE set)")
    wt.add_argument("--preset", help="comma list of presets (default: all)")
    wt.set_defaults(func=cmd_weights)


def weight_entries() -> dict[str, tuple[str, Any, Any]]:
    """Every preset with a published weights file: name → (kind, WeightSpec, verifier or None). A verifier
    loads the file strictly into the architecture (and may return what it noticed); the FF3D families loaded
    by their own package's ``from_pretrained`` have none (their check is the first use)."""
    from topobench.plugins.descriptors.official import PRESETS, build_preset
    from topobench.plugins.ff3d.da3 import DA3_PRESETS, weight_spec
    from topobench.plugins.ff3d.hub import HUB_FILES, HUB_PRESETS, hub_weight_spec
    from topobench.plugins.weights import load_strict

    def descriptor(n):
        def verify(path):
            if path.suffix == ".mat":
                from topobench.plugins.descriptors.official import load_netvlad_mat

                load_netvlad_mat(build_preset(n), path)
            else:
                load_strict(build_preset(n), path, PRESETS[n]["weights"])
        return verify

    def da3(n):
        def verify(path):
            from topobench.plugins.ff3d.da3 import _strip_hub_prefix, build_da3_network

            load_strict(build_da3_network(DA3_PRESETS[n][0]), path, weight_spec(n), remap=_strip_hub_prefix)
        return verify

    def zipmap(n):
        def verify(path):
            from topobench.plugins.ff3d.hub import create

            model = create(n, weights=str(path), device="cpu")
            model.model()
            return (f"load ok, no tensor missing; {len(model.dropped)} the configuration does not build dropped "
                    f"(e.g. {model.dropped[0]})") if model.dropped else None
        return verify

    out: dict[str, tuple[str, Any, Any]] = {n: ("descriptor", PRESETS[n]["weights"], descriptor(n)) for n in PRESETS}
    out.update({n: ("ff3d", weight_spec(n), da3(n)) for n in DA3_PRESETS})
    out.update({n: ("ff3d", hub_weight_spec(n), zipmap(n) if n in HUB_FILES else None) for n in HUB_PRESETS})
    return out


def cmd_weights(args: argparse.Namespace) -> int:
    """``bench weights list`` (what each preset needs, where it looks, found or not), ``verify`` and ``fetch``,
    for the official descriptors and FF3D models."""
    from tabulate import tabulate

    from topobench.plugins.weights import find_weights, sha256_of

    entries = weight_entries()
    names = [n for n in entries if not args.preset or n in args.preset.split(",")]
    if not names:
        raise UserError(f"--preset {args.preset}: no such preset; presets: {', '.join(entries)}")
    if args.action == "fetch":
        from topobench.plugins.weights import fetch_weights

        if not args.preset:
            raise UserError("bench weights fetch: name the presets to download with --preset (e.g. cosplace512)")
        for n in names:
            found = find_weights(entries[n][1])
            if found is not None:   # nothing to download (possibly a preset sharing the file)
                print(f"{n}: already present at {found}")
                continue
            print(f"{n}: {fetch_weights(entries[n][1], line=lambda t: print(t, file=sys.stderr))}")
        return 0
    rows, bad = [], 0
    for n in names:
        kind, spec, verify = entries[n]
        path = find_weights(spec)
        if args.action == "list":
            rows.append((kind, n, spec.filename, str(path) if path else "not found", spec.source, spec.licence))
            continue
        if path is None:
            rows.append((kind, n, "not found", "-", f"put {spec.filename} in {spec.locations()[0].parent}/"))
            continue
        sha = sha256_of(path)
        check = "-" if not spec.sha256 else ("ok" if sha == spec.sha256 else "MISMATCH")
        if verify is None:
            loads = "not checked here: its package's from_pretrained loads the folder at first use"
        else:
            try:
                loads = verify(path) or "strict load ok"
            except UserError as exc:
                loads, bad = f"FAILS: {exc}", bad + 1
        bad += check == "MISMATCH"
        published = f"published: {check}" if spec.sha256 else "no published checksum"
        rows.append((kind, n, str(path), f"sha256 {sha[:16]}… ({published})", loads))
    head = ["kind", "preset", "file", "found at", "published at", "licence"] if args.action == "list" else \
        ["kind", "preset", "file", "checksum", "architecture"]
    print(tabulate(rows, headers=head))
    if args.action == "list":
        from topobench.plugins.weights import weights_dir

        print(f"\nsearch order: --set descriptor.weights=PATH (ff3d.weights for FF3D models), "
              f"{weights_dir()}/<preset>/<file>, $TORCH_HOME/hub/checkpoints/<file>, then the Hugging Face cache "
              "(models published there)")
    return 1 if bad else 0
