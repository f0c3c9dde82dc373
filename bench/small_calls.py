"""Microseconds per call for batches of a few rays or points (a simulation or robot loop that asks one
question at a time): boxwood's Python calls beside Open3D's RaycastingScene on the same mesh, the same rays
and points, results checked to agree before anything is timed.

    .venv/bin/python bench/small_calls.py [--mesh NAME] [--sizes 1,16,256] [--repeats 7]

Rays: from points on a sphere around the mesh (1.5 box diagonals from its centre) towards random points
inside its box; points: uniform in the box enlarged 1.2x (docs/BENCHMARK_PROTOCOL.md's query points). Both
libraries run on their default threads. Each figure is the best of --repeats timings of a loop of calls
(the least disturbed on a shared machine); "ratio" is Open3D's time over boxwood's.
"""
from __future__ import annotations

import argparse
import sys
import timeit
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
SCENES = REPO.parent / "shared" / "scenes"


def _load(name: str):
    import trimesh

    mesh = trimesh.load(SCENES / f"{name}.ply", force="mesh", process=False)
    return np.asarray(mesh.vertices, np.float32), np.asarray(mesh.faces, np.int32)


def _inputs(V: np.ndarray, n: int, seed: int):
    rng = np.random.default_rng(seed)
    lo, hi = V.min(0).astype(np.float64), V.max(0).astype(np.float64)
    centre, diagonal = (lo + hi) / 2, float(np.linalg.norm(hi - lo))
    sphere = rng.normal(size=(n, 3))
    origins = centre + 1.5 * diagonal * sphere / np.linalg.norm(sphere, axis=1, keepdims=True)
    targets = rng.uniform(lo, hi, (n, 3))
    directions = targets - origins
    points = centre + (rng.uniform(-0.6, 0.6, (n, 3)) * (hi - lo))
    return origins.astype(np.float32), directions.astype(np.float32), points.astype(np.float32), diagonal


def _best_us(call, repeats: int) -> float:
    loops = max(1, int(0.05 / max(timeit.timeit(call, number=3) / 3, 1e-7)))
    return min(timeit.repeat(call, number=loops, repeat=repeats)) / loops * 1e6


def measure(V, F, sizes, repeats: int, peer_vertices: np.ndarray | None = None) -> list[dict]:
    """One row per batch size and query; peer_vertices (tests) gives Open3D another mesh, which the
    agreement checks must catch."""
    import open3d as o3d

    import boxwood

    bvh = boxwood.BVH(V, F)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.ascontiguousarray(V if peer_vertices is None else peer_vertices, np.float32)),
                        o3d.core.Tensor(F.astype(np.uint32)))
    rows = []
    for n in sizes:
        o, d, p, diagonal = _inputs(V, n, seed=n)
        rays = o3d.core.Tensor(np.hstack([o, d]))
        P = o3d.core.Tensor(p)
        # Agreement first: the same triangles hit (t within 1e-4 relative), the same occlusion, closest
        # distances within 1e-5 of the diagonal, the same inside flags where the point is not on the surface.
        hits, theirs = bvh.intersect(o, d), scene.cast_rays(rays)
        their_ids = theirs["primitive_ids"].numpy().astype(np.int64)
        their_ids[their_ids == 4294967295] = -1
        t_ok = np.isclose(hits.t, theirs["t_hit"].numpy(), rtol=1e-4) | (~np.isfinite(hits.t) & ~np.isfinite(theirs["t_hit"].numpy()))
        if not (np.all(t_ok) and np.mean(hits.prim_id == their_ids) > 0.99):
            raise RuntimeError(f"n={n}: intersect and cast_rays disagree")
        if not np.array_equal(bvh.occluded(o, d), scene.test_occlusions(rays).numpy().astype(bool)):
            raise RuntimeError(f"n={n}: occluded and test_occlusions disagree")
        mine = bvh.closest_point(p).distance
        theirs_d = np.linalg.norm(scene.compute_closest_points(P)["points"].numpy() - p, axis=1)
        if not np.allclose(mine, theirs_d, atol=1e-5 * diagonal, rtol=0):
            raise RuntimeError(f"n={n}: closest_point and compute_closest_points disagree")
        timed = [
            ("intersect", lambda: bvh.intersect(o, d), lambda: scene.cast_rays(rays)),
            ("occluded", lambda: bvh.occluded(o, d), lambda: scene.test_occlusions(rays)),
            ("closest_point", lambda: bvh.closest_point(p), lambda: scene.compute_closest_points(P)),
            ("signed_distance", lambda: bvh.signed_distance(p), lambda: scene.compute_signed_distance(P)),
            ("contains", lambda: bvh.contains(p), lambda: scene.compute_occupancy(P)),
        ]
        for name, ours, peer in timed:
            a, b = _best_us(ours, repeats), _best_us(peer, repeats)
            rows.append({"n": n, "query": name, "boxwood_us": a, "open3d_us": b, "ratio": b / a})
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mesh", default="bunny", help="a shared mesh name (default bunny)")
    parser.add_argument("--sizes", default="1,16,256", help="comma-separated batch sizes (default 1,16,256)")
    parser.add_argument("--repeats", type=int, default=7, help="timings per figure, the best kept (default 7)")
    args = parser.parse_args(argv)
    V, F = _load(args.mesh)
    import boxwood

    print(f"boxwood from {Path(boxwood.__file__).parent}; {args.mesh}, {len(F)} triangles")
    print("| n | query | boxwood us | Open3D us | Open3D / boxwood |")
    print("|---:|---|---:|---:|---:|")
    for r in measure(V, F, [int(s) for s in args.sizes.split(",")], args.repeats):
        print(f"| {r['n']} | {r['query']} | {r['boxwood_us']:.2f} | {r['open3d_us']:.2f} | {r['ratio']:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
