"""boxwood's geometry queries beside the Python peers (Open3D, Warp, libigl, trimesh, python-fcl), checked to agree.

    .venv/bin/python bench/query_peers.py [--meshes NAME ... | --all] [--points N] [--repeats R] [--skip-slow]
                                          [--markdown out.md]

Workload: the protocol's points (../shared/BENCHMARK_PROTOCOL.md, boxwood.workloads.query_points): 2^20 points
uniform in the bounding box enlarged 1.2x about its centre, seed 2 (--points N takes the first N of a draw of N).
Queries and peers (each optional: one that does not import is reported and skipped), called as
/work/shared/PEER_APIS.md measured them:

- closest point: Open3D RaycastingScene.compute_closest_points (nthreads 1 and all), Warp mesh_query_point_no_sign
  in a CPU kernel (one thread), libigl AABB.squared_distance (point_mesh_squared_distance without rebuilding its
  tree on every call; its own threads, "all"), trimesh mesh.nearest.on_surface (one thread, pure Python/rtree:
  timed on the first --slow-points points only).
- signed distance: boxwood sign="winding" and "pseudonormal" against Open3D compute_signed_distance (ray parity,
  nsamples=1), libigl signed_distance with its default sign type (winding number; it rebuilds its trees on every
  call and is slow: timed on the first --igl-sdf-points points; its value is (1 - 2w) times the distance, so the
  sign of it and the distance to its closest point are compared), Warp mesh_query_point_sign_normal and
  _sign_winding_number.
  Open3D's rows are repeated beside boxwood's sign="parity" with one ray (Open3D's own method) and, on closed
  meshes, beside sign="pseudonormal" (exact there), so each sign method has its ratio.
- inside: boxwood contains (winding) against Open3D compute_occupancy, on closed meshes only.
- mesh-mesh collision and distance against python-fcl (OBBRSS, one thread): a mesh and its copy rotated 0.5 rad
  about the z axis through its box centre and shifted along x by --shifts fractions of the box diagonal; all
  intersecting triangle pairs (fcl CollisionRequest(num_max_contacts=huge, enable_contact=True)) and the minimum
  distance (fcl DistanceRequest).

Agreement before timing (the protocol's): every distance within 1e-5 of the box diagonal of boxwood's, and where a
peer names a triangle, that triangle's distance to the point (computed here in float64, Ericson's region test) also
within it; signs compared on closed meshes only (MANIFEST.tsv's column), on at least 99.9% of the points farther than
that tolerance from the surface; occupancy on 99.9%; collision pair sets identical (up to 0.1% of the pairs, for
touching triangles) and the minimum distance within the tolerance. A peer that fails is printed as "disagrees" with
the worst points checked against a brute-force oracle, and is not timed. Each figure is the median of --repeats
after one untimed call (the agreement check); "boxwood x" is boxwood's queries/s over the peer's at the same
thread count (a peer without a thread control is compared with boxwood on all threads, "all"; a one-thread peer
with boxwood on one thread). Conversions of the points to the peer's input type and of its output to NumPy are
timed; building the trees (boxwood's, the peers') is not, except where said.
"""
from __future__ import annotations

import argparse
import csv
import datetime
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

import boxwood
from boxwood import meshio, workloads

DEFAULT_MESHES = ["bunny", "armadillo", "dragon", "sponza_crytek"]
COLLIDE_MESHES = ["bunny", "armadillo"]
SCENES = Path(os.environ.get("BOXWOOD_SCENES", Path(__file__).resolve().parents[2] / "shared" / "scenes"))
TOLERANCE = 1e-5  # of the bounding-box diagonal (protocol)
AGREE_FRACTION = 0.999  # signs and occupancy


# --- mesh pairs (python-fcl) ----------------------------------------------------------------------------------------


def fcl_model(fcl, V: np.ndarray, F: np.ndarray):
    """python-fcl's BVHModel (OBBRSS) of a mesh, in float64 and int64 as it takes them."""
    model = fcl.BVHModel()
    model.beginModel(len(V), len(F))
    model.addSubModel(V.astype(np.float64), F.astype(np.int64))
    model.endModel()
    return model


def copy_placement(centre: np.ndarray, diagonal: float, shift: float) -> tuple[np.ndarray, np.ndarray]:
    """(R, t) placing a mesh's copy: rotated 0.5 rad about z through the box centre, shifted along x by `shift`
    box diagonals."""
    c, s = np.cos(0.5), np.sin(0.5)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return R, centre - R @ centre + np.array([shift * diagonal, 0.0, 0.0])


# --- oracle ---------------------------------------------------------------------------------------------------------


def point_triangle_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Distance from each point p[i] to triangle (a[i], b[i], c[i]), float64 (n,).

    The Voronoi-region test of Ericson, Real-Time Collision Detection (2005), 5.1.5, vectorised: the first region
    that holds wins, as in its early returns. A zero-area triangle falls back to its three edges as segments.
    """
    p, a, b, c = (np.asarray(x, np.float64) for x in (p, a, b, c))
    dot = lambda x, y: np.einsum("ij,ij->i", x, y)  # noqa: E731
    ab, ac, ap, bp, cp = b - a, c - a, p - a, p - b, p - c
    d1, d2, d3, d4, d5, d6 = dot(ab, ap), dot(ac, ap), dot(ab, bp), dot(ac, bp), dot(ab, cp), dot(ac, cp)
    vc, vb, va = d1 * d4 - d3 * d2, d5 * d2 - d1 * d6, d3 * d6 - d5 * d4
    with np.errstate(divide="ignore", invalid="ignore"):
        on_ab = a + (d1 / (d1 - d3))[:, None] * ab
        on_ac = a + (d2 / (d2 - d6))[:, None] * ac
        on_bc = b + ((d4 - d3) / ((d4 - d3) + (d5 - d6)))[:, None] * (c - b)
        denom = 1.0 / (va + vb + vc)
        inside = a + (vb * denom)[:, None] * ab + (vc * denom)[:, None] * ac
    regions = [
        (d1 <= 0) & (d2 <= 0),
        (d3 >= 0) & (d4 <= d3),
        (vc <= 0) & (d1 >= 0) & (d3 <= 0),
        (d6 >= 0) & (d5 <= d6),
        (vb <= 0) & (d2 >= 0) & (d6 <= 0),
        (va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0),
    ]
    choice = np.select([r[:, None] for r in regions], [a, b, on_ab, c, on_ac, on_bc], inside)
    dist = np.linalg.norm(p - choice, axis=1)
    bad = ~np.isfinite(dist)
    if bad.any():
        pb, ab_, bb, cb = p[bad], a[bad], b[bad], c[bad]
        dist[bad] = np.min([_segment_distance(pb, x, y) for x, y in ((ab_, bb), (bb, cb), (cb, ab_))], axis=0)
    return dist


def _segment_distance(p, a, b):
    ab = b - a
    length2 = np.einsum("ij,ij->i", ab, ab)
    t = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.where(length2 > 0, length2, 1.0), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[:, None] * ab), axis=1)


def brute_distance(point, V, F) -> float:
    """Distance from one point to the mesh by testing every triangle."""
    n = len(F)
    return float(point_triangle_distance(np.broadcast_to(point, (n, 3)), V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]).min())


# --- peers ----------------------------------------------------------------------------------------------------------
# Each setup returns {query: (threads, fn)} where threads is "ctl" (fn(points, threads) honours 1 and all), 1 (one
# thread whatever is asked) or "all" (its own threads, no control); or a string saying why the peer is absent.


def open3d_peer(V, F):
    try:
        import open3d as o3d
    except ImportError as error:
        return f"not installed ({error})"
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(V), o3d.core.Tensor(F.astype(np.uint32)))

    def closest(P, threads):
        r = scene.compute_closest_points(o3d.core.Tensor(P), nthreads=threads)
        return np.linalg.norm(r["points"].numpy() - P, axis=1), r["primitive_ids"].numpy().astype(np.int64)

    def signed(P, threads):
        return scene.compute_signed_distance(o3d.core.Tensor(P), nthreads=threads).numpy()

    def occupancy(P, threads):
        return scene.compute_occupancy(o3d.core.Tensor(P), nthreads=threads).numpy() > 0.5

    return {"closest": ("ctl", closest), "signed": ("ctl", signed), "inside": ("ctl", occupancy)}


def warp_peer(V, F):
    try:
        import warp as wp
    except ImportError as error:
        return f"not installed ({error})"
    wp.config.quiet = True
    wp.init()
    mesh = wp.Mesh(points=wp.array(V, dtype=wp.vec3, device="cpu"),
                   indices=wp.array(F.ravel(), dtype=wp.int32, device="cpu"), support_winding_number=True)

    @wp.kernel
    def closest_kernel(mesh_id: wp.uint64, p: wp.array(dtype=wp.vec3), d: wp.array(dtype=float),
                       face: wp.array(dtype=int)):
        i = wp.tid()
        q = wp.mesh_query_point_no_sign(mesh_id, p[i], 1.0e30)
        if q.result:
            d[i] = wp.length(wp.mesh_eval_position(mesh_id, q.face, q.u, q.v) - p[i])
            face[i] = q.face
        else:
            d[i] = wp.inf
            face[i] = -1

    @wp.kernel
    def normal_kernel(mesh_id: wp.uint64, p: wp.array(dtype=wp.vec3), d: wp.array(dtype=float)):
        i = wp.tid()
        q = wp.mesh_query_point_sign_normal(mesh_id, p[i], 1.0e30)
        d[i] = wp.length(wp.mesh_eval_position(mesh_id, q.face, q.u, q.v) - p[i]) * q.sign

    @wp.kernel
    def winding_kernel(mesh_id: wp.uint64, p: wp.array(dtype=wp.vec3), d: wp.array(dtype=float)):
        i = wp.tid()
        q = wp.mesh_query_point_sign_winding_number(mesh_id, p[i], 1.0e30)  # accuracy 2, threshold 0.5
        d[i] = wp.length(wp.mesh_eval_position(mesh_id, q.face, q.u, q.v) - p[i]) * q.sign

    def closest(P, threads):
        d = wp.empty(len(P), dtype=float, device="cpu")
        face = wp.empty(len(P), dtype=int, device="cpu")
        wp.launch(closest_kernel, dim=len(P), inputs=[mesh.id, wp.array(P, dtype=wp.vec3, device="cpu"), d, face],
                  device="cpu")
        return d.numpy(), face.numpy().astype(np.int64)

    def signed_with(kernel):
        def signed(P, threads):
            d = wp.empty(len(P), dtype=float, device="cpu")
            wp.launch(kernel, dim=len(P), inputs=[mesh.id, wp.array(P, dtype=wp.vec3, device="cpu"), d], device="cpu")
            return d.numpy()
        return signed

    return {"closest": (1, closest), "signed normal": (1, signed_with(normal_kernel)),
            "signed winding": (1, signed_with(winding_kernel))}


def libigl_peer(V, F):
    try:
        import igl
    except ImportError as error:
        return f"not installed ({error})"
    Vd, Fd = V.astype(np.float64), F.astype(np.int64)
    tree = igl.AABB()
    tree.init(Vd, Fd)

    def closest(P, threads):
        squared, prim, _ = tree.squared_distance(Vd, Fd, P.astype(np.float64))
        return np.sqrt(squared), prim

    def signed(P, threads):
        # With a winding-number sign libigl returns (1 - 2 w) |p - c|, not a distance, where the mesh is open
        # (w fractional): take its sign and the distance to its closest point c.
        Pd = P.astype(np.float64)
        S, _, C, _ = igl.signed_distance(Pd, Vd, Fd)
        return np.where(S < 0, -1.0, 1.0) * np.linalg.norm(C - Pd, axis=1)

    return {"closest": ("all", closest), "signed": ("all", signed)}


def trimesh_peer(V, F):
    try:
        import trimesh
        import rtree  # noqa: F401  (mesh.nearest needs its triangle tree)
    except ImportError as error:
        return f"not installed ({error})"
    mesh = trimesh.Trimesh(V.astype(np.float64), F, process=False)
    mesh.triangles_tree  # build it now: boxwood's build is not timed either

    def closest(P, threads):
        _, distance, prim = mesh.nearest.on_surface(P.astype(np.float64))
        return distance, np.asarray(prim, np.int64)

    return {"closest": (1, closest)}


# --- measuring ------------------------------------------------------------------------------------------------------


def median_time(fn, repeats):
    """Median wall time of `repeats` calls; the caller has made one untimed call already."""
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return statistics.median(out)


def load_manifest():
    with open(SCENES / "MANIFEST.tsv", newline="") as f:
        rows = list(csv.reader(f, delimiter="\t"))
    closed = next(i for i, h in enumerate(rows[0]) if h.startswith("closed"))
    return {r[0]: (SCENES / r[1], r[closed].strip() == "yes") for r in rows[1:] if r}


def check_distances(ref, d, prim, P, V, F, tol):
    """(ok, text): |d - ref| within tol, and the named triangles at distance ref within tol."""
    err = np.abs(np.asarray(d, np.float64) - ref)
    worst = float(np.nanmax(np.where(np.isfinite(err), err, np.inf)))
    text = f"max diff {worst / tol * TOLERANCE:.1e}"
    ok = worst <= tol
    if prim is not None:
        valid = (prim >= 0) & (prim < len(F))
        tri = F[np.where(valid, prim, 0)]
        prim_err = np.abs(point_triangle_distance(P, V[tri[:, 0]], V[tri[:, 1]], V[tri[:, 2]]) - ref)
        prim_bad = int(np.sum(~valid | ~(prim_err <= tol)))
        ok = ok and prim_bad == 0
        text += ", ids ok" if prim_bad == 0 else f", {prim_bad} wrong ids"
    if not ok:
        worst_points = np.argsort(-np.where(np.isfinite(err), err, np.inf))[:5]
        sides = sum(abs(brute_distance(P[i], V, F) - ref[i]) <= tol for i in worst_points)
        text = f"disagrees ({text}; brute force agrees with boxwood at {sides}/{len(worst_points)} worst points)"
    return ok, text


def check_signs(ref, sd, closed, tol):
    """(ok, text) for signed distances: magnitudes within tol; signs on closed meshes away from the surface."""
    worst = float(np.max(np.abs(np.abs(sd) - np.abs(ref))))
    ok = worst <= tol
    text = f"max \\|d\\| diff {worst / tol * TOLERANCE:.1e}"
    if closed:
        away = np.abs(ref) > tol
        same = float(np.mean((sd[away] < 0) == (ref[away] < 0)))
        ok = ok and same >= AGREE_FRACTION
        text += f", sign {100 * same:.3f}%"
    else:
        text += ", open mesh: sign not compared"
    return ok, text if ok else f"disagrees ({text})"


class Table:
    def __init__(self, header, align):
        self.lines = ["| " + " | ".join(header) + " |", "|" + "|".join(align) + "|"]

    def add(self, *cells):
        line = "| " + " | ".join(str(c) for c in cells) + " |"
        self.lines.append(line)
        print(line, flush=True)


def rate(n, seconds):
    return f"{n / seconds / 1e6:.3g}"


def bench_points(name, path, closed, args, table, skipped):
    V, F = meshio.load_mesh(path)
    V = np.ascontiguousarray(V, np.float32)
    F = np.ascontiguousarray(F, np.int32)
    lo, hi = workloads.bounds(V)
    tol = TOLERANCE * float(np.linalg.norm(hi - lo))
    P = workloads.query_points(lo, hi, args.points)
    Vd = V.astype(np.float64)
    t0 = time.perf_counter()
    bvh = boxwood.BVH(V, F)
    build_ms = (time.perf_counter() - t0) * 1e3
    all_threads = boxwood.get_num_threads()
    thread_counts = sorted({1, all_threads})
    label = f"{name} ({'closed' if closed else 'open'})"
    tris = f"{len(F):,}"

    setups = {}
    for peer, setup in (("open3d", open3d_peer), ("warp (cpu)", warp_peer), ("libigl", libigl_peer),
                        ("trimesh", trimesh_peer)):
        if args.skip_slow and peer == "trimesh":
            skipped[peer] = "--skip-slow"
            continue
        try:
            got = setup(V, F)
        except Exception as error:  # a peer that crashes on this mesh is reported, not fatal
            got = f"failed on {name}: {type(error).__name__}: {error}"
        if isinstance(got, str):
            skipped[peer] = got
        else:
            setups[peer] = got

    def boxwood_rows(query, run, check_text):
        rates = {}
        for threads in thread_counts:
            run(threads)  # warm-up
            seconds = median_time(lambda: run(threads), args.repeats)
            rates[threads] = len(P) / seconds
            table.add(label, tris, query, f"{len(P):,}", "**boxwood**", threads, check_text, rate(len(P), seconds), "1")
        return rates

    def peer_rows(query, peer, mode, fn, check, base, n):
        """Check the peer on the first n points, then time it; ratios against boxwood's rates `base`."""
        Q = P[:n]
        try:
            ok, text = check(fn(Q, 0 if mode == "ctl" else all_threads), n)
        except Exception as error:  # a peer that crashes is reported and left out, not fatal
            skipped[f"{peer} {query}"] = f"failed on {name}: {type(error).__name__}: {error}"
            return
        subset = f"{n:,} (subset)" if n < len(P) else f"{n:,}"
        if not ok:
            table.add(label, tris, query, subset, peer, "-", text, "-", "-")
            return
        for threads in (thread_counts if mode == "ctl" else [mode]):
            arg = 0 if (mode == "ctl" and threads == all_threads) else (threads if mode == "ctl" else all_threads)
            seconds = median_time(lambda: fn(Q, arg), args.repeats)
            ref_threads = 1 if threads == 1 else all_threads
            ratio = base[ref_threads] / (n / seconds)
            table.add(label, tris, query, subset, peer, threads, text, rate(n, seconds), f"{ratio:.1f}")

    # closest point
    ref = bvh.closest_point(P)
    ref_d = np.asarray(ref.distance, np.float64)
    base = boxwood_rows("closest point", lambda th: bvh.closest_point(P, threads=th), f"build {build_ms:.0f} ms")
    for peer, queries in setups.items():
        if "closest" in queries:
            mode, fn = queries["closest"]
            n = min(len(P), args.slow_points) if peer == "trimesh" else len(P)
            peer_rows("closest point", peer, mode, fn,
                      lambda out, n: check_distances(ref_d[:n], out[0], out[1], P[:n], Vd, F, tol), base, n)

    # signed distance
    ref_w = np.asarray(bvh.signed_distance(P, sign="winding"), np.float64)
    magnitude = float(np.max(np.abs(np.abs(ref_w) - ref_d))) / tol * TOLERANCE
    base_w = boxwood_rows("signed distance (winding)", lambda th: bvh.signed_distance(P, sign="winding", threads=th),
                          f"\\|d\\| vs closest point: max diff {magnitude:.1e}")
    ref_p = np.asarray(bvh.signed_distance(P, sign="pseudonormal"), np.float64)
    ok, text = check_signs(ref_w, ref_p, closed, tol)
    base_p = boxwood_rows("signed distance (pseudonormal)",
                          lambda th: bvh.signed_distance(P, sign="pseudonormal", threads=th), "vs winding: " + text)
    # Open3D's own sign method (one ray, parity), for the like-for-like ratio.
    ref_r = np.asarray(bvh.signed_distance(P, sign="parity", parity_rays=1), np.float64)
    ok, text = check_signs(ref_w, ref_r, closed, tol)
    base_r = boxwood_rows("signed distance (parity, 1 ray)",
                          lambda th: bvh.signed_distance(P, sign="parity", parity_rays=1, threads=th),
                          "vs winding: " + text)
    for peer, queries in setups.items():
        rows = [
            ("signed", "signed distance (winding)", ref_w, base_w),
            ("signed normal", "signed distance (pseudonormal)", ref_p, base_p),
            ("signed winding", "signed distance (winding)", ref_w, base_w),
            # Open3D's ray parity beside boxwood's, and (closed meshes, where the pseudonormal sign is exact) beside
            # boxwood's pseudonormal sign: the same answers as the winding rows', by another method each.
            ("signed", "signed distance (parity, 1 ray)", ref_r, base_r),
        ]
        if closed:
            rows.append(("signed", "signed distance (pseudonormal)", ref_p, base_p))
        for key, query, against, base_s in rows:
            if key not in queries:
                continue
            if peer == "libigl" and args.skip_slow:
                skipped["libigl signed_distance"] = "--skip-slow"
                continue
            mode, fn = queries[key]
            n = min(len(P), args.igl_sdf_points) if peer == "libigl" else len(P)
            what = {"open3d": "open3d (ray parity)", "libigl": "libigl (winding number, rebuilds its trees per call)",
                    "warp (cpu)": f"warp (cpu, {key.removeprefix('signed ')})"}[peer]
            peer_rows(query, what, mode, fn,
                      lambda sd, n, against=against: check_signs(against[:n], np.asarray(sd, np.float64), closed, tol),
                      base_s, n)

    # inside
    if not closed:
        return
    ref_in = np.asarray(bvh.contains(P))
    base_in = boxwood_rows("contains (winding)", lambda th: bvh.contains(P, threads=th),
                           f"{100 * ref_in.mean():.1f}% inside")
    # The like-for-like sign of Open3D's occupancy (one ray, parity), checked against the winding number.
    parity_in = np.asarray(bvh.contains(P, sign="parity", parity_rays=1))
    parity_same = float(np.mean(parity_in == ref_in))
    base_parity = boxwood_rows("contains (parity, 1 ray)",
                               lambda th: bvh.contains(P, sign="parity", parity_rays=1, threads=th),
                               f"same as winding on {100 * parity_same:.3f}%")
    for peer, queries in setups.items():
        if "inside" in queries:
            mode, fn = queries["inside"]

            def check_inside(inside, n):
                same = float(np.mean(inside == ref_in[:n]))
                text = f"same on {100 * same:.3f}%"
                return same >= AGREE_FRACTION, text if same >= AGREE_FRACTION else f"disagrees ({text})"

            peer_rows("contains", "open3d (occupancy)", mode, fn, check_inside, base_in, len(P))
            if parity_same >= AGREE_FRACTION:
                peer_rows("contains (vs boxwood parity)", "open3d (occupancy)", mode, fn, check_inside, base_parity,
                          len(P))


def bench_pairs(name, path, args, table, skipped):
    try:
        import fcl
    except ImportError as error:
        skipped["python-fcl"] = f"not installed ({error})"
        return
    V, F = meshio.load_mesh(path)
    V = np.ascontiguousarray(V, np.float32)
    F = np.ascontiguousarray(F, np.int32)
    lo, hi = workloads.bounds(V)
    diagonal = float(np.linalg.norm(hi - lo))
    tol = TOLERANCE * diagonal
    centre = (lo + hi) / 2
    bvh = boxwood.BVH(V, F)
    model = fcl_model(fcl, V, F)
    fixed = fcl.CollisionObject(model, fcl.Transform())
    thread_counts = sorted({1, boxwood.get_num_threads()})
    tris = f"{len(F):,}"
    for shift in args.shifts:
        R, t = copy_placement(centre, diagonal, shift)
        transform = np.hstack([R, t[:, None]])
        moved = fcl.CollisionObject(model, fcl.Transform(R, t))

        def fcl_collide():
            result = fcl.CollisionResult()
            fcl.collide(fixed, moved, fcl.CollisionRequest(num_max_contacts=10**8, enable_contact=True), result)
            return result

        def fcl_distance():
            result = fcl.DistanceResult()
            fcl.distance(fixed, moved, fcl.DistanceRequest(enable_nearest_points=True), result)
            return result

        where = f"{shift:g}"

        def rows(query, ours, theirs_fn, result, ok, text):
            """boxwood's rows (ours(threads) timed on each thread count, `result` shown), then fcl's when it agrees."""
            times = {}
            for threads in thread_counts:
                ours(threads)  # warm-up
                times[threads] = median_time(lambda: ours(threads), args.repeats)
                table.add(name, tris, where, query, "**boxwood**", threads, result, "-", f"{times[threads] * 1e3:.3f}",
                          "1")
            theirs_result, theirs_value = theirs_fn
            if ok:
                seconds = median_time(theirs_value, args.repeats)
                table.add(name, tris, where, query, "python-fcl", 1, theirs_result, text, f"{seconds * 1e3:.3f}",
                          f"{seconds / times[1]:.1f}")
            else:
                table.add(name, tris, where, query, "python-fcl", 1, theirs_result, f"disagrees ({text})", "-", "-")

        mine = set(map(tuple, boxwood.collide(bvh, bvh, transform=transform).tolist()))
        theirs = set((c.b1, c.b2) for c in fcl_collide().contacts)
        differ = len(mine ^ theirs)
        rows("collide", lambda th: boxwood.collide(bvh, bvh, transform=transform, threads=th),
             (f"{len(theirs):,} pairs", fcl_collide), f"{len(mine):,} pairs",
             differ <= 1e-3 * max(1, len(mine | theirs)),
             "same pairs" if differ == 0 else f"{differ} of {len(mine | theirs)} pairs differ")

        mine_d = boxwood.distance(bvh, bvh, transform=transform).distance
        theirs_d = fcl_distance().min_distance
        rows("distance", lambda th: boxwood.distance(bvh, bvh, transform=transform, threads=th),
             (f"{theirs_d:.6g}", fcl_distance), f"{mine_d:.6g}", abs(theirs_d - mine_d) <= tol,
             f"diff {abs(theirs_d - mine_d) / diagonal:.1e} of diagonal")

def cpu_line() -> str:
    try:
        from boxwood.cli import _cpu_model, _cpu_simd

        return f"{_cpu_model()} ({_cpu_simd()})"
    except ImportError:
        return "unknown CPU"


def versions() -> str:
    from importlib import metadata

    out = []
    for dist in ("open3d-cpu", "open3d", "warp-lang", "libigl", "trimesh", "python-fcl"):
        try:
            out.append(f"{dist} {metadata.version(dist)}")
        except metadata.PackageNotFoundError:
            pass
    return ", ".join(out)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--meshes", nargs="+", default=None, help=f"names from MANIFEST.tsv (default: {DEFAULT_MESHES})")
    p.add_argument("--all", action="store_true", help="every mesh in MANIFEST.tsv")
    p.add_argument("--collide-meshes", nargs="*", default=None,
                   help=f"meshes for collision/distance (default: those of {COLLIDE_MESHES} in --meshes, else bunny)")
    p.add_argument("--shifts", type=float, nargs="+", default=[0.0, 0.05, 0.2, 0.5, 1.0],
                   help="x shifts of the rotated copy, in box diagonals")
    p.add_argument("--points", type=int, default=2**20, help="points in the workload (protocol: 2^20)")
    p.add_argument("--slow-points", type=int, default=2048, help="points for trimesh (pure Python, slow)")
    p.add_argument("--igl-sdf-points", type=int, default=16384, help="points for libigl signed_distance (slow)")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--skip-slow", action="store_true", help="leave out trimesh and libigl signed_distance")
    p.add_argument("--markdown", type=Path, help="also write the tables to this file")
    args = p.parse_args(argv)

    manifest = load_manifest()
    names = list(manifest) if args.all else (args.meshes or DEFAULT_MESHES)
    unknown = [n for n in names if n not in manifest]
    if unknown:
        p.error(f"not in {SCENES / 'MANIFEST.tsv'}: {', '.join(unknown)}")
    collide = args.collide_meshes if args.collide_meshes is not None else (
        [n for n in COLLIDE_MESHES if n in names] or ["bunny"])

    head = [f"`{' '.join(['bench/query_peers.py'] + (argv if argv is not None else sys.argv[1:]))}` "
            f"({datetime.date.today()}): boxwood {boxwood.__version__}, {boxwood.get_num_threads()} threads, "
            f"{cpu_line()}; {versions()}.",
            f"Points: the protocol's points workload, {args.points:,} per mesh; median of {args.repeats}; "
            "Mq/s = million queries per second; boxwood x = boxwood's queries/s over the peer's at the same threads.",
            ""]
    print("\n".join(head), flush=True)
    # the short mesh-pair table first, so that a long run stopped half way has it
    pairs = Table(["mesh", "tris", "shift (diag)", "query", "library", "threads", "result", "agreement", "ms",
                   "boxwood x"], ["---", "---:", "---:", "---", "---", "---:", "---:", "---", "---:", "---:"])
    print("\n".join(pairs.lines), flush=True)
    skipped: dict[str, str] = {}
    if not collide:
        skipped["python-fcl"] = "no --collide-meshes"
    for name in collide:
        bench_pairs(name, manifest[name][0], args, pairs, skipped)
    print()
    points = Table(["mesh", "tris", "query", "points", "library", "threads", "agreement", "Mq/s", "boxwood x"],
                   ["---", "---:", "---", "---:", "---", "---:", "---", "---:", "---:"])
    print("\n".join(points.lines), flush=True)
    for name in names:
        path, closed = manifest[name]
        bench_points(name, path, closed, args, points, skipped)
        if args.markdown:  # what is done so far, in case a long run is stopped
            args.markdown.write_text("\n".join(head + pairs.lines + [""] + points.lines) + "\n")

    ran = sorted({"open3d", "warp (cpu)", "libigl", "trimesh", "python-fcl"} - set(skipped))
    tail = ["", "Peers that ran: " + ", ".join(ran) + "."]
    tail += [f"Skipped {peer}: {why}." for peer, why in sorted(skipped.items())]
    print("\n".join(tail))
    if args.markdown:
        args.markdown.write_text("\n".join(head + pairs.lines + [""] + points.lines + tail) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
