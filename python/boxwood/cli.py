"""The `boxwood` command: `boxwood bench` (build and trace the protocol's workloads) and `boxwood render`.

Workloads and rules of measurement are those of docs/BENCHMARK_PROTOCOL.md: every figure is the median of
--repeats runs, on one thread and on all, and every timed result is first checked against a reference pass so
that a fast wrong kernel cannot report a figure.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import statistics
import sys
import time

import numpy as np

from . import animate, meshio, render, scene, workloads

__all__ = ["main"]

DEFAULT_SCENE_NAME = "default scene (generated)"
T_RELATIVE_TOLERANCE = 1e-4  # the protocol's agreement threshold for hit distances
WORKLOADS = ("camera", "diffuse")
QUERIES = {"closest_hit": "closest-hit", "any_hit": "any-hit"}  # key in the JSON report -> label in the table


def main(argv: list[str] | None = None) -> int:
    """Run the command line; returns the exit status (0 ok, 1 a benchmark check failed, 2 bad usage or input)."""
    parser = _parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exit_:  # argparse exits on --help and on bad usage; a caller of main() wants a status
        return int(exit_.code or 0)
    if args.command is None:
        parser.print_help(sys.stderr)
        return 2
    try:
        return args.run(args)
    except (ValueError, OSError) as error:  # bad mesh, bad input, unwritable output: the message is enough
        print(f"boxwood: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="boxwood", description="BVH ray tracing: benchmarks and pictures.")
    commands = parser.add_subparsers(dest="command", metavar="COMMAND")

    def common(sub: argparse.ArgumentParser) -> None:
        sub.add_argument("mesh", nargs="?", help="OBJ, PLY, glTF/GLB, STL or OFF file (default: generated scene)")
        sub.add_argument("--width", type=_positive, default=1024, help="camera image width (default 1024)")
        sub.add_argument("--height", type=_positive, default=1024, help="camera image height (default 1024)")
        sub.add_argument("--threads", type=_positive, default=None,
                         help="threads to use (default: all cores); bench also measures 1")

    bench = commands.add_parser("bench", help="build a BVH and measure the protocol's camera and diffuse rays")
    common(bench)
    bench.add_argument("--repeats", type=_positive, default=3, help="runs per figure; the median is reported")
    bench.add_argument("--json", metavar="PATH", help="also write every number to this JSON file")
    bench.add_argument("--builders", action="store_true",
                       help="one row per builder (and optimizer): build time, SAH cost, overlap, Mrays/s")
    animate.add_arguments(bench)  # --animate and its options (moving geometry, python/boxwood/animate.py)
    bench.set_defaults(run=_bench)

    draw = commands.add_parser("render", help="render a shaded picture through the BVH to a PNG file")
    common(draw)
    draw.add_argument("-o", "--output", required=True, metavar="PNG", help="output file")
    draw.add_argument("--mode", choices=render.MODES, default="ao",
                      help="ambient occlusion, normals, or a heatmap of traversal cost per ray")
    draw.add_argument("--heatmap", action="store_const", const="heatmap", dest="mode",
                      help="same as --mode heatmap: colour each pixel by the BVH nodes its ray visited")
    draw.add_argument("--heatmap-cost", choices=render.HEATMAP_COSTS, default="nodes",
                      help="what the heatmap counts: nodes visited (default) or triangles tested")
    draw.add_argument("--builder", default=None, help="BVH builder (default: the balanced preset), to compare trees")
    draw.add_argument("--samples", type=_positive, default=8, help="occlusion rays per pixel (ao mode)")
    draw.add_argument("--eye", type=float, nargs=3, metavar=("X", "Y", "Z"),
                      help="camera position (default: the benchmark protocol's camera, outside the box)")
    draw.add_argument("--target", type=float, nargs=3, metavar=("X", "Y", "Z"),
                      help="point the camera looks at (default: the box centre)")
    draw.add_argument("--fov", type=float, default=60.0, help="field of view in degrees (default 60)")
    draw.set_defaults(run=_render)
    return parser


def _positive(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def _load(path: str | None) -> tuple[str, np.ndarray, np.ndarray]:
    if path is None:
        return DEFAULT_SCENE_NAME, *scene.default_scene()
    return os.path.basename(path), *meshio.load_mesh(path)


def _bvh_class():
    # Looked up at call time, not import time, so that the package's BVH is whatever it is when the command runs.
    import boxwood

    return boxwood.BVH


# --- bench ---------------------------------------------------------------------------------------------------------


def _bench(args: argparse.Namespace) -> int:
    from tqdm import tqdm  # deferred: only the bench needs it

    if args.animate:
        return animate.run_cli(args)
    if args.builders:
        return _bench_builders(args)
    name, vertices, faces = _load(args.mesh)
    bvh_class = _bvh_class()
    settings = {"1": 1, "all": args.threads}  # label -> threads argument; None is the API's "all cores"
    steps = len(settings) * args.repeats * (1 + len(QUERIES) * len(WORKLOADS)) + len(WORKLOADS)
    progress = tqdm(total=steps, file=sys.stderr, disable=not sys.stderr.isatty(), leave=False, unit="step")

    def timed(what: str, function, *args, **kwargs):
        """(result, seconds) of function(*args, **kwargs), with `what` shown on the progress bar while it runs."""
        progress.set_description(what)
        start = time.perf_counter()
        result = function(*args, **kwargs)
        elapsed = time.perf_counter() - start
        progress.update()
        return result, elapsed

    build_runs: dict[str, list[float]] = {label: [] for label in settings}
    for label, threads in settings.items():
        for _ in range(args.repeats):
            bvh, seconds = timed(f"build, {label} threads", bvh_class, vertices, faces, threads=threads)
            build_runs[label].append(1e3 * seconds)
    # The tree traced below is the last one built, with all threads (builds must not depend on thread count).
    stats = dict(bvh.stats())
    all_threads = args.threads or int(stats.get("threads") or os.cpu_count() or 1)

    # The reference pass of each workload gives the traversal statistics and the results every timed run must match.
    lo, hi = workloads.bounds(vertices)
    rays = {"camera": workloads.camera_rays(lo, hi, args.width, args.height)}
    references = {"camera": timed("camera reference", bvh.intersect, *rays["camera"], stats=True)[0]}
    rays["diffuse"] = workloads.diffuse_rays(vertices, faces, *rays["camera"], references["camera"])[:2]
    if len(rays["diffuse"][0]):
        references["diffuse"] = timed("diffuse reference", bvh.intersect, *rays["diffuse"], stats=True)[0]
    else:
        progress.update()

    results = {}
    for workload in WORKLOADS:
        origins, directions = rays[workload]
        reference = references.get(workload)
        entry = {"rays": len(origins)}
        if reference is not None:
            entry["hits"] = int(np.count_nonzero(reference.prim_id >= 0))
            entry["mean_nodes_visited"] = float(np.mean(reference.nodes_visited))
            entry["mean_prims_tested"] = float(np.mean(reference.prims_tested))
        for query, label in QUERIES.items():
            method = bvh.intersect if query == "closest_hit" else bvh.occluded
            entry[query] = _measure(method, origins, directions, reference, query, settings, args.repeats,
                                    timed, f"{workload} {label}")
        results[workload] = entry
    progress.close()

    report = {
        "mesh": name,
        "path": os.path.abspath(args.mesh) if args.mesh else None,
        "triangles": len(faces),
        "vertices": len(vertices),
        "date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
        "cpu": _cpu_model(),
        "cpu_simd": _cpu_simd(),
        "threads": {"1": 1, "all": all_threads},
        "repeats": args.repeats,
        "camera": {"width": args.width, "height": args.height},
        "build_ms": {label: statistics.median(runs) for label, runs in build_runs.items()},
        "build_ms_runs": build_runs,
        "bvh": stats,
        "workloads": results,
    }
    print(_format_report(report))
    if args.json:
        with open(args.json, "w") as out:
            json.dump(report, out, indent=2, default=_json_value)
            out.write("\n")

    failed = [
        f"{workload} {label}: {entry[query]['check']}"
        for workload, entry in results.items()
        for query, label in QUERIES.items()
        if entry[query]["check"] not in ("ok", "no rays")
    ]
    for failure in failed:
        print(f"boxwood: check failed: {failure}", file=sys.stderr)
    return 1 if failed else 0


# The rows of `boxwood bench --builders`: every builder, then the optimizers over the default builder.
BUILDER_ROWS = (
    ("binned_sah", None),
    ("sweep_sah", None),
    ("spatial_split", None),
    ("lbvh", None),
    ("hlbvh", None),
    ("ploc", None),
    ("binned_sah", "reinsertion"),
    ("lbvh", "treelet"),
)


def _bench_builders(args: argparse.Namespace) -> int:
    """One row per builder on one mesh, all measured in this run: build ms on 1 thread and on all (median of
    --repeats), Mtris/s, SAH cost and its ratio to sweep SAH, end-point overlap, Mrays/s closest hit for camera
    and diffuse rays (1 thread and all), bytes. Every tree's hits are checked against the first builder's."""
    from tqdm import tqdm

    import boxwood

    name, vertices, faces = _load(args.mesh)
    lo, hi = workloads.bounds(vertices)
    camera = workloads.camera_rays(lo, hi, args.width, args.height)
    reference_bvh = boxwood.BVH(vertices, faces)
    references = {"camera": reference_bvh.intersect(*camera)}
    rays = {"camera": camera, "diffuse": workloads.diffuse_rays(vertices, faces, *camera, references["camera"])[:2]}
    references["diffuse"] = reference_bvh.intersect(*rays["diffuse"])
    settings = {"1": 1, "all": args.threads}
    progress = tqdm(total=len(BUILDER_ROWS), file=sys.stderr, disable=not sys.stderr.isatty(), leave=False)
    rows, failed = [], []
    for builder, optimizer in BUILDER_ROWS:
        label = builder if optimizer is None else f"{builder} + {optimizer}"
        progress.set_description(label)
        build_ms = {}
        for key, threads in settings.items():
            runs = []
            for _ in range(args.repeats):
                start = time.perf_counter()
                bvh = boxwood.BVH(vertices, faces, builder=builder, optimize=optimizer, threads=threads)
                runs.append(1e3 * (time.perf_counter() - start))
            build_ms[key] = statistics.median(runs)
        stats = bvh.stats(overlap=True)
        row = {"builder": label, "build_ms": build_ms, "mtris_per_s": len(faces) / build_ms["all"] / 1e3,
               "sah_cost": stats["sah_cost"], "epo": stats["epo"], "bytes": stats["bytes"],
               "nodes": stats["nodes"], "mrays_per_s": {}}
        for workload, (origins, directions) in rays.items():
            rates = {}
            for key, threads in settings.items():
                runs = []
                for _ in range(args.repeats):
                    start = time.perf_counter()
                    hits = bvh.intersect(origins, directions, threads=threads)
                    runs.append(time.perf_counter() - start)
                    problem = _tie_tolerant_disagreement(hits, references[workload])
                    if problem:
                        failed.append(f"{label} {workload}: {problem}")
                rates[key] = len(origins) / statistics.median(runs) / 1e6 if len(origins) else None
            row["mrays_per_s"][workload] = rates
        rows.append(row)
        progress.update()
    progress.close()
    sweep = next((r["sah_cost"] for r in rows if r["builder"] == "sweep_sah"), None)
    all_threads = args.threads or int(reference_bvh.stats().get("threads") or os.cpu_count() or 1)
    headers = ["builder", "build ms 1 thr", f"build ms {all_threads} thr", "Mtris/s", "SAH cost", "/ sweep",
               "EPO", "camera 1 thr", f"camera {all_threads} thr", "diffuse 1 thr", f"diffuse {all_threads} thr",
               "bytes"]
    table = [[r["builder"], f"{r['build_ms']['1']:.1f}", f"{r['build_ms']['all']:.1f}", f"{r['mtris_per_s']:.2f}",
              f"{r['sah_cost']:.2f}", f"{r['sah_cost'] / sweep:.3f}" if sweep else "-", f"{r['epo']:.3f}",
              _rate(r["mrays_per_s"]["camera"]["1"]), _rate(r["mrays_per_s"]["camera"]["all"]),
              _rate(r["mrays_per_s"]["diffuse"]["1"]), _rate(r["mrays_per_s"]["diffuse"]["all"]),
              f"{r['bytes']:,}"] for r in rows]
    print(f"boxwood bench --builders: {name}, {len(faces):,} triangles, {_cpu_model()} ({_cpu_simd()}), "
          f"{datetime.datetime.now().astimezone().isoformat(timespec='seconds')}")
    print()
    print("\n".join(_markdown_table(headers, table, right_aligned=set(range(1, len(headers))))))
    print()
    print(f"Mrays/s: closest hit; camera {args.width}x{args.height}, diffuse {len(rays['diffuse'][0]):,} rays; "
          f"median of {args.repeats}; SAH constants Ct = Ci = 1; EPO after Aila, Karras, Laine 2013")
    if args.json:
        with open(args.json, "w") as out:
            json.dump({"mesh": name, "triangles": len(faces), "rows": rows}, out, indent=2, default=_json_value)
            out.write("\n")
    for failure in failed:
        print(f"boxwood: check failed: {failure}", file=sys.stderr)
    return 1 if failed else 0


def _tie_tolerant_disagreement(result, reference) -> str:
    """Across builders, a ray through a shared edge may report either triangle: ids may differ where t agrees."""
    hit, ref_hit = np.asarray(result.prim_id) >= 0, np.asarray(reference.prim_id) >= 0
    bad = np.count_nonzero(hit != ref_hit)
    both = hit & ref_hit
    t, t_ref = np.asarray(result.t)[both], np.asarray(reference.t)[both]
    bad += np.count_nonzero(np.abs(t - t_ref) > T_RELATIVE_TOLERANCE * np.abs(t_ref))
    return f"{bad} rays differ from the default builder's hits" if bad else ""


def _measure(method, origins, directions, reference, query, settings, repeats, timed, what) -> dict:
    """Time `method` on the rays `repeats` times per thread setting; report the median Mrays/s only if every run
    agrees with the reference pass (the protocol's check before timing)."""
    if reference is None:
        return {"check": "no rays", "mrays_per_s": {}, "seconds": {}}
    seconds: dict[str, list[float]] = {label: [] for label in settings}
    problems = []
    for label, threads in settings.items():
        for _ in range(repeats):
            result, elapsed = timed(f"{what}, {label} threads", method, origins, directions, threads=threads)
            seconds[label].append(elapsed)
            problems.append(_disagreement(query, result, reference))
    problems = [p for p in problems if p]
    if problems:
        return {"check": problems[0], "mrays_per_s": {}, "seconds": seconds}
    rates = {label: len(origins) / statistics.median(runs) / 1e6 for label, runs in seconds.items()}
    return {"check": "ok", "mrays_per_s": rates, "seconds": seconds}


def _disagreement(query: str, result, reference) -> str:
    """Empty if `result` agrees with the reference pass (protocol: hit/miss, primitive id, t within 1e-4)."""
    expected_hit = np.asarray(reference.prim_id) >= 0
    if query == "any_hit":
        bad = np.count_nonzero(np.asarray(result) != expected_hit)
        return f"{bad} rays differ in hit/miss from closest-hit" if bad else ""
    prim, t, t_ref = np.asarray(result.prim_id), np.asarray(result.t), np.asarray(reference.t)
    bad = np.count_nonzero(prim != reference.prim_id)
    with np.errstate(invalid="ignore"):  # inf - inf on misses; those are judged by prim_id alone
        close = np.abs(t - t_ref) <= T_RELATIVE_TOLERANCE * np.abs(t_ref)
    bad += np.count_nonzero(expected_hit & (prim == reference.prim_id) & ~close)
    return f"{bad} rays differ from the reference pass" if bad else ""


def _format_report(report: dict) -> str:
    stats, threads = report["bvh"], report["threads"]
    build = report["build_ms"]
    simd = stats.get("simd")  # the core may report the kernels' SIMD level; the CPU's is printed regardless
    lines = [
        f"boxwood bench: {report['mesh']}",
        "",
        *_aligned([
            ("date", report["date"]),
            ("cpu", f"{report['cpu']} ({report['cpu_simd']}{', kernels ' + str(simd) if simd else ''})"),
            ("threads", f"1 and {threads['all']}"),
            ("triangles", f"{report['triangles']:,}"),
            ("vertices", f"{report['vertices']:,}"),
            ("builder", str(stats.get("builder", "?"))),
            ("build", f"{build['1']:.1f} ms on 1 thread, {build['all']:.1f} ms on {_threads(threads['all'])} "
                      f"(median of {report['repeats']})"),
            ("SAH cost", _number(stats.get("sah_cost"))),
            ("nodes", _number(stats.get("nodes"))),
            ("leaves", _number(stats.get("leaves"))),
            ("max depth", _number(stats.get("max_depth"))),
            ("bytes", _number(stats.get("bytes"))
             + (f" ({_number(stats['tree_bytes'])} in the tree)" if "tree_bytes" in stats else "")),
        ]),
        "",
    ]
    camera = report["camera"]
    headers = ["workload", "rays", "query", "Mrays/s 1 thread", f"Mrays/s {_threads(threads['all'])}",
               "nodes/ray", "prims/ray"]
    rows = []
    for workload, entry in report["workloads"].items():
        for query, label in QUERIES.items():
            rate = entry[query]["mrays_per_s"]
            per_ray = query == "closest_hit" and "mean_nodes_visited" in entry
            rows.append([
                workload, f"{entry['rays']:,}", label, _rate(rate.get("1")), _rate(rate.get("all")),
                f"{entry['mean_nodes_visited']:.1f}" if per_ray else "-",
                f"{entry['mean_prims_tested']:.1f}" if per_ray else "-",
            ])
    lines += _markdown_table(headers, rows, right_aligned={1, 3, 4, 5, 6})
    lines += [
        "",
        f"camera: {camera['width']}x{camera['height']} pinhole rays, 60 degree view; diffuse: one cosine-weighted "
        f"ray per camera hit, seed 1; median of {report['repeats']} run(s) (docs/BENCHMARK_PROTOCOL.md)",
    ]
    return "\n".join(lines)


def _rate(mrays: float | None) -> str:
    """Three significant figures, keeping trailing zeros so that a column reads evenly."""
    if mrays is None:
        return "-"
    decimals = 0 if mrays >= 100 else 1 if mrays >= 10 else 2 if mrays >= 1 else None
    return f"{mrays:.{decimals}f}" if decimals is not None else f"{mrays:.3g}"


def _threads(count: int) -> str:
    return f"{count} thread" if count == 1 else f"{count} threads"


def _aligned(pairs: list[tuple[str, str]]) -> list[str]:
    width = max(len(key) for key, _ in pairs)
    return [f"{key:<{width}}  {value}" for key, value in pairs]


def _markdown_table(headers: list[str], rows: list[list[str]], right_aligned: set[int]) -> list[str]:
    widths = [max(len(cell) for cell in column) for column in zip(headers, *rows)]

    def line(cells: list[str]) -> str:
        padded = (c.rjust(w) if i in right_aligned else c.ljust(w) for i, (c, w) in enumerate(zip(cells, widths)))
        return "| " + " | ".join(padded) + " |"

    rule = "|".join("-" * (w + 1) + ":" if i in right_aligned else "-" * (w + 2) for i, w in enumerate(widths))
    return [line(headers), f"|{rule}|", *(line(row) for row in rows)]


def _number(value) -> str:
    if value is None:
        return "?"
    if isinstance(value, (float, np.floating)) and not float(value).is_integer():
        return f"{float(value):,.2f}"
    return f"{int(value):,}"


def _json_value(value):
    """json.dump fallback for numpy scalars and arrays the core may put in its stats."""
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as info:
            for line in info:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown"


def _cpu_simd() -> str:
    """The widest x86 vector extension the CPU reports (or NEON), from /proc/cpuinfo's flags."""
    try:
        with open("/proc/cpuinfo") as info:
            flags = next((line.split(":", 1)[1].split() for line in info if line.startswith(("flags", "Features"))), [])
    except OSError:
        return "unknown SIMD"
    for flag, name in (("avx512f", "AVX-512"), ("avx2", "AVX2"), ("avx", "AVX"), ("sse4_2", "SSE4.2"),
                       ("asimd", "NEON")):
        if flag in flags:
            return name
    return "no SIMD flags"


# --- render --------------------------------------------------------------------------------------------------------


def _render(args: argparse.Namespace) -> int:
    name, vertices, faces = _load(args.mesh)
    start = time.perf_counter()
    bvh = _bvh_class()(vertices, faces, args.builder, threads=args.threads)
    image = render.render(
        bvh, vertices, faces, args.width, args.height, mode=args.mode, samples=args.samples, threads=args.threads,
        eye=args.eye, target=args.target, fov_deg=args.fov, heatmap_cost=args.heatmap_cost,
    )
    render.save_png(image, args.output)
    print(f"{name}: {len(faces):,} triangles, {args.width}x{args.height} {args.mode} -> {args.output} "
          f"({time.perf_counter() - start:.2f} s)")
    return 0
