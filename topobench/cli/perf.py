"""``bench perf``: latency tools — the FF3D backend call (paper Table 3), the particle-filter step against
N_p (``fig:particle_count_tradeoff``), the per-frame stage split, and the regression gate against a git
revision (:mod:`topobench.harness.studies.gate`)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from topobench.cli._common import DEFAULT_DATASET, DEFAULT_DESCRIPTOR, DEFAULT_FF3D, Parser, Subparsers
from topobench.harness.errors import UserError


def add_parser(sub: Subparsers) -> None:
    pf = sub.add_parser("perf", help="latency tools")
    pfsub = pf.add_subparsers(dest="perf_command", metavar="ACTION", parser_class=Parser, required=True)
    pc = pfsub.add_parser("compare", help="the latency regression gate: this tree vs a git revision",
                          description="Run the benchmarks against REV (a temporary git worktree) and this working "
                          "tree, interleaved; fail when a median ratio exceeds the threshold and a rerun confirms it.")
    pc.add_argument("--base", required=True, metavar="REV", help="git revision to compare against (e.g. HEAD~1)")
    pc.add_argument("--repo", default=".", help="the repository (default: the current directory)")
    pc.add_argument("--benchmarks", help="benchmark directory (default: <repo>/benchmarks)")
    pc.add_argument("--threshold", type=float, default=1.30, help="fail above this head/base median ratio (1.30)")
    pc.add_argument("--rounds", type=int, default=2, help="interleaved base/head rounds (default 2)")
    pc.add_argument("--min-time", type=float, default=1e-3, help="seconds per sample, batching fast calls (1e-3)")
    pc.add_argument("--select", help="pytest -k expression to run a subset")
    pc.set_defaults(func=cmd_perf_compare)
    pff = pfsub.add_parser("ff3d", help="backend latency of one FF3D call (query + references; paper Table 3)",
                           description="Time one FF3D call on a query and its references (rendered synthetic views, "
                           "decoded beforehand so image loading is excluded; CUDA synchronised), with device and "
                           "dtype. --set ff3d.random_init=true times a DA3, VGGT, π³, π³-X or ZipMap model without its "
                           "weights (the others also need --set ff3d.config=config.json; latency does not depend on "
                           "weight values).")
    pff.add_argument("--ff3d", default=DEFAULT_FF3D, help=f"comma list of FF3D plugins (default {DEFAULT_FF3D})")
    pff.add_argument("--views", type=int, default=10, help="images per call: the query + 9 references (default 10)")
    pff.add_argument("--repeat", type=int, default=5, help="timed calls (default 5)")
    pff.add_argument("--warmup", type=int, default=1, help="untimed calls first (default 1)")
    pff.add_argument("--set", action="append", metavar="KEY=VALUE",
                     help="FF3D config override, e.g. ff3d.random_init=true")
    pff.add_argument("--no-intrinsics", action="store_true", help="do not pass the camera intrinsics")
    pff.add_argument("--json", help="also write the measurements to this JSON file")
    pff.set_defaults(func=cmd_perf_ff3d)

    pft = pfsub.add_parser("filter", help="particle-filter step latency against N_p (fig:particle_count_tradeoff)",
                           description="Replay the recorded synthetic-indoor stream (benchmarks/data/"
                           "synthetic_indoor_filter.npz) through ours' own loop at each N_p and report the per-frame "
                           "filter-stage latency (median, P90) beside the paper's published figures.")
    pft.add_argument("--particles", default="50,100,200,500,1000,2000", help="comma list of N_p")
    pft.add_argument("--repeat", type=int, default=3, help="replays per N_p (seeds 0, 1, ...; default 3)")
    pft.add_argument("--numpy", action="store_true", help="time the pure-numpy path (compiled kernels off)")
    pft.add_argument("--fixture", help="another recorded stream (.npz from scripts/record_filter_fixture.py)")
    pft.add_argument("-o", "--output", default="perf-filter.png", help="figure path (.png and .svg are written)")
    pft.add_argument("--json", help="also write the measurements to this JSON file")
    pft.set_defaults(func=cmd_perf_filter)

    pfr = pfsub.add_parser("frame", help="online time per query frame split by stage (FF3D call, decode, references, "
                           "filter, rest)", description="Run each method once (cached descriptors, maps and FF3D "
                           "outputs are used when present) and split its per-frame online time.")
    pfr.add_argument("--method", default="ours,vpr-ff3d", help="comma list (default ours,vpr-ff3d)")
    pfr.add_argument("--descriptor", default=DEFAULT_DESCRIPTOR)
    pfr.add_argument("--ff3d", default=DEFAULT_FF3D)
    pfr.add_argument("--dataset", default=DEFAULT_DATASET)
    pfr.add_argument("--query", default="", help="query sequence (default: the dataset's first)")
    pfr.add_argument("--seed", type=int, default=0)
    pfr.add_argument("--set", action="append", metavar="KEY=VALUE", help="config override, e.g. filter.n_particles=200")
    pfr.add_argument("--cache-dir")
    pfr.add_argument("--repeat", type=int, default=1, help="runs per method, alternating the methods; each column "
                     "is the median of the runs' medians (default 1)")
    pfr.add_argument("--json", help="also write the split to this JSON file")
    pfr.set_defaults(func=cmd_perf_frame)


def cmd_perf_ff3d(args: argparse.Namespace) -> int:
    """``bench perf ff3d``: backend latency of one FF3D call (query + references), the paper's Table 3."""
    import json

    from tabulate import tabulate

    from topobench.harness.host.config import parse_sets, resolve
    from topobench.harness.host.registry import get_registry
    from topobench.harness.studies.perf import ff3d_latency
    from topobench.testing import rendered_view_set

    if args.views < 1 or args.repeat < 1:
        raise UserError("--views and --repeat must be at least 1")
    reg = get_registry()
    sets = parse_sets(args.set or [])
    if any(not k.startswith("ff3d.") for k in sets):
        raise UserError("bench perf ff3d: --set takes ff3d.KEY=VALUE (e.g. ff3d.random_init=true)")
    rows = []
    images, _, K = rendered_view_set(args.views)
    for name in [n for n in args.ff3d.split(",") if n]:
        entry = reg.get("ff3d", name)
        _, typed = resolve(sets, {"ff3d": entry.default_conf()})
        model = entry.create(**typed["ff3d"])
        res = ff3d_latency(model, images, None if args.no_intrinsics else K, repeat=args.repeat, warmup=args.warmup)
        rows.append(res)
        print(f"  {name}: median {res['median_ms']:.1f} ms per {args.views}-view call", file=sys.stderr)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2))
    print(tabulate([(r["model"], r["views"], f"{r['median_ms']:.1f}", f"{r['mean_ms']:.1f}",
                     f"{r['min_ms']:.1f}–{r['max_ms']:.1f}", r["repeat"], r["failures"], r["device"],
                     r["gpu"] or "-", r["dtype"], r["weights"]) for r in rows],
                   headers=["ff3d", "views", "median [ms]", "mean [ms]", "range [ms]", "calls", "failed", "device",
                            "gpu", "dtype", "weights"]))
    print("\nrendered synthetic views (decoded beforehand, not timed); CUDA synchronised around each call; "
          f"{args.warmup} warm-up call(s) discarded")
    return 0


def cmd_perf_filter(args: argparse.Namespace) -> int:
    """``bench perf filter``: the particle-filter step latency of ``fig:particle_count_tradeoff`` on this
    machine (recorded synthetic-indoor stream through ours' own loop), beside the paper's figures."""
    import json

    from tabulate import tabulate

    from topobench.harness.studies.perf import filter_latency, machine_description, plot_filter_latency

    try:
        counts = [int(v) for v in args.particles.split(",") if v]
    except ValueError:
        raise UserError(f"--particles {args.particles!r}: expected a comma list of integers, e.g. 50,200,2000"
                        ) from None
    if not counts or min(counts) < 1 or args.repeat < 1:
        raise UserError("--particles needs positive counts and --repeat at least 1")
    fixture = Path(args.fixture) if args.fixture else None
    if fixture is not None and not fixture.exists():
        raise UserError(f"--fixture {fixture}: no such file (scripts/record_filter_fixture.py writes one)")
    compiled = False if args.numpy else None
    machine = machine_description()
    rows = filter_latency(counts, repeat=args.repeat, fixture=fixture, compiled=compiled)
    machine["load_1_5_15_after"] = machine_description()["load_1_5_15"]
    path = "numpy path (compiled kernels off)" if args.numpy or not machine["compiled_kernels"] else "compiled kernels"
    print(tabulate([(r["n_particles"], f"{r['median_ms']:.3f}", f"{r['p90_ms']:.3f}",
                     "-" if r["paper_ms"] is None else f"{r['paper_ms']:.2f}",
                     "-" if r["speedup_vs_paper"] is None else f"{r['speedup_vs_paper']:.0f}×", r["frames"])
                    for r in rows],
                   headers=["N_p", "median [ms]", "P90 [ms]", "paper [ms]", "paper / median", "frames"]))
    print(f"\nfilter stage of ours per frame (fig:particle_count_tradeoff: no reference selection, no FF3D), "
          f"recorded synthetic-indoor stream, {path}; machine: {machine['cpu']}, {machine['cores']} cores, "
          f"load {machine['load_1_5_15']} → {machine['load_1_5_15_after']}; numpy {machine['numpy']}, "
          f"numba {machine['numba'] or '-'}. Paper: its GPU workstation.")
    figs = []
    if args.output:
        out = Path(args.output)
        for sfx in ("png", "svg"):
            figs.append(plot_filter_latency(rows, out.with_suffix(f".{sfx}"),
                                            title=f"{machine['cpu']} ({machine['cores']} cores), {path}"))
        print("figures: " + ", ".join(str(f) for f in figs))
    if args.json:
        Path(args.json).write_text(json.dumps({"machine": machine, "path": path, "rows": rows}, indent=2))
    return 0


def cmd_perf_frame(args: argparse.Namespace) -> int:
    """``bench perf frame``: each method's online time per query frame, split by stage (``--repeat`` runs each)."""
    import json

    from tabulate import tabulate

    from topobench.harness.host.config import parse_sets
    from topobench.harness.host.registry import get_registry
    from topobench.harness.store.cache import Cache
    from topobench.harness.studies.perf import frame_profile, machine_description

    if args.repeat < 1:
        raise UserError(f"--repeat must be at least 1, got {args.repeat}")
    reg = get_registry()
    methods = [m for m in args.method.split(",") if m]
    sets = parse_sets(args.set or [])
    query = args.query
    if not query:
        entry = reg.get("dataset", args.dataset)
        query = entry.create().query_sequences()[0].name
    cache = Cache(Path(args.cache_dir) if args.cache_dir else None)
    machine = machine_description()
    rows = frame_profile(methods, descriptor=args.descriptor, ff3d=args.ff3d, dataset=args.dataset, query=query,
                         seed=args.seed, cache=cache, sets=sets, repeat=args.repeat)
    cols = ["ff3d call", "ff3d cache", "decode", "references", "filter", "alignment", "other stages", "rest",
            "all but ff3d call", "total", "cpu all but ff3d call", "cpu total"]
    print(tabulate([[r["method"], *(f"{r[c]:.3f}" for c in cols), r["frames"],
                     f"{r['ff3d_cache_hits']}/{r['ff3d_calls']}"] for r in rows],
                   headers=["method", *cols, "frames", "ff3d cache hits"]))
    print(f"\nmedian ms per query frame ({args.dataset}:{query}, seed {args.seed}, first frame excluded): "
          "ff3d call = the model's infer; ff3d cache = hashing the input images and the cache lookup; decode = "
          "query and reference image decode/resize; rest = the frame's wall time minus its stages (harness loop, "
          f"diagnostics); cpu = the same in process CPU time (a loaded machine's wall times include waiting "
          f"for a core). Machine: {machine['cpu']}, {machine['cores']} cores, load {machine['load_1_5_15']}, "
          f"compiled kernels {'on' if machine['compiled_kernels'] else 'off'}.")
    if args.repeat > 1:
        print(f"{args.repeat} runs per method: every column is the median of the runs' medians; all but ff3d call "
              "per run: " + "; ".join(f"{r['method']} " + ", ".join(f"{v:.3f}" for v in r["spread"]) for r in rows))
    if args.json:
        Path(args.json).write_text(json.dumps({"machine": machine, "query": query, "rows": rows}, indent=2))
    return 0


def cmd_perf_compare(args: argparse.Namespace) -> int:
    from tabulate import tabulate

    from topobench.harness.studies.gate import perf_compare

    res = perf_compare(Path(args.repo), args.base, bench_dir=Path(args.benchmarks) if args.benchmarks else None,
                       threshold=args.threshold, rounds=args.rounds, min_time=args.min_time, select=args.select,
                       line=lambda t: print(t, file=sys.stderr))
    rows = [(k, f"{res.base_ms[k]:.3f}", f"{res.head_ms[k]:.3f}", f"{v:.2f}",
             "FAIL" if k in res.failed else ("noise (not confirmed)" if k in res.suspects else "ok"))
            for k, v in sorted(res.ratios.items())]
    print(tabulate(rows, headers=["benchmark", f"{args.base} [ms]", "head [ms]", "ratio", "verdict"]))
    for k in res.new:
        print(f"new (no base measurement): {k}")
    if res.failed:
        print(f"latency regression: {len(res.failed)} benchmark(s) slower than {args.threshold:g}× {args.base} "
              "(confirmed by a rerun)", file=sys.stderr)
        return 1
    print(f"no latency regression beyond {args.threshold:g}× against {args.base}")
    return 0
