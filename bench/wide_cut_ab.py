"""The greedy and the optimal cut of one tree into its 8-wide form, side by side on every query that reads it.

    .venv/bin/python bench/wide_cut_ab.py [--meshes bunny,sponza_crytek,dragon] [--builder binned_sah]
        [--rounds 9] [--threads 1]

For each mesh, two BVHs of the same binary tree (boxwood.BVH(..., wide_cut="greedy") and wide_cut="optimal")
answer the protocol's camera and diffuse rays (closest and any hit) and 65,536 of its query points (closest
point, signed distance with the winding sign). The answers are checked first: the same t on every ray (the
triangle may differ only where two coplanar triangles tie), the same closest distances, and the same sign on at
least 99.9% of the points (the fast winding number's approximation differs with the tree, and points whose exact
winding number lies within about 0.02 of 1/2 may fall either way). Then the two trees take turns, --rounds
times per query, and the medians give M rays or queries per second and optimal / greedy.
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

import boxwood
from boxwood import meshio, workloads

SCENES = Path(os.environ.get("BOXWOOD_SCENES", Path(__file__).resolve().parents[2] / "shared" / "scenes"))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--meshes", default="bunny,sponza_crytek,dragon")
    p.add_argument("--builder", default="binned_sah")
    p.add_argument("--rounds", type=int, default=9)
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args(argv)
    th = args.threads
    for name in args.meshes.split(","):
        V, F = meshio.load_mesh(SCENES / f"{name}.ply")
        V, F = np.ascontiguousarray(V, np.float32), np.ascontiguousarray(F, np.int32)
        trees = {cut: boxwood.BVH(V, F, builder=args.builder, wide_cut=cut) for cut in ("greedy", "optimal")}
        a, b = trees["greedy"], trees["optimal"]
        lo, hi = workloads.bounds(V)
        co, cd = workloads.camera_rays(lo, hi)
        o, d, _ = workloads.diffuse_rays(V, F, co, cd, a.intersect(co, cd))
        P = workloads.query_points(lo, hi, 65536)
        ha, hb = a.intersect(o, d), b.intersect(o, d)
        if not (np.array_equal(ha.t, hb.t) and np.mean(ha.prim_id == hb.prim_id) > 0.9999):
            print(f"wide_cut_ab: {name}: the two cuts' hits differ", file=sys.stderr)
            return 1
        if not np.array_equal(a.closest_point(P).distance, b.closest_point(P).distance):
            print(f"wide_cut_ab: {name}: the two cuts' closest distances differ", file=sys.stderr)
            return 1
        if np.mean(np.sign(a.signed_distance(P)) == np.sign(b.signed_distance(P))) < 0.999:
            print(f"wide_cut_ab: {name}: the two cuts' signs differ on more than 0.1% of the points", file=sys.stderr)
            return 1
        work = {"camera": (lambda t: t.intersect(co, cd, threads=th), len(co)),
                "diffuse": (lambda t: t.intersect(o, d, threads=th), len(o)),
                "diffuse any hit": (lambda t: t.occluded(o, d, threads=th), len(o)),
                "closest point": (lambda t: t.closest_point(P, threads=th), len(P)),
                "signed distance (winding)": (lambda t: t.signed_distance(P, sign="winding", threads=th), len(P))}
        cells = []
        for key, (f, n) in work.items():
            times = {cut: [] for cut in trees}
            for _ in range(args.rounds):
                for cut, t in trees.items():
                    start = time.perf_counter()
                    f(t)
                    times[cut].append(time.perf_counter() - start)
            g, opt = (n / statistics.median(times[c]) / 1e6 for c in ("greedy", "optimal"))
            cells.append(f"{key} {g:.2f} -> {opt:.2f} (x{opt / g:.3f})")
        print(f"{name} ({args.builder}, {th} thread{'s' if th > 1 else ''}, wide nodes {a.stats()['wide_nodes']:,} -> "
              f"{b.stats()['wide_nodes']:,}): " + "; ".join(cells), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
