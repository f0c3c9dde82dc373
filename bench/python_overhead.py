"""Python call overhead: bvh.intersect against the same batch through the C++ API, in one process, interleaved.

    .venv/bin/python bench/python_overhead.py --meshes bunny,dragon --repeats 7

The C++ side (bench/python_overhead.cpp, compiled here with the Python extension's flags into a shared library
loaded with ctypes) builds the default recipe's tree over the same arrays and traces the same rays, packed as
C++ Ray structs, with `intersect_each` writing t and prim (the embree_bench harness's batch call) and with
`intersect_batch` writing whole Hits, both into arrays allocated once; bvh.intersect is timed returning new
arrays and with ``out=`` writing into one Hits kept from call to call (the C++ calls' way). Before anything is timed, both give bvh.intersect's t and prim_id on
every ray. Each repeat times the four calls back to back in a rotating order, so that the machine's load
drifts over all of them alike (bench/embree_compare.py --python times the C++ side in another process, at
another moment); the medians and the ratios of medians are printed.
"""
from __future__ import annotations

import argparse
import ctypes
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "bench"))
import embree_compare  # noqa: E402  (load_mesh, make_workloads: the protocol's camera and diffuse rays)


def compile_library(out_dir: Path, optimize: str = "-O3") -> ctypes.CDLL:
    """bench/python_overhead.cpp as a shared library, with python/CMakeLists.txt's flags for the extension (the
    test, which times nothing, asks for -O1: 17 s of compiling against 38)."""
    path = out_dir / "boxwood_overhead.so"
    subprocess.run(["g++", "-std=c++20", optimize, "-march=native", "-shared", "-fPIC", f"-I{REPO / 'include'}",
                    str(REPO / "bench" / "python_overhead.cpp"), "-o", str(path), "-lpthread"], check=True)
    lib = ctypes.CDLL(str(path))
    ptr, size, i32 = ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int
    lib.bw_build.argtypes, lib.bw_build.restype = [ptr, size, ptr, size, i32], ptr
    lib.bw_free.argtypes, lib.bw_free.restype = [ptr], None
    lib.bw_intersect_each.argtypes, lib.bw_intersect_each.restype = [ptr, ptr, size, ptr, ptr, i32], i32
    lib.bw_intersect_batch.argtypes, lib.bw_intersect_batch.restype = [ptr, ptr, size, ptr, i32], i32
    return lib


def packed_rays(origins: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """(n, 8) float32: origin, tmin 0, direction, tmax inf: boxwood::Ray<float>'s layout."""
    n = len(origins)
    out = np.empty((n, 8), np.float32)
    out[:, 0:3], out[:, 3], out[:, 4:7], out[:, 7] = origins, 0.0, directions, np.inf
    return out


def measure(lib: ctypes.CDLL, name: str, vertices: np.ndarray, faces: np.ndarray, repeats: int, width: int,
            height: int, cpp_vertices: np.ndarray | None = None) -> list[dict]:
    """One row per workload and thread count (1, 2). The C++ tree is built over `cpp_vertices` when given (the
    test's way of seeing the agreement check fail), else over `vertices`."""
    import boxwood

    bvh = boxwood.BVH(vertices, faces)
    f64 = np.ascontiguousarray(faces, np.int64)
    v32 = np.ascontiguousarray(vertices if cpp_vertices is None else cpp_vertices, np.float32)
    handle = lib.bw_build(v32.ctypes.data, len(v32), f64.ctypes.data, len(f64), 2)
    if not handle:
        raise RuntimeError(f"{name}: the C++ build failed")
    rows = []
    try:
        for workload, origins, directions in embree_compare.make_workloads(vertices, faces, width, height):
            origins = np.ascontiguousarray(origins, np.float32)
            directions = np.ascontiguousarray(directions, np.float32)
            n = len(origins)
            rays = packed_rays(origins, directions)
            t, prim = np.empty(n, np.float32), np.empty(n, np.uint32)
            hits = np.empty((n, 4), np.float32)

            def each(threads: int) -> None:
                if lib.bw_intersect_each(handle, rays.ctypes.data, n, t.ctypes.data, prim.ctypes.data, threads):
                    raise RuntimeError("bad ray")

            def batch(threads: int) -> None:
                if lib.bw_intersect_batch(handle, rays.ctypes.data, n, hits.ctypes.data, threads):
                    raise RuntimeError("bad ray")

            def python(threads: int) -> None:
                bvh.intersect(origins, directions, threads=threads)

            reference = bvh.intersect(origins, directions)
            reused = bvh.intersect(origins, directions)

            def python_out(threads: int) -> None:
                bvh.intersect(origins, directions, threads=threads, out=reused)

            each(2)
            batch(2)
            miss = reference.prim_id < 0
            for label, got_t, got_prim in (("intersect_each", t, prim), ("intersect_batch", hits[:, 0],
                                                                            hits[:, 1].view(np.uint32))):
                got = np.where(got_prim == 0xFFFFFFFF, -1, got_prim.astype(np.int64))
                if not (np.array_equal(got, reference.prim_id) and np.array_equal(got_t[~miss], reference.t[~miss])):
                    raise RuntimeError(f"{name} {workload}: C++ {label} and bvh.intersect disagree")
            for threads in (1, 2):
                calls = {"python": python, "python_out": python_out, "each": each, "batch": batch}
                times: dict[str, list[float]] = {k: [] for k in calls}
                for k in calls.values():
                    k(threads)  # warm-up
                order = list(calls)
                for r in range(repeats):
                    for key in order[r % len(order):] + order[:r % len(order)]:
                        start = time.perf_counter()
                        calls[key](threads)
                        times[key].append(time.perf_counter() - start)
                med = {k: statistics.median(v) for k, v in times.items()}
                rows.append({"mesh": name, "workload": workload, "rays": n, "threads": threads,
                             "each_mrays": n / med["each"] / 1e6, "batch_mrays": n / med["batch"] / 1e6,
                             "python_mrays": n / med["python"] / 1e6,
                             "python_over_each": med["each"] / med["python"],
                             "python_over_batch": med["batch"] / med["python"],
                             "python_out_mrays": n / med["python_out"] / 1e6,
                             "python_out_over_each": med["each"] / med["python_out"],
                             "python_out_over_batch": med["batch"] / med["python_out"]})
    finally:
        lib.bw_free(handle)
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--meshes", default="bunny,dragon", help="comma-separated shared meshes or paths")
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--width", type=int, default=1024)
    parser.add_argument("--height", type=int, default=1024)
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="boxwood-overhead-") as tmp:
        lib = compile_library(Path(tmp))
        rows = []
        for spec in args.meshes.split(","):
            name, vertices, faces = embree_compare.load_mesh(spec.strip())
            rows += measure(lib, name, vertices, faces, args.repeats, args.width, args.height)
    print(f"Python call overhead, median of {args.repeats} interleaved runs, Mrays/s (closest hit)\n")
    print("| mesh | workload | rays | threads | C++ intersect_each | C++ intersect_batch | Python bvh.intersect "
          "| Python, out= | Python / each | Python / batch | out= / batch |")
    print("|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        print(f"| {r['mesh']} | {r['workload']} | {r['rays']} | {r['threads']} | {r['each_mrays']:.2f} | "
              f"{r['batch_mrays']:.2f} | {r['python_mrays']:.2f} | {r['python_out_mrays']:.2f} | "
              f"{r['python_over_each']:.2f} | {r['python_over_batch']:.2f} | {r['python_out_over_batch']:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
