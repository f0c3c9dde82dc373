"""Ray batches in input order against sorted first (``ray_order=``, include/boxwood/traverse/ray_order.hpp).

    .venv/bin/python bench/ray_order_bench.py [MESH ...] [--rays N] [--repeats R]

For each shared mesh (default: bunny, armadillo, lucy, turbineblade, sponza_crytek, dragon), the protocol's
random workload (N rays, origins in the box, directions on the sphere, seed 1) and its diffuse workload
(one bounce from each camera hit), closest hit and any hit on 1 and 2 threads, with ray_order "input",
"sorted" and "auto"; the three orders' answers are checked to be identical first. Prints Mrays/s (median of
--repeats, the orders interleaved) and sorted / input, and whether "auto" sorted (its time next to the
others'). The tree's size (nodes and leaf blocks) is what "auto" weighs.
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

import boxwood
from boxwood import meshio, workloads

SCENES = Path(__file__).resolve().parents[2] / "shared" / "scenes"
ORDERS = ("input", "sorted", "auto")


def rates(bvh, o, d, threads, repeats):
    """{(query, order): Mrays/s}, the orders interleaved repeat by repeat."""
    times = {}
    for _ in range(repeats):
        for query in ("closest", "any"):
            for order in ORDERS:
                t0 = time.perf_counter()
                if query == "closest":
                    bvh.intersect(o, d, threads=threads, ray_order=order)
                else:
                    bvh.occluded(o, d, threads=threads, ray_order=order)
                times.setdefault((query, order), []).append(time.perf_counter() - t0)
    return {k: len(o) / statistics.median(v) / 1e6 for k, v in times.items()}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("meshes", nargs="*", default=["bunny", "armadillo", "lucy", "turbineblade", "sponza_crytek", "dragon"])
    ap.add_argument("--rays", type=int, default=2**20)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args(argv)
    print(f"boxwood {boxwood.__version__}; Mrays/s, median of {args.repeats}; x = sorted / input")
    print()
    print("| mesh | tris | tree MB | workload | threads | closest input | sorted | x | auto | any input | sorted | x | auto |")
    print("|---|---:|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for name in args.meshes:
        path = SCENES / f"{name}.ply"
        if not path.exists():
            print(f"{name}: missing ({path})", file=sys.stderr)
            continue
        V, F = meshio.load_mesh(path)
        bvh = boxwood.BVH(V, F)
        lo, hi = workloads.bounds(V)
        co, cd = workloads.camera_rays(lo, hi)
        do, dd, _ = workloads.diffuse_rays(V, F, co, cd, bvh.intersect(co, cd))
        ro, rd = workloads.random_rays(lo, hi, args.rays)
        mb = bvh.stats()["wide_bytes"] / 2**20
        for label, (o, d) in (("random", (ro, rd)), ("diffuse", (do, dd))):
            ref = bvh.intersect(o, d, ray_order="input")
            occ = bvh.occluded(o, d, ray_order="input")
            for order in ORDERS[1:]:
                h = bvh.intersect(o, d, ray_order=order)
                if not (np.array_equal(h.t, ref.t) and np.array_equal(h.prim_id, ref.prim_id)
                        and np.array_equal(bvh.occluded(o, d, ray_order=order), occ)):
                    print(f"{name} {label}: ray_order={order} disagrees with input order", file=sys.stderr)
                    return 1
            for threads in (1, 2):
                r = rates(bvh, o, d, threads, args.repeats)
                row = [name, f"{len(F):,}", f"{mb:.1f}", label, str(threads)]
                for q in ("closest", "any"):
                    row += [f"{r[(q, 'input')]:.2f}", f"{r[(q, 'sorted')]:.2f}",
                            f"{r[(q, 'sorted')] / r[(q, 'input')]:.2f}", f"{r[(q, 'auto')]:.2f}"]
                print("| " + " | ".join(row) + " |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
