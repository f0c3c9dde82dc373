"""boxwood next to Embree 3 on the shared meshes: ray rates, build times and the builder comparison (docs/embree.md).

    .venv/bin/python bench/embree_compare.py                       # shared meshes with >= 60k triangles
    .venv/bin/python bench/embree_compare.py --meshes bunny,dragon --repeats 3 --json out.json
    .venv/bin/python bench/embree_compare.py --all                  # every shared mesh

For each mesh this makes the protocol's camera and diffuse rays with boxwood.workloads (docs/BENCHMARK_PROTOCOL.md),
writes them with the mesh to one input file, and runs bench/embree's embree_bench on it, which checks that boxwood
and Embree agree before it times anything. It builds embree_bench (CMake, Ninja) in --build-dir on first use. The
tables are printed as markdown; --json keeps every figure. Exit status 1 when any mesh's checks failed.
"""
from __future__ import annotations

import argparse
import json
import os
import struct
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
SOURCE = REPO / "bench" / "embree"
DEFAULT_BUILD_DIR = Path(os.environ.get("BOXWOOD_EMBREE_BUILD", "/tmp/boxwood-embree-bench"))
MIN_TRIANGLES = 60_000
MAGIC = b"BWEMBR1\0"


def scenes_dir() -> Path:
    return Path(os.environ.get("BOXWOOD_SCENES", REPO.parent / "shared" / "scenes"))


def manifest() -> list[tuple[str, int]]:
    """(name, triangles) of every shared mesh in MANIFEST.tsv."""
    path = scenes_dir() / "MANIFEST.tsv"
    if not path.exists():
        raise FileNotFoundError(f"shared scenes missing: {path}")
    rows = [line.split("\t") for line in path.read_text().splitlines()[1:] if line.strip()]
    return [(row[0], int(row[2])) for row in rows]


def load_mesh(spec: str) -> tuple[str, np.ndarray, np.ndarray]:
    """(name, vertices float32 (n, 3), faces uint32 (m, 3)) of a shared mesh's name or a mesh file's path."""
    import trimesh

    path = Path(spec)
    if not path.suffix:
        path = scenes_dir() / f"{spec}.ply"
    if not path.exists():
        raise FileNotFoundError(f"no mesh {spec!r} (looked for {path})")
    mesh = trimesh.load(path, process=False, force="mesh")
    return path.stem, np.asarray(mesh.vertices, np.float32), np.asarray(mesh.faces, np.uint32)


def make_workloads(vertices, faces, width: int, height: int) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """The protocol's camera rays and the diffuse rays from their hits (found with boxwood), each (name, o, d)."""
    import boxwood
    from boxwood import workloads

    lo, hi = workloads.bounds(vertices)
    origins, directions = workloads.camera_rays(lo, hi, width, height)
    hits = boxwood.BVH(vertices, faces).intersect(origins, directions)
    out = [("camera", origins, directions)]
    d_origins, d_directions, _ = workloads.diffuse_rays(vertices, faces, origins, directions, hits)
    if len(d_origins):
        out.append(("diffuse", d_origins, d_directions))
    return out


def write_input(path: Path, vertices, faces, rays, tmin: float = 0.0, tmax: float = np.inf) -> None:
    """The file embree_bench reads (format in bench/embree/embree_bench.cpp)."""
    vertices = np.ascontiguousarray(vertices, "<f4").reshape(-1, 3)
    faces = np.ascontiguousarray(faces, "<u4").reshape(-1, 3)
    with open(path, "wb") as out:
        out.write(MAGIC + struct.pack("<QQQ", len(vertices), len(faces), len(rays)))
        out.write(vertices.tobytes())
        out.write(faces.tobytes())
        for name, origins, directions in rays:
            packed = np.ascontiguousarray(np.hstack([origins, directions]), "<f4")
            out.write(name.encode()[:16].ljust(16, b"\0") + struct.pack("<Qff", len(packed), tmin, tmax))
            out.write(packed.tobytes())


def build_bench(build_dir: Path) -> Path:
    """Configures (once) and builds bench/embree in build_dir; returns the program's path."""
    build_dir = Path(build_dir)
    if not (build_dir / "CMakeCache.txt").exists():
        subprocess.run(["cmake", "-S", str(SOURCE), "-B", str(build_dir), "-G", "Ninja",
                        "-DCMAKE_BUILD_TYPE=Release"], check=True, stdout=subprocess.DEVNULL)
    subprocess.run(["cmake", "--build", str(build_dir), "--target", "embree_bench"], check=True,
                   stdout=subprocess.DEVNULL)
    return build_dir / "embree_bench"


def python_rates(vertices, faces, rays, repeats: int, threads: dict) -> dict:
    """Mrays/s of closest hit through the Python API on the same rays (median of `repeats` after a warm-up),
    with new result arrays per call and with ``out=`` reusing one Hits: {workload: {"1" | "all": (new, out)}},
    for the Python overhead against the C++ figures of the same run."""
    import time

    import boxwood

    bvh = boxwood.BVH(vertices, faces)
    out = {}
    for name, origins, directions in rays:
        out[name] = {}
        for key, count in threads.items():
            hits = bvh.intersect(origins, directions, threads=int(count))
            times = {"new": [], "out": []}
            for _ in range(repeats):
                for how in ("new", "out"):
                    start = time.perf_counter()
                    bvh.intersect(origins, directions, threads=int(count), out=hits if how == "out" else None)
                    times[how].append(time.perf_counter() - start)
            out[name][key] = tuple(len(origins) / sorted(times[h])[len(times[h]) // 2] / 1e6 for h in ("new", "out"))
    return out


def run_arrays(program: Path, name: str, vertices, faces, repeats: int, width: int, height: int,
               threads: int | None = None, builders: bool = True, python: bool = False) -> tuple[dict, int]:
    """Runs embree_bench on one mesh given as arrays: (its JSON report, its exit status: 0 ok, 1 checks failed);
    with `python`, also the same rays through the Python API (report["python"])."""
    rays = make_workloads(vertices, faces, width, height)
    with tempfile.TemporaryDirectory(prefix="embree-bench-") as tmp:
        path = Path(tmp) / "input.bin"
        write_input(path, vertices, faces, rays)
        command = [str(program), str(path), "--name", name, "--repeats", str(repeats)]
        if threads:
            command += ["--threads", str(threads)]
        if not builders:
            command.append("--no-builders")
        done = subprocess.run(command, stdout=subprocess.PIPE, text=True)
    if done.returncode not in (0, 1):
        raise RuntimeError(f"embree_bench failed on {name} (exit {done.returncode})")
    report = json.loads(done.stdout)
    report["camera"] = {"width": width, "height": height}
    if python:
        report["python"] = python_rates(vertices, faces, rays, repeats, report["threads"])
    return report, done.returncode


def run_mesh(program: Path, spec: str, repeats: int, width: int, height: int, threads: int | None = None,
             builders: bool = True, python: bool = False) -> tuple[dict, int]:
    """run_arrays on a shared mesh's name or a mesh file's path."""
    name, vertices, faces = load_mesh(spec)
    return run_arrays(program, name, vertices, faces, repeats, width, height, threads, builders, python)


def _f(x, digits: int = 2) -> str:
    return "–" if x is None else f"{x:.{digits}f}"


def tables(reports: list[dict]) -> str:
    """Markdown: ray rates, build times, Embree's scene builds, and the binary builder comparison."""
    lines = ["### Mrays/s (boxwood: `intersect` per ray (8-wide SIMD) and the batch entry point (packets of 8 coherent "
             "rays); Embree: rtcIntersect1/rtcOccluded1 per ray and rtcIntersect16/rtcOccluded16)", "",
             "| mesh | tris | workload | rays | threads | boxwood closest | Embree closest | ratio | boxwood batch "
             "| Embree16 | batch / Embree | batch / Embree16 | boxwood any | Embree any | ratio | boxwood batch any "
             "| Embree16 any | batch / Embree | batch / Embree16 | ties | disagree |",
             "|---|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in reports:
        for w in r["workloads"]:
            g = w["agreement"]
            for threads in ("1", "all"):
                c, a = w["closest"][threads], w["any"][threads]
                lines.append(f"| {r['mesh']} | {r['triangles']:.0f} | {w['name']} | {w['rays']:.0f} "
                             f"| {r['threads'][threads]:.0f} | {_f(c['boxwood'])} | {_f(c['embree'])} "
                             f"| {_f(c['ratio'])} | {_f(c.get('batch'))} | {_f(c['embree16'])} "
                             f"| {_f(c.get('batch_ratio'))} | {_f(c.get('batch_ratio16'))} | {_f(a['boxwood'])} "
                             f"| {_f(a['embree'])} | {_f(a['ratio'])} | {_f(a.get('batch'))} | {_f(a['embree16'])} "
                             f"| {_f(a.get('batch_ratio'))} | {_f(a.get('batch_ratio16'))} | {g['ties']:.0f} "
                             f"| {g['disagree_rate']:.1e} |")
    if any("python" in r for r in reports):
        lines += ["", "### Python call overhead (closest hit, the same rays: `bvh.intersect` against the C++ "
                  "batch entry point `intersect_each` of the same run)", "",
                  "| mesh | workload | rays | threads | C++ Mrays/s | Python Mrays/s | Python / C++ "
                  "| Python out= Mrays/s | out= / C++ |",
                  "|---|---|---:|---:|---:|---:|---:|---:|---:|"]
        for r in reports:
            for w in r["workloads"]:
                for threads in ("1", "all"):
                    cpp = w["closest"][threads].get("batch")
                    py, py_out = r.get("python", {}).get(w["name"], {}).get(threads, (None, None))
                    rel = py / cpp if (py and cpp) else None
                    rel_out = py_out / cpp if (py_out and cpp) else None
                    lines.append(f"| {r['mesh']} | {w['name']} | {w['rays']:.0f} | {r['threads'][threads]:.0f} "
                                 f"| {_f(cpp)} | {_f(py)} | {_f(rel)} | {_f(py_out)} | {_f(rel_out)} |")
    lines += ["", "### Build ms (from vertex and index arrays; boxwood default recipe vs Embree MEDIUM)", "",
              "| mesh | tris | threads | boxwood | Embree | ratio |", "|---|---:|---:|---:|---:|---:|"]
    for r in reports:
        for threads in ("1", "all"):
            b = r["build_ms"][threads]
            lines.append(f"| {r['mesh']} | {r['triangles']:.0f} | {r['threads'][threads]:.0f} | {_f(b['boxwood'], 1)} "
                         f"| {_f(b['embree'], 1)} | {_f(b['ratio'])} |")
    if any(r["embree_scene_builds"] for r in reports):
        names = [w["name"] for w in reports[0]["workloads"]]
        lines += ["", "### Embree scene builds (all threads; Mrays/s closest hit, rtcIntersect1)", "",
                  "| mesh | quality | build ms | " + " | ".join(f"{n} Mrays/s" for n in names) + " |",
                  "|---|---|---:|" + "---:|" * len(names)]
        for r in reports:
            for row in r["embree_scene_builds"]:
                rates = " | ".join(_f(row["mrays_per_s"].get(n)) for n in names)
                lines.append(f"| {r['mesh']} | {row['quality']} | {_f(row['build_ms'], 1)} | {rates} |")
        lines += ["", "### Binary trees over the same boxes (all threads; SAH cost from boxwood.compute_metrics, "
                  "Mrays/s closest hit traced by boxwood)", "",
                  "| mesh | builder | build ms | SAH cost | SAH / binned_sah | nodes | max depth | "
                  + " | ".join(f"{n} Mrays/s" for n in names) + " |",
                  "|---|---|---:|---:|---:|---:|---:|" + "---:|" * len(names)]
        for r in reports:
            base = next((b["sah_cost"] for b in r["builders"] if b["name"] == "binned_sah"), None)
            for row in r["builders"]:
                rates = " | ".join(_f(row["mrays_per_s"].get(n)) for n in names)
                rel = row["sah_cost"] / base if base else None
                lines.append(f"| {r['mesh']} | {row['name']} | {_f(row['build_ms'], 1)} | {_f(row['sah_cost'])} "
                             f"| {_f(rel, 3)} | {row['nodes']:.0f} | {row['max_depth']:.0f} | {rates} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--meshes", help="comma-separated shared mesh names or mesh file paths "
                        f"(default: shared meshes with >= {MIN_TRIANGLES} triangles)")
    parser.add_argument("--all", action="store_true", help="every shared mesh")
    parser.add_argument("--repeats", type=int, default=5, help="timed runs per figure, median reported (default 5)")
    parser.add_argument("--threads", type=int, default=None, help="'all threads' means this many (default: all)")
    parser.add_argument("--width", type=int, default=1024, help="camera image width (default 1024, the protocol's)")
    parser.add_argument("--height", type=int, default=1024, help="camera image height (default 1024)")
    parser.add_argument("--no-builders", action="store_true", help="skip the builder comparison")
    parser.add_argument("--build-dir", type=Path, default=DEFAULT_BUILD_DIR,
                        help=f"where bench/embree is built (default {DEFAULT_BUILD_DIR}, or $BOXWOOD_EMBREE_BUILD)")
    parser.add_argument("--json", type=Path, help="write every report to this file")
    parser.add_argument("--python", action="store_true",
                        help="also trace the same rays through the Python API (the call overhead table)")
    parser.add_argument("--save-inputs", type=Path, metavar="DIR",
                        help="only write each mesh's embree_bench input (DIR/NAME.bin: the mesh, camera and diffuse "
                             "rays) and stop; `embree_bench DIR/NAME.bin --ratio diffuse:closest` then A/Bs builds")
    args = parser.parse_args(argv)

    if args.meshes:
        meshes = [m for m in args.meshes.split(",") if m]
    else:
        meshes = [name for name, tris in manifest() if args.all or tris >= MIN_TRIANGLES]
    if args.save_inputs:
        args.save_inputs.mkdir(parents=True, exist_ok=True)
        for spec in meshes:
            name, vertices, faces = load_mesh(spec)
            path = args.save_inputs / f"{name}.bin"
            write_input(path, vertices, faces, make_workloads(vertices, faces, args.width, args.height))
            print(f"embree_compare: wrote {path}", file=sys.stderr)
        return 0
    program = build_bench(args.build_dir)
    reports, status = [], 0
    for spec in meshes:
        print(f"embree_compare: {spec}", file=sys.stderr)
        report, code = run_mesh(program, spec, args.repeats, args.width, args.height, args.threads,
                                not args.no_builders, args.python)
        reports.append(report)
        status = max(status, code)
        if code:
            print(f"embree_compare: {spec}: checks failed: {report['failures']}", file=sys.stderr)
    print(tables(reports))
    if args.json:
        args.json.write_text(json.dumps(reports, indent=2) + "\n")
    return status


if __name__ == "__main__":
    sys.exit(main())
