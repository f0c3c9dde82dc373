"""bvh.refit from Python on a shared mesh: median ms over repeats, on all threads and on one.

    .venv/bin/python bench/refit_bench.py [MESH ...] [--repeats N]

Each refit moves the mesh to alternately scaled copies of its vertices (same faces), so every call does the
whole work; the answer is checked against a fresh build once before timing. A float32 refit rewrites the wide
form that rays and closest points read, and leaves the binary form to the first query that reads it (overlap,
collision, signed distance...): the second figure is a refit followed by such a query (one small sphere), the
cost of a frame that uses both forms.
"""
from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np
import trimesh

import boxwood

SCENES = Path(__file__).resolve().parents[1] / ".." / "shared" / "scenes"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("meshes", nargs="*", default=["dragon"], help="names in ../shared/scenes (default: dragon)")
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args()
    for name in args.meshes:
        mesh = trimesh.load(SCENES / f"{name}.ply", process=False)
        V, F = np.asarray(mesh.vertices, np.float32), np.asarray(mesh.faces)
        bvh = boxwood.BVH(V, F)
        moved = [V * np.float32(1.001), V * np.float32(0.999)]
        bvh.refit(moved[0])
        rng = np.random.default_rng(0)
        o, d = rng.uniform(V.min(0), V.max(0), (2000, 3)), rng.normal(size=(2000, 3))
        if not np.array_equal(bvh.intersect(o, d).prim_id, boxwood.BVH(moved[0], F).intersect(o, d).prim_id):
            raise SystemExit(f"{name}: refit disagrees with a fresh build")
        centre, radius = V[:1].astype(np.float64), np.array([1e-3 * float(np.ptp(V, 0).max())])
        for threads in (None, 1):
            times, both = [], []
            for k in range(args.repeats):
                start = time.perf_counter()
                bvh.refit(moved[k % 2], threads=threads)
                times.append(time.perf_counter() - start)
                start = time.perf_counter()
                bvh.refit(moved[(k + 1) % 2], threads=threads)
                bvh.overlap_sphere(centre, radius, threads=threads)
                both.append(time.perf_counter() - start)
            label = "all threads" if threads is None else "1 thread"
            print(f"{name} ({len(F):,} triangles), {label}: bvh.refit {1e3 * statistics.median(times):.1f} ms; "
                  f"refit + a binary-form query {1e3 * statistics.median(both):.1f} ms")


if __name__ == "__main__":
    main()
