"""The protocol's rays through boxwood and the Python ray casters people switch from, results checked to agree.

    .venv/bin/python bench/python_peers.py [MESH ...] [--width W --height H] [--random N] [--repeats R]

Workloads (../shared/BENCHMARK_PROTOCOL.md, from boxwood.workloads): camera (W x H pinhole rays), diffuse (one
cosine-weighted bounce from each camera hit, seed 1) and random (N rays, origins in the box, directions on the
sphere, seed 1). Peers (each optional; a missing one is reported and skipped), called as /work/shared/PEER_APIS.md
measured them: Open3D's RaycastingScene (Embree inside, all threads: cast_rays / test_occlusions), embreex
(Embree 4, one thread: INTERSECT / OCCLUDED), Warp on the CPU device (one thread: mesh_query_ray /
mesh_query_ray_anyhit). Each peer's answers are compared with boxwood's before it is timed: hit/miss agreement on
at least 99.9% of rays and the 99.9th percentile of the relative t difference below 1e-3 (rays through shared
edges may legitimately differ); a row that fails prints "disagrees" and no ratio. Each figure is the median of
--repeats; the ratio is boxwood's Mrays/s over the peer's at the same thread count. Build times are not included.
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

import numpy as np

import boxwood
from boxwood import scene, workloads


def _time(fn, repeats):
    fn()  # warm-up (lazy builds, JIT)
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return statistics.median(out)


def peers(V, F):
    """name -> (threads or None for all, closest(o, d, threads) -> (t, prim), anyhit(o, d, threads) -> bool), or why not."""
    out = {}
    try:
        import open3d as o3d

        rs = o3d.t.geometry.RaycastingScene()
        rs.add_triangles(o3d.core.Tensor(V), o3d.core.Tensor(F.astype(np.uint32)))

        def o3d_rays(o, d):
            return o3d.core.Tensor(np.ascontiguousarray(np.concatenate([o, d], 1), np.float32))

        def o3d_cast(o, d, threads):
            r = rs.cast_rays(o3d_rays(o, d), nthreads=threads)
            t = r["t_hit"].numpy()
            prim = r["primitive_ids"].numpy().astype(np.int64)
            prim[~np.isfinite(t)] = -1
            return t, prim

        def o3d_occluded(o, d, threads):
            return rs.test_occlusions(o3d_rays(o, d), nthreads=threads).numpy().astype(bool)

        out["open3d RaycastingScene"] = (None, o3d_cast, o3d_occluded)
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

        def embree_occluded(o, d, threads):
            return np.asarray(es.run(o, d, query="OCCLUDED")) != -1

        out["embreex"] = (1, embree_cast, embree_occluded)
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

        @wp.kernel
        def anyhit(mesh_id: wp.uint64, o: wp.array(dtype=wp.vec3), d: wp.array(dtype=wp.vec3),
                   hit: wp.array(dtype=int)):
            i = wp.tid()
            hit[i] = 0
            if wp.mesh_query_ray_anyhit(mesh_id, o[i], d[i], 1.0e30):
                hit[i] = 1

        def warp_cast(o, d, threads):
            n = len(o)
            t = wp.empty(n, dtype=float, device="cpu")
            face = wp.empty(n, dtype=int, device="cpu")
            wp.launch(cast, dim=n, inputs=[mesh.id, wp.array(o, dtype=wp.vec3, device="cpu"),
                                           wp.array(d, dtype=wp.vec3, device="cpu"), t, face], device="cpu")
            return t.numpy(), face.numpy().astype(np.int64)

        def warp_occluded(o, d, threads):
            hit = wp.empty(len(o), dtype=int, device="cpu")
            wp.launch(anyhit, dim=len(o), inputs=[mesh.id, wp.array(o, dtype=wp.vec3, device="cpu"),
                                                 wp.array(d, dtype=wp.vec3, device="cpu"), hit], device="cpu")
            return hit.numpy() != 0

        out["warp (cpu)"] = (1, warp_cast, warp_occluded)
    except ImportError as error:
        out["warp (cpu)"] = f"not installed ({error})"
    return out


def workload_rays(V, F, bvh, width, height, random_n):
    lo, hi = workloads.bounds(V)
    o, d = workloads.camera_rays(lo, hi, width, height)
    hits = bvh.intersect(o, d)
    do, dd, _ = workloads.diffuse_rays(V, F, o, d, hits)
    ro, rd = workloads.random_rays(lo, hi, random_n)
    return {"camera": (o, d), "diffuse": (do, dd), "random": (ro, rd)}


def agreement(ref, t, prim):
    """(fraction of rays with the same hit/miss, 99.9th percentile of |dt|/t where both hit)."""
    hit = prim >= 0
    agree = float(np.mean(hit == ref.hit))
    both = hit & ref.hit
    rel = float(np.quantile(np.abs(t[both] - ref.t[both]) / np.maximum(ref.t[both], 1e-30), 0.999)) if both.any() else 0.0
    return agree, rel


def bench_mesh(name, V, F, args):
    V = np.ascontiguousarray(V, np.float32)
    F = np.ascontiguousarray(F, np.int32)
    bvh = boxwood.BVH(V, F)
    sets = workload_rays(V, F, bvh, args.width, args.height, args.random)
    peer_fns = peers(V, F)
    all_threads = boxwood.get_num_threads()
    rows = []
    for wname, (o, d) in sets.items():
        ref = bvh.intersect(o, d)
        ref_occ = np.asarray(bvh.occluded(o, d))
        base = {}
        for threads in sorted({1, all_threads}):
            base[threads] = (_time(lambda: bvh.intersect(o, d, threads=threads), args.repeats),
                             _time(lambda: bvh.occluded(o, d, threads=threads), args.repeats))
            rows.append((name, len(F), wname, len(o), "boxwood", threads, "-", len(o) / base[threads][0] / 1e6, 1.0,
                         len(o) / base[threads][1] / 1e6, 1.0))
        for pname, peer in peer_fns.items():
            if isinstance(peer, str):
                continue
            fixed, cast, occ = peer
            threads = fixed or all_threads
            t, prim = cast(o, d, threads)
            agree, rel = agreement(ref, t, prim)
            occ_agree = float(np.mean(occ(o, d, threads) == ref_occ))
            ok = agree >= 0.999 and rel <= 1e-3 and occ_agree >= 0.999
            check = f"{agree:.5f}/{occ_agree:.5f}" if ok else f"disagrees ({agree:.5f}, {rel:.1e}, {occ_agree:.5f})"
            s_cast = _time(lambda: cast(o, d, threads), args.repeats)
            s_occ = _time(lambda: occ(o, d, threads), args.repeats)
            b = base.get(threads, base[max(base)])
            rows.append((name, len(F), wname, len(o), pname, threads, check, len(o) / s_cast / 1e6,
                         s_cast / b[0] if ok else float("nan"), len(o) / s_occ / 1e6, s_occ / b[1] if ok else float("nan")))
    missing = [f"{p}: {why}" for p, why in peer_fns.items() if isinstance(why, str)]
    return rows, missing


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("meshes", nargs="*", help="mesh files (default: the embedded default scene)")
    p.add_argument("--width", type=int, default=1024)
    p.add_argument("--height", type=int, default=1024)
    p.add_argument("--random", type=int, default=2**20, help="rays in the random workload")
    p.add_argument("--repeats", type=int, default=3)
    args = p.parse_args(argv)
    from boxwood import meshio

    meshes = [(os.path.basename(m), *meshio.load_mesh(m)) for m in args.meshes] or [("default scene", *scene.default_scene())]
    print(f"boxwood {boxwood.__version__}, {boxwood.get_num_threads()} threads; median of {args.repeats}; "
          "ratio = boxwood Mrays/s / peer Mrays/s at the same thread count")
    print()
    print("| mesh | tris | workload | rays | library | threads | agree (closest/any) | closest Mrays/s | boxwood x | "
          "any-hit Mrays/s | boxwood x |")
    print("|---|---:|---|---:|---|---:|---|---:|---:|---:|---:|")
    missing = set()
    for name, V, F in meshes:
        rows, miss = bench_mesh(name, V, F, args)
        missing.update(miss)
        for r in rows:
            print(f"| {r[0]} | {r[1]:,} | {r[2]} | {r[3]:,} | {r[4]} | {r[5]} | {r[6]} | {r[7]:.2f} | {r[8]:.2f} | "
                  f"{r[9]:.2f} | {r[10]:.2f} |", flush=True)
    for m in sorted(missing):
        print(f"skipped {m}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
