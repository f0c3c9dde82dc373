"""bvh.update frame by frame on the explode sequence of `boxwood bench --animate`: what each call did and where
its time went (the report's phases beside the call's wall time).

    .venv/bin/python bench/update_bench.py [--mesh dragon] [--frames 15] [--ray-ms 750] [--partial-max-fraction F]

The policy weighs `--ray-ms` of ray work per frame against its rebuilds (update(..., ray_ms=...)); with
`--partial-max-fraction 0` it never searches for subtrees to rebuild, which shows what the search costs where
it cannot succeed (an explosion spreads the growth over the whole tree). Prints one row per frame and the
medians of each phase over the rebuild frames and over the refit frames. Every few frames the tree is checked
against a fresh build (the same hits for a sample of rays).
"""
from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np

import boxwood
from boxwood import animate, meshio

SCENES = Path(__file__).resolve().parents[1] / ".." / "shared" / "scenes"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mesh", default="dragon", help="a name in ../shared/scenes (default: dragon)")
    parser.add_argument("--frames", type=int, default=15)
    parser.add_argument("--ray-ms", type=float, default=750.0)
    parser.add_argument("--partial-max-fraction", type=float, default=0.25)
    args = parser.parse_args()
    V, F = meshio.load_mesh(SCENES / f"{args.mesh}.ply")
    sequence = animate.Explode(args.mesh, V, F)
    bvh = boxwood.BVH(sequence.vertices(0.0), sequence.faces)
    rng = np.random.default_rng(0)
    rows: dict[str, list[dict]] = {}
    print("frame action  wall_ms refit_ms measure_ms rebuild_ms lost_ray_ms expected_rebuild_ms partial_skipped")
    for frame in range(1, args.frames + 1):
        vertices = sequence.vertices(frame / 100)
        start = time.perf_counter()
        report = bvh.update(vertices, ray_ms=args.ray_ms, partial_max_fraction=args.partial_max_fraction)
        wall = 1e3 * (time.perf_counter() - start)
        report["wall_ms"] = wall
        rows.setdefault(report["action"], []).append(report)
        print(f"{frame:5d} {report['action']:7s} {wall:8.1f} {report['refit_ms']:8.1f} {report['measure_ms']:10.1f} "
              f"{report['rebuild_ms']:10.1f} {report['lost_ray_ms']:11.1f} {report['expected_rebuild_ms']:19.1f} "
              f"{report['partial_skipped']}")
        if frame % 5 == 0:
            lo, hi = vertices.min(0), vertices.max(0)
            o = rng.uniform(lo, hi, (2000, 3)).astype(np.float32)
            d = rng.normal(size=(2000, 3)).astype(np.float32)
            if not np.array_equal(bvh.intersect(o, d).prim_id, boxwood.BVH(vertices, sequence.faces).intersect(o, d).prim_id):
                raise SystemExit(f"frame {frame}: the updated tree disagrees with a fresh build")
    for action, reports in rows.items():
        med = {k: statistics.median(r[k] for r in reports) for k in ("wall_ms", "refit_ms", "measure_ms", "rebuild_ms")}
        print(f"{action}: {len(reports)} frames, median wall {med['wall_ms']:.1f} ms (refit {med['refit_ms']:.1f}, "
              f"measure {med['measure_ms']:.1f}, rebuild {med['rebuild_ms']:.1f})")


if __name__ == "__main__":
    main()
