"""Two-level scenes at scale (issue 6's target): a Scene of many instances of the shared meshes, its TLAS build
time, and its diffuse-ray rate beside that of its largest mesh traced alone.

    .venv/bin/python bench/scene_bench.py [--instances 1000] [--meshes dragon,turbineblade,lucy,armadillo,bunny]
                                          [--width 1024] [--repeats 5] [--markdown FILE]

The instances fill a cubic grid of unit cells (x fastest, meshes taken in turn), each mesh scaled so that its
box diagonal is 0.9 of a cell (times a random 0.7-1.0), turned by a random angle about +y and centred in its
cell (seed 0). Rays are the protocol's (../shared/BENCHMARK_PROTOCOL.md): a camera framing the scene's
world box, then one cosine-weighted diffuse ray from each camera hit about the world-space normal of the hit
triangle, offset by 1e-4 of the scene's diagonal; the largest mesh alone gets its own camera and diffuse rays
the same way. Before anything is timed, a sample of the scene's diffuse hits is checked against tracing every
instance on its own (the ray carried into the instance's frame by the inverse transform, the nearest hit
kept): t within 1e-4 relative, and the same instance and triangle on all but 0.5% of the hits (near ties: the
oracle transforms rays in float64, the scene in float32).

Timed (median of --repeats): commit() (the TLAS build over the instances' world boxes) on 1 thread and on all,
and scene.intersect / bvh.intersect of the diffuse rays on 1 thread and on all.
"""
from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

import boxwood
from boxwood import workloads
from boxwood.meshio import load_mesh

SCENES = Path(__file__).resolve().parents[1].parent / "shared" / "scenes"


def median_time(f, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        f()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def placements(count: int, meshes: list[tuple[np.ndarray, np.ndarray]], seed: int = 0):
    """(mesh index, 3x4 transform) per instance: a cubic grid of unit cells, meshes in turn."""
    rng = np.random.default_rng(seed)
    side = int(np.ceil(count ** (1 / 3) - 1e-9))
    out = []
    for i in range(count):
        m = i % len(meshes)
        v = meshes[m][0]
        lo, hi = v.min(axis=0), v.max(axis=0)
        scale = 0.9 / np.linalg.norm(hi - lo) * rng.uniform(0.7, 1.0)
        angle = rng.uniform(0, 2 * np.pi)
        c, s = np.cos(angle), np.sin(angle)
        rot = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]) * scale
        cell = np.array([i % side, (i // side) % side, i // (side * side)]) + 0.5
        t = cell - rot @ ((lo + hi) / 2)  # the mesh's box centre at the cell's centre
        out.append((m, np.hstack([rot, t[:, None]])))
    return out


def world_box(meshes, placed):
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    for m, x in placed:
        v = meshes[m][0] @ x[:, :3].T + x[:, 3]
        lo, hi = np.minimum(lo, v.min(axis=0)), np.maximum(hi, v.max(axis=0))
    return lo, hi


def scene_diffuse(meshes, placed, origins, directions, hits, epsilon, seed=1):
    """The protocol's diffuse rays from the scene's camera hits (world-space normals of the hit triangles)."""
    index = np.flatnonzero(np.asarray(hits.prim_id) >= 0)
    inst = np.asarray(hits.instance_id)[index]
    prim = np.asarray(hits.prim_id)[index]
    o = np.asarray(origins, np.float64)[index]
    d = np.asarray(directions, np.float64)[index]
    points = o + np.asarray(hits.t, np.float64)[index, None] * d
    tri = np.empty((len(index), 3, 3))
    for k, (m, x) in enumerate(placed):
        sel = np.flatnonzero(inst == k)
        if len(sel) == 0:
            continue
        v, f = meshes[m]
        tri[sel] = v[f[prim[sel]]].astype(np.float64) @ x[:, :3].T + x[:, 3]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(n, axis=1, keepdims=True)
    n = np.where(length > 0, n / np.where(length > 0, length, 1), -d)
    n *= np.where(np.einsum("ij,ij->i", n, d) > 0, -1.0, 1.0)[:, None]
    dirs = workloads.cosine_directions(n, np.random.default_rng(seed))
    return (points + epsilon * n).astype(np.float32), dirs.astype(np.float32)


def check_scene(scene, bvhs, meshes, placed, origins, directions, sample: int = 2000) -> str:
    """The scene's hits on a sample of rays against each instance traced alone (nearest kept)."""
    rng = np.random.default_rng(3)
    pick = rng.choice(len(origins), size=min(sample, len(origins)), replace=False)
    o, d = origins[pick].astype(np.float64), directions[pick].astype(np.float64)
    got = scene.intersect(o.astype(np.float32), d.astype(np.float32))
    best_t = np.full(len(pick), np.inf)
    best_inst = np.full(len(pick), -1)
    best_prim = np.full(len(pick), -1)
    for k, (m, x) in enumerate(placed):
        inv = np.linalg.inv(np.vstack([x, [0, 0, 0, 1]]))
        oo = o @ inv[:3, :3].T + inv[:3, 3]
        dd = d @ inv[:3, :3].T
        h = bvhs[m].intersect(oo.astype(np.float32), dd.astype(np.float32))
        t = np.asarray(h.t, np.float64)
        better = t < best_t
        best_t[better], best_inst[better], best_prim[better] = t[better], k, np.asarray(h.prim_id)[better]
    gt = np.asarray(got.t, np.float64)
    hit = np.isfinite(best_t)
    if not np.array_equal(np.isfinite(gt), hit):
        raise SystemExit(f"scene and per-instance tracing disagree on hit/miss for {int((np.isfinite(gt) != hit).sum())} rays")
    same = (np.asarray(got.instance_id)[hit] == best_inst[hit]) & (np.asarray(got.prim_id)[hit] == best_prim[hit])
    close = np.abs(gt[hit] - best_t[hit]) <= 1e-4 * np.maximum(1.0, best_t[hit])
    # The oracle carries each ray into the instance's frame in float64 and the scene in float32, so the two
    # see slightly different rays: a different triangle at a t within 1e-4 (a neighbour across an edge, or a
    # near-coincident one) is counted as a near tie; more than 0.5% of the hits of them fails.
    bad = ~close
    if (~same).sum() > 0.005 * max(1, hit.sum()):
        bad = bad | ~same
    if bad.any():
        k = np.flatnonzero(hit)[np.flatnonzero(bad)]
        detail = "; ".join(f"ray {int(pick[i])}: scene (instance {int(got.instance_id[i])}, prim {int(got.prim_id[i])}, "
                           f"t {gt[i]:.9g}), alone (instance {int(best_inst[i])}, prim {int(best_prim[i])}, t {best_t[i]:.9g})"
                           for i in k[:5])
        raise SystemExit(f"scene disagrees with per-instance tracing on {int(bad.sum())} of {len(pick)} rays: {detail}")
    return f"{len(pick)} rays checked against per-instance tracing ({int(hit.sum())} hits, t within 1e-4; {int((~same).sum())} near ties on another triangle)"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--instances", type=int, default=1000)
    ap.add_argument("--meshes", default="dragon,turbineblade,lucy,armadillo,bunny")
    ap.add_argument("--width", type=int, default=1024, help="camera image side (the protocol's is 1024)")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--markdown", help="also write the table here")
    args = ap.parse_args()

    names = args.meshes.split(",")
    meshes, bvhs = [], []
    for name in names:
        path = SCENES / f"{name}.ply"
        if not path.exists():
            raise SystemExit(f"missing scene {path}")
        v, f = load_mesh(path)
        meshes.append((np.asarray(v, np.float32), np.asarray(f, np.int64)))
        bvhs.append(boxwood.BVH(v, f))
    placed = placements(args.instances, meshes)
    scene = boxwood.Scene()
    for m, x in placed:
        scene.add(bvhs[m], x)
    scene.commit()
    instanced = sum(len(meshes[m][1]) for m, _ in placed)

    lo, hi = world_box(meshes, placed)
    co, cd = workloads.camera_rays(lo, hi, args.width, args.width)
    camera_hits = scene.intersect(co, cd)
    do, dd = scene_diffuse(meshes, placed, co, cd, camera_hits, workloads.offset_epsilon(lo, hi))
    check = check_scene(scene, bvhs, meshes, placed, do, dd)

    largest = max(range(len(meshes)), key=lambda m: len(meshes[m][1]))
    v, f = meshes[largest]
    mlo, mhi = workloads.bounds(v)
    mo, md = workloads.camera_rays(mlo, mhi, args.width, args.width)
    mh = bvhs[largest].intersect(mo, md)
    ro, rd, _ = workloads.diffuse_rays(v, f, mo, md, mh)

    threads = os.cpu_count() or 1
    rows = []
    for th in (1, threads):
        commit_ms = median_time(lambda: scene.commit(threads=th), max(11, args.repeats)) * 1e3
        scene_s = median_time(lambda: scene.intersect(do, dd, threads=th), args.repeats)
        mesh_s = median_time(lambda: bvhs[largest].intersect(ro, rd, threads=th), args.repeats)
        rows.append((th, commit_ms, len(do) / scene_s * 1e-6, len(ro) / mesh_s * 1e-6))

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            cpu = next(line.split(":", 1)[1].strip() for line in fh if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    head = (f"`bench/scene_bench.py --instances {args.instances} --meshes {args.meshes} --width {args.width} "
            f"--repeats {args.repeats}` ({time.strftime('%Y-%m-%d %H:%M')}, {cpu}, {threads} threads): "
            f"{args.instances} instances, {instanced:,} instanced triangles, {len(meshes)} BLAS; {check}. "
            f"Diffuse rays: {len(do):,} on the scene, {len(ro):,} on {names[largest]} alone.")
    lines = [head, "", "| threads | TLAS build (commit) ms | scene diffuse Mrays/s | "
             f"{names[largest]} alone diffuse Mrays/s | scene / {names[largest]} |", "|---:|---:|---:|---:|---:|"]
    for th, commit_ms, s, m in rows:
        lines.append(f"| {th} | {commit_ms:.3f} | {s:.2f} | {m:.2f} | {s / m:.2f} |")
    text = "\n".join(lines)
    print(text)
    if args.markdown:
        Path(args.markdown).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
