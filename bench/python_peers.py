"""The same rays through boxwood and the Python ray casters people switch from, hits checked to agree.

    .venv/bin/python bench/python_peers.py [mesh.ply] [--rays N] [--repeats R]

Peers (each optional; a missing one is reported and skipped): Open3D's RaycastingScene (Embree), embreex
(Embree, one thread), Warp's wp.mesh_query_ray on the CPU device (one thread). Call shapes are those of
/work/shared/PEER_APIS.md. Every peer's closest-hit answer is compared with boxwood's before it is timed
(hit/miss agreement, and the 99.9th percentile of the relative t difference); the table gives Mrays/s (median of --repeats) and the ratio
to boxwood on the same number of threads. Build times are not included.
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time

import numpy as np

import boxwood
from boxwood import scene


def _time(fn, repeats):
    fn()  # warm-up (lazy builds, JIT)
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return statistics.median(out)


def peers(V, F):
    """name -> (threads, closest-hit function returning (t, prim) with inf / -1 on a miss), or an error string."""
    out = {}
    try:
        import open3d as o3d

        rs = o3d.t.geometry.RaycastingScene()
        rs.add_triangles(o3d.core.Tensor(V), o3d.core.Tensor(F.astype(np.uint32)))

        def o3d_cast(o, d, threads):
            r = rs.cast_rays(o3d.core.Tensor(np.concatenate([o, d], 1)), nthreads=threads)
            t = r["t_hit"].numpy()
            prim = r["primitive_ids"].numpy().astype(np.int64)
            prim[~np.isfinite(t)] = -1
            return t, prim

        out["open3d RaycastingScene"] = (None, o3d_cast)
    except ImportError as error:
        out["open3d RaycastingScene"] = f"not installed ({error})"
    try:
        from embreex import mesh_construction, rtcore_scene

        es = rtcore_scene.EmbreeScene()
        mesh_construction.TriangleMesh(es, V, F)

        def embree_cast(o, d, threads):
            r = es.run(o, d, output=1)
            prim = r["primID"].astype(np.int64)
            t = np.where(prim >= 0, r["tfar"], np.inf)
            return t, prim

        out["embreex"] = (1, embree_cast)
    except ImportError as error:
        out["embreex"] = f"not installed ({error})"
    try:
        import warp as wp

        wp.config.quiet = True
        wp.init()
        mesh = wp.Mesh(points=wp.array(V, dtype=wp.vec3, device="cpu"),
                       indices=wp.array(F.ravel().astype(np.int32), dtype=wp.int32, device="cpu"))

        @wp.kernel
        def cast(mesh_id: wp.uint64, o: wp.array(dtype=wp.vec3), d: wp.array(dtype=wp.vec3),
                 t: wp.array(dtype=float), face: wp.array(dtype=int)):
            i = wp.tid()
            q = wp.mesh_query_ray(mesh_id, o[i], d[i], 1.0e30)
            if q.result:
                t[i] = q.t
                face[i] = q.face
            else:
                t[i] = wp.inf
                face[i] = -1

        def warp_cast(o, d, threads):
            n = len(o)
            t = wp.empty(n, dtype=float, device="cpu")
            face = wp.empty(n, dtype=int, device="cpu")
            wp.launch(cast, dim=n, inputs=[mesh.id, wp.array(o, dtype=wp.vec3, device="cpu"),
                                           wp.array(d, dtype=wp.vec3, device="cpu"), t, face], device="cpu")
            return t.numpy(), face.numpy().astype(np.int64)

        out["warp (cpu)"] = (1, warp_cast)
    except ImportError as error:
        out["warp (cpu)"] = f"not installed ({error})"
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("mesh", nargs="?")
    p.add_argument("--rays", type=int, default=200_000)
    p.add_argument("--repeats", type=int, default=5)
    args = p.parse_args(argv)
    if args.mesh:
        from boxwood import meshio

        V, F = meshio.load_mesh(args.mesh)
    else:
        V, F = scene.default_scene()
    V = np.ascontiguousarray(V, np.float32)
    F = np.ascontiguousarray(F, np.int32)
    o, d = _rays(V, args.rays)
    bvh = boxwood.BVH(V, F)
    ref = bvh.intersect(o, d)
    print(f"{len(F)} triangles, {len(o)} rays, median of {args.repeats}; boxwood {boxwood.__version__}")
    print(f"{'library':28s} {'threads':>7s} {'agree':>8s} {'p99.9 dt/t':>10s} {'Mrays/s':>9s} {'vs boxwood':>10s}")
    base = {}
    for threads in sorted({1, boxwood.get_num_threads()}):
        s = _time(lambda: bvh.intersect(o, d, threads=threads), args.repeats)
        base[threads] = s
        print(f"{'boxwood':28s} {threads:7d} {'-':>8s} {'-':>10s} {len(o) / s / 1e6:9.2f} {1.0:10.2f}")
    for name, peer in peers(V, F).items():
        if isinstance(peer, str):
            print(f"{name:28s} {peer}")
            continue
        fixed, fn = peer
        threads = fixed or boxwood.get_num_threads()
        t, prim = fn(o, d, threads)
        agree = np.mean((prim >= 0) == ref.hit)
        both = (prim >= 0) & ref.hit
        # The 99.9th percentile: grazing rays (edges, silhouettes) may differ legitimately in a few cases.
        rel = np.quantile(np.abs(t[both] - ref.t[both]) / np.maximum(ref.t[both], 1e-30), 0.999) if both.any() else 0.0
        s = _time(lambda: fn(o, d, threads), args.repeats)
        ratio = base.get(threads, base[max(base)]) / s
        print(f"{name:28s} {threads:7d} {agree:8.5f} {rel:10.2e} {len(o) / s / 1e6:9.2f} {ratio:10.2f}")
        if agree < 0.999 or rel > 1e-3:
            print(f"  {name} disagrees with boxwood", file=sys.stderr)
    return 0


def _rays(V, n, seed=0):
    rng = np.random.default_rng(seed)
    lo, hi = V.min(0), V.max(0)
    o = (lo + hi) / 2 + rng.standard_normal((n, 3)) * (hi - lo)
    # Aimed near (not exactly at) vertices: a ray through a vertex is a legitimate tie between libraries.
    d = V[rng.integers(0, len(V), n)] + rng.normal(0, 1e-3, (n, 3)) * (hi - lo) - o
    return o.astype(np.float32), d.astype(np.float32)


if __name__ == "__main__":
    sys.exit(main())
