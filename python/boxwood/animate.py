"""`boxwood bench --animate`: moving geometry, frame by frame, under three ways of keeping the BVH up to date.

Sequences (issue 6, item 5):

- ``deform``: a smooth deformation of one mesh (the armadillo by default): a twist about the mesh's long axis
  that grows from nothing to ``TWIST_TURNS`` turns over the sequence, plus a wave travelling along that axis.
- ``explode``: a chaotic one (the dragon by default): the mesh is de-indexed once (each triangle its own three
  vertices) and every triangle moves rigidly away from the centre along its centroid's direction, each at its
  own random speed.
- ``instances``: hundreds of rigid instances of several shared meshes in a :class:`boxwood.Scene`, each moving
  along a smooth random path while it turns.

Strategies for a mesh: ``refit`` (``bvh.refit`` every frame), ``rebuild`` (a new ``boxwood.BVH`` every frame with
the fast preset, the builder ``update()`` itself uses for its full rebuilds, include/boxwood/update/policy.hpp)
and ``policy`` (``bvh.update``, which refits, rebuilds the subtrees that degraded or rebuilds all, by the SAH
cost, given the ray budget's time per frame as ``ray_ms``: the rate measured last, scaled by SAH cost to a tree of
its last build's quality; the thresholds decide until the first measured frame). Refit and policy start from the default builder's tree over frame 0; frames 1..N are timed.
A Scene offers one way to move instances: ``set_transform`` for each, then ``commit()``, which rebuilds the top
level over the instances' world boxes (include/boxwood/scene.hpp has no TLAS refit), so that is its one strategy.

Per frame and strategy: the update's wall time, the SAH cost (``bvh.stats()``), and on every ``ray_every``-th
frame (and the first and last) Mrays/s of closest-hit diffuse rays: the protocol's workload
(``boxwood.workloads``) on that frame's geometry, camera framing that frame's box, at a modest resolution. The
rays and their reference hits come from a fresh fast-preset tree over the frame, so every strategy traces the
same rays and must return the same hits before its time counts; that tree's SAH cost is the frame's
"rebuilt" cost that the others are divided by. Total per frame = update + a fixed ray budget at the rate last
measured.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import statistics
import sys
import time
from dataclasses import dataclass, field

import numpy as np

from . import cli as _cli
from . import meshio, workloads

__all__ = ["Deform", "Explode", "Instances", "SEQUENCES", "STRATEGIES", "add_arguments", "benchmark",
           "default_sequences", "format_report", "generated_mesh", "run_cli"]

SEQUENCES = ("deform", "explode", "instances")
STRATEGIES = ("refit", "rebuild", "policy")
SCENE_STRATEGY = "commit"  # the Scene's one way to move instances: set_transform each, then a TLAS rebuild
REBUILD_QUALITY = "fast"  # UpdatePolicy::Config::rebuild is preset(Quality::fast): LBVH + SAH leaf collapse
ACTIONS = ("refit", "partial", "rebuild")

DEFAULT_MESHES = {"deform": ("armadillo.ply",), "explode": ("dragon.ply",),
                  "instances": ("spot.ply", "teapot.ply", "bunny.ply", "armadillo.ply", "smallpine.ply")}

TWIST_TURNS = 0.5  # twist between the two ends of the long axis at the last frame, in turns
WAVE_AMPLITUDE = 0.04  # of the mesh's length along its long axis
WAVE_COUNT = 2.0  # wavelengths along the long axis
WAVE_CYCLES = 3.0  # periods the wave travels over the sequence
EXPLODE_DISTANCE = (0.25, 1.5)  # how far a triangle flies by the last frame, in half-diagonals (uniform)
ARENA_SPACING = 1.6  # instances are scaled to unit half-diagonal and spread over (spacing * count^(1/3))^3
PATH_AMPLITUDE = (1.0, 3.0)  # per-axis amplitude of an instance's path (uniform)
PATH_CYCLES = (0.5, 1.5)  # periods of an instance's path over the sequence (uniform)
TURNS = (-1.0, 1.0)  # turns an instance makes about its own random axis over the sequence (uniform)
RAY_TIME_CAP = 1.0  # seconds: a strategy whose rays would take longer per run is timed on a subsample
PROBE_STRIDE = 16  # ... of every PROBE_STRIDE-th ray, which is also the warm-up run


def add_arguments(bench: argparse.ArgumentParser) -> None:
    """The options of `boxwood bench --animate` (its MESH, --threads, --repeats and --json are bench's)."""
    group = bench.add_argument_group("animated sequences (--animate)")
    group.add_argument("--animate", action="store_true",
                       help="moving geometry: per-frame update ms, SAH cost, Mrays/s for refit, rebuild and the "
                            "update policy, on a deformation, an explosion and moving instances")
    group.add_argument("--frames", type=_cli._positive, default=100, help="timed frames per sequence (default 100)")
    group.add_argument("--ray-every", type=_cli._positive, default=10, metavar="K",
                       help="measure diffuse Mrays/s every K-th frame, and on the first and last (default 10)")
    group.add_argument("--rays", type=_cli._positive, default=2**16,
                       help="diffuse rays per measured frame, evenly spaced among the protocol's (one per hit "
                            "of the --width x --height camera; default 65536)")
    group.add_argument("--ray-budget", type=_cli._positive, default=10**6,
                       help="rays per frame in the total time per frame (default 1000000)")
    group.add_argument("--instances", type=_cli._positive, default=500,
                       help="instances in the moving-instances sequence (default 500)")
    group.add_argument("--sequences", type=_sequence_list, default=SEQUENCES, metavar="LIST",
                       help=f"comma-separated subset of {','.join(SEQUENCES)} (default all)")


def _sequence_list(text: str) -> tuple[str, ...]:
    names = tuple(dict.fromkeys(n.strip() for n in text.split(",") if n.strip()))
    unknown = [n for n in names if n not in SEQUENCES]
    if unknown or not names:
        raise argparse.ArgumentTypeError(f"expected names from {','.join(SEQUENCES)}, got {text!r}")
    return names


# --- meshes --------------------------------------------------------------------------------------------------------


def generated_mesh(seed: int = 0, rings: int = 24, segments: int = 48) -> tuple[np.ndarray, np.ndarray]:
    """A closed, bumpy, elongated blob (a UV sphere stretched 2.5x along y, with random low-frequency bumps):
    the fallback when no shared mesh is at hand, and the tests' mesh. (V float32, F int32), 2 * segments *
    (rings - 1) triangles wound outwards."""
    rng = np.random.default_rng(seed)
    theta = np.linspace(0, np.pi, rings + 1)[1:-1]  # the rings between the poles
    phi = 2 * np.pi * np.arange(segments) / segments
    th, ph = np.meshgrid(theta, phi, indexing="ij")
    radius = np.ones_like(th)
    for _ in range(4):
        m, n = rng.integers(1, 5, 2)
        radius += 0.08 * np.sin(m * ph + rng.uniform(0, 2 * np.pi)) * np.sin(n * th + rng.uniform(0, 2 * np.pi))
    ring = np.stack([radius * np.sin(th) * np.cos(ph), 2.5 * radius * np.cos(th), radius * np.sin(th) * np.sin(ph)],
                    -1).reshape(-1, 3)
    vertices = np.concatenate([[[0.0, 2.5, 0.0]], ring, [[0.0, -2.5, 0.0]]])
    south = len(vertices) - 1
    index = 1 + np.arange((rings - 1) * segments).reshape(rings - 1, segments)
    following = np.roll(index, -1, axis=1)
    faces = [np.stack([np.zeros(segments, int), following[0], index[0]], -1)]
    a, b, c, d = index[:-1], following[:-1], index[1:], following[1:]
    faces += [np.stack([a, b, c], -1).reshape(-1, 3), np.stack([b, d, c], -1).reshape(-1, 3)]
    faces.append(np.stack([np.full(segments, south), index[-1], following[-1]], -1))
    return (np.ascontiguousarray(vertices, dtype=np.float32),
            np.ascontiguousarray(np.concatenate(faces), dtype=np.int32))


def _scenes_dir() -> str:
    """Where the shared meshes are: $BOXWOOD_SCENES, else ../shared/scenes (the repository's neighbour)."""
    return os.environ.get("BOXWOOD_SCENES", os.path.join("..", "shared", "scenes"))


def _mesh(path: str | None, fallback_seed: int) -> tuple[str, np.ndarray, np.ndarray]:
    if path is None:
        return f"generated blob {fallback_seed}", *generated_mesh(fallback_seed)
    return os.path.basename(path), *meshio.load_mesh(path)


def default_sequences(mesh: str | None = None, instances: int = 500,
                      names: tuple[str, ...] = SEQUENCES) -> dict[str, object]:
    """The sequences `boxwood bench --animate` runs: over `mesh` when given (all three), else over the shared
    meshes (armadillo, dragon, and spot, teapot, bunny, armadillo, smallpine for the instances) where they are,
    else over generated blobs."""
    def meshes(kind: str) -> list[tuple[str, np.ndarray, np.ndarray]]:
        if mesh is not None:
            return [_mesh(mesh, 0)]
        paths = [os.path.join(_scenes_dir(), name) for name in DEFAULT_MESHES[kind]]
        if all(os.path.isfile(p) for p in paths):
            return [_mesh(p, 0) for p in paths]
        return [_mesh(None, seed) for seed in range(len(paths))]  # the shared meshes are not here

    built: dict[str, object] = {}
    for name in names:
        if name == "deform":
            built[name] = Deform(*meshes("deform")[0])
        elif name == "explode":
            built[name] = Explode(*meshes("explode")[0])
        else:
            built[name] = Instances(meshes("instances"), instances)
    return built


# --- sequences -----------------------------------------------------------------------------------------------------


class Deform:
    """A twist about the mesh's long axis (its principal axis through the centroid) growing linearly from 0 to
    ``twist_turns`` turns between the two ends at the last frame, plus a sine wave of constant amplitude that
    travels along the axis, displacing the mesh sideways. Frame 0 (where the tree is built) has no twist and the
    wave at phase 0. Topology is unchanged."""

    kind = "deform"

    def __init__(self, name: str, vertices: np.ndarray, faces: np.ndarray, twist_turns: float = TWIST_TURNS,
                 wave_amplitude: float = WAVE_AMPLITUDE):
        self.name, self.faces = name, np.ascontiguousarray(faces, dtype=np.int32)
        v = np.asarray(vertices, np.float64)
        self._centre = v.mean(axis=0)
        x = v - self._centre
        _, vectors = np.linalg.eigh(x.T @ x)  # eigenvalues ascending: the last vector is the long axis
        self._axes = vectors[:, ::-1].T  # rows: long axis, then the two across it
        self._local = x @ self._axes.T  # (h, a, b)
        h = self._local[:, 0]
        self._length = float(h.max() - h.min()) or 1.0
        self._h01 = (h - h.min()) / self._length
        self.twist_turns, self.wave_amplitude = twist_turns, wave_amplitude
        self.triangles = len(self.faces)
        self.description = (f"twist to {twist_turns:g} turns about the long axis + a travelling wave "
                            f"({wave_amplitude:g} of the length, {WAVE_COUNT:g} wavelengths, {WAVE_CYCLES:g} periods)")

    def vertices(self, s: float) -> np.ndarray:
        """The mesh at time s in [0, 1] (float32 (N, 3))."""
        h, a, b = self._local.T
        angle = 2 * np.pi * self.twist_turns * s * (self._h01 - 0.5)
        cos, sin = np.cos(angle), np.sin(angle)
        wave = self.wave_amplitude * self._length * np.sin(2 * np.pi * (WAVE_COUNT * self._h01 - WAVE_CYCLES * s))
        local = np.stack([h, a * cos - b * sin + wave, a * sin + b * cos], -1)
        return np.ascontiguousarray(self._centre + local @ self._axes, dtype=np.float32)


class Explode:
    """Triangles flying apart: the mesh is de-indexed (each triangle its own three vertices, so that triangles
    can separate), then triangle i moves rigidly by s * d_i * u_i, u_i the unit direction from the box centre
    to its centroid and d_i uniform in ``distance`` half-diagonals (seeded)."""

    kind = "explode"

    def __init__(self, name: str, vertices: np.ndarray, faces: np.ndarray, seed: int = 0,
                 distance: tuple[float, float] = EXPLODE_DISTANCE):
        self.name = name
        self._triangles = np.asarray(vertices, np.float64)[np.asarray(faces)]  # (M, 3, 3)
        m = len(self._triangles)
        self.faces = np.arange(3 * m, dtype=np.int32).reshape(m, 3)
        self.triangles = m
        lo, hi = workloads.bounds(self._triangles)
        rng = np.random.default_rng(seed)
        direction = self._triangles.mean(axis=1) - (lo + hi) / 2
        length = np.linalg.norm(direction, axis=1, keepdims=True)
        random = rng.standard_normal((m, 3))  # for a centroid exactly at the centre: any direction
        direction = np.where(length > 0, direction / np.where(length > 0, length, 1), random / np.linalg.norm(
            random, axis=1, keepdims=True))
        half_diagonal = float(np.linalg.norm(hi - lo) / 2) or 1.0
        self._velocity = direction * (rng.uniform(*distance, m) * half_diagonal)[:, None]
        self.description = (f"de-indexed, each triangle flies {distance[0]:g}..{distance[1]:g} half-diagonals "
                            "outwards from the centre (uniform, seed 0)")

    def vertices(self, s: float) -> np.ndarray:
        moved = self._triangles + s * self._velocity[:, None, :]
        return np.ascontiguousarray(moved.reshape(-1, 3), dtype=np.float32)


class Instances:
    """``count`` rigid instances of the meshes (instance i shows mesh i mod len), each scaled to unit
    half-diagonal about its box centre, turning about its own random axis and moving along a smooth random path
    p(s) = c + A sin(2 pi f s + phase) per axis in an arena of side ARENA_SPACING * count^(1/3)."""

    kind = "instances"

    def __init__(self, meshes: list[tuple[str, np.ndarray, np.ndarray]], count: int, seed: int = 0):
        if not meshes:
            raise ValueError("the instances sequence needs at least one mesh")
        self.meshes = [(n, np.asarray(v, np.float32), np.asarray(f, np.int32)) for n, v, f in meshes]
        names = list(dict.fromkeys(n for n, _, _ in self.meshes))
        self.name = ", ".join(names) if len(names) <= 6 else f"{len(names)} meshes"
        self.count = count
        self.mesh_of = np.arange(count) % len(self.meshes)
        boxes = [workloads.bounds(v) for _, v, _ in self.meshes]
        self._centre = np.array([(lo + hi) / 2 for lo, hi in boxes])[self.mesh_of]
        self._scale = np.array([1 / (float(np.linalg.norm(hi - lo) / 2) or 1.0) for lo, hi in boxes])[self.mesh_of]
        rng = np.random.default_rng(seed)
        self.arena = ARENA_SPACING * count ** (1 / 3)
        self._origin = rng.uniform(-self.arena / 2, self.arena / 2, (count, 3))
        self._amplitude = rng.uniform(*PATH_AMPLITUDE, (count, 3))
        self._cycles = rng.uniform(*PATH_CYCLES, (count, 3))
        self._phase = rng.uniform(0, 2 * np.pi, (count, 3))
        axis = rng.standard_normal((count, 3))
        self._axis = axis / np.linalg.norm(axis, axis=1, keepdims=True)
        self._turns = rng.uniform(*TURNS, count)
        self._angle0 = rng.uniform(0, 2 * np.pi, count)
        self.triangles = int(sum(len(self.meshes[k][2]) for k in self.mesh_of))
        self.description = (f"{count} instances of {len(self.meshes)} meshes on smooth random paths, turning, "
                            f"in a {self.arena:.1f}^3 arena")

    def transforms(self, s: float) -> np.ndarray:
        """(count, 3, 4) object-to-world [M | t] at time s: M = scale * R(axis, angle) (Rodrigues)."""
        angle = self._angle0 + 2 * np.pi * self._turns * s
        k = self._axis
        cross = np.zeros((self.count, 3, 3))
        cross[:, 0, 1], cross[:, 0, 2], cross[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
        cross -= cross.transpose(0, 2, 1)
        rotation = (np.eye(3) + np.sin(angle)[:, None, None] * cross
                    + (1 - np.cos(angle))[:, None, None] * cross @ cross)
        m = rotation * self._scale[:, None, None]
        position = self._origin + self._amplitude * np.sin(2 * np.pi * self._cycles * s + self._phase)
        t = position - np.einsum("kij,kj->ki", m, self._centre)
        return np.concatenate([m, t[:, :, None]], axis=2)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """A box holding every instance at every time (paths are bounded by their amplitudes)."""
        reach = np.abs(self._amplitude).max(axis=0) + 1.0
        return (self._origin.min(axis=0) - reach, self._origin.max(axis=0) + reach)


# --- the benchmark -------------------------------------------------------------------------------------------------


@dataclass
class _Rays:
    """One measured frame's diffuse rays and their reference hits (from a fresh fast-preset tree)."""

    origins: np.ndarray
    directions: np.ndarray
    reference: object
    rebuilt_cost: float | None = None


@dataclass
class _Track:
    """What one strategy did, frame by frame."""

    frames: list[dict] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)


def _ray_frames(frames: int, every: int) -> set[int]:
    return {1, frames} | set(range(every, frames + 1, every))


def _evenly(origins: np.ndarray, directions: np.ndarray, count: int) -> tuple[np.ndarray, np.ndarray]:
    """At most `count` of the rays, evenly spaced in ray (pixel) order so that they cover the whole image."""
    if len(origins) <= count:
        return origins, directions
    pick = np.linspace(0, len(origins) - 1, count).round().astype(np.int64)
    return np.ascontiguousarray(origins[pick]), np.ascontiguousarray(directions[pick])


def _time_rays(trace, origins, directions, repeats: int) -> tuple[object, float, slice]:
    """(first result, median seconds, which rays) of up to `repeats` runs of trace(origins, directions).

    A warm-up run on every PROBE_STRIDE-th ray comes first; where the whole set would take longer than
    RAY_TIME_CAP seconds (a refitted tree of an explosion can be 100x slower than a fresh one), only that
    subsample is timed, and runs stop once they have taken 2 * RAY_TIME_CAP together."""
    probe = slice(None, None, PROBE_STRIDE)
    start = time.perf_counter()
    trace(origins[probe], directions[probe])
    estimate = (time.perf_counter() - start) * PROBE_STRIDE
    rays = slice(None) if estimate <= RAY_TIME_CAP else probe
    runs, first = [], None
    for _ in range(repeats):
        start = time.perf_counter()
        result = trace(origins[rays], directions[rays])
        runs.append(time.perf_counter() - start)
        first = result if first is None else first
        if sum(runs) > 2 * RAY_TIME_CAP:
            break
    return first, statistics.median(runs), rays


def _mesh_rays(vertices, faces, camera_size: tuple[int, int], count: int, threads) -> _Rays:
    """The protocol's diffuse rays on this frame (camera framing the frame's box), `count` of them evenly
    spaced, traced by a fresh fast-preset tree."""
    import boxwood

    tree = boxwood.BVH(vertices, faces, quality=REBUILD_QUALITY, threads=threads)
    camera = workloads.camera_rays(*workloads.bounds(vertices), *camera_size)
    origins, directions, _ = workloads.diffuse_rays(vertices, faces, *camera, tree.intersect(*camera,
                                                                                             threads=threads))
    origins, directions = _evenly(origins, directions, count)
    return _Rays(origins, directions, tree.intersect(origins, directions, threads=threads),
                 float(tree.stats()["sah_cost"]))


def _run_mesh(sequence, frames: int, ray_frames: set[int], camera_size: tuple[int, int], count: int, repeats: int,
              threads, tick, ray_budget: int) -> dict:
    import boxwood

    faces = sequence.faces
    rest = sequence.vertices(0.0)
    trees = {"refit": boxwood.BVH(rest, faces, threads=threads),
             "rebuild": boxwood.BVH(rest, faces, quality=REBUILD_QUALITY, threads=threads),
             "policy": boxwood.BVH(rest, faces, threads=threads)}
    first_cost = {name: float(tree.stats()["sah_cost"]) for name, tree in trees.items()}
    tracks = {name: _Track() for name in STRATEGIES}
    diffuse_counts = []
    policy_ray_ms = None
    for frame in range(1, frames + 1):
        vertices = sequence.vertices(frame / frames)
        rays = _mesh_rays(vertices, faces, camera_size, count, threads) if frame in ray_frames else None
        if rays is not None:
            diffuse_counts.append(len(rays.origins))
        order = STRATEGIES[frame % len(STRATEGIES):] + STRATEGIES[:frame % len(STRATEGIES)]  # no strategy always first
        for name in order:
            record: dict = {"frame": frame}
            start = time.perf_counter()
            if name == "refit":
                trees[name].refit(vertices, threads=threads)
                record["action"] = "refit"
            elif name == "rebuild":
                trees[name] = boxwood.BVH(vertices, faces, quality=REBUILD_QUALITY, threads=threads)
                record["action"] = "rebuild"
            else:
                # The policy weighs the ray budget's time (at the rate measured last, scaled to the quality of
                # its last build) against its rebuild time; None until the first measured frame.
                report = trees[name].update(vertices, ray_ms=policy_ray_ms, threads=threads)
                record["action"] = report["action"]
                record["update_report"] = dict(report)
                record["ray_ms_given"] = policy_ray_ms
            record["update_ms"] = 1e3 * (time.perf_counter() - start)
            record["sah_cost"] = float(trees[name].stats()["sah_cost"])
            if rays is not None:
                tree = trees[name]
                hits, seconds, used = _time_rays(lambda o, d: tree.intersect(o, d, threads=threads),
                                                 rays.origins, rays.directions, repeats)
                problem = _cli._tie_tolerant_disagreement(hits, rays.reference[used])
                if problem:
                    tracks[name].problems.append(f"frame {frame}: {problem.replace('default builder', 'rebuilt tree')}")
                record["rays"] = len(hits)
                record["mrays_per_s"] = len(hits) / seconds / 1e6 if len(hits) else None
                if name == "policy" and record["mrays_per_s"]:
                    reference = report["cost_after"] if report["action"] != "refit" else report["cost_before"]
                    policy_ray_ms = ray_budget / (record["mrays_per_s"] * 1e3) * reference / record["sah_cost"]
                record["rebuilt_sah_cost"] = rays.rebuilt_cost
                record["sah_ratio_to_rebuilt"] = record["sah_cost"] / rays.rebuilt_cost
            tracks[name].frames.append(record)
        tick()
    return {"kind": sequence.kind, "mesh": sequence.name, "triangles": sequence.triangles,
            "vertices": len(rest), "description": sequence.description,
            "diffuse_rays_per_measured_frame": statistics.mean(diffuse_counts) if diffuse_counts else 0,
            "strategies": {name: {"initial_sah_cost": first_cost[name], "frames": tracks[name].frames,
                                  "check": "; ".join(tracks[name].problems) or "ok"} for name in STRATEGIES}}


def _scene_rays(sequence: Instances, transforms: np.ndarray, scene, camera_size: tuple[int, int], count: int,
                threads) -> tuple:
    """The protocol's diffuse rays over the Scene: camera framing the arena, normals of the world-space
    triangles hit (the Scene reports instance and triangle)."""
    lo, hi = sequence.bounds()
    origins, directions = workloads.camera_rays(lo, hi, *camera_size)
    hits = scene.intersect(origins, directions, threads=threads)
    hit = np.flatnonzero(hits.prim_id >= 0)
    instance, prim = hits.instance_id[hit], hits.prim_id[hit]
    local = np.empty((len(hit), 3, 3))
    for k, (_, v, f) in enumerate(sequence.meshes):
        mine = sequence.mesh_of[instance] == k
        local[mine] = v[f[prim[mine]]]
    m = transforms[instance]
    world = np.einsum("kij,kvj->kvi", m[:, :, :3], local) + m[:, None, :, 3]
    # A compact mesh of the triangles hit, in ray order, so that workloads.diffuse_rays applies as it is.
    compact = np.full(len(origins), -1, np.int64)
    compact[hit] = np.arange(len(hit))
    camera_hits = argparse.Namespace(prim_id=compact, t=hits.t)
    faces = np.arange(3 * len(hit)).reshape(-1, 3)
    epsilon = workloads.offset_epsilon(lo, hi)
    new_origins, new_directions, _ = workloads.diffuse_rays(world.reshape(-1, 3), faces, origins, directions,
                                                            camera_hits, epsilon=epsilon)
    return _evenly(new_origins, new_directions, count)


def _run_instances(sequence: Instances, frames: int, ray_frames: set[int], camera_size: tuple[int, int], count: int,
                   repeats: int, threads, tick, ray_budget: int) -> dict:
    import boxwood

    bvhs = [boxwood.BVH(v, f, threads=threads) for _, v, f in sequence.meshes]
    scene = boxwood.Scene()
    transforms = sequence.transforms(0.0)
    ids = [scene.add(bvhs[k], transforms[i]) for i, k in enumerate(sequence.mesh_of)]
    scene.commit(threads=threads)
    track, diffuse_counts = _Track(), []
    for frame in range(1, frames + 1):
        transforms = sequence.transforms(frame / frames)
        start = time.perf_counter()
        for instance, transform in zip(ids, transforms):
            scene.set_transform(instance, transform)
        moved = time.perf_counter()
        scene.commit(threads=threads)
        done = time.perf_counter()
        record = {"frame": frame, "action": "tlas rebuild", "update_ms": 1e3 * (done - start),
                  "set_transform_ms": 1e3 * (moved - start), "commit_ms": 1e3 * (done - moved), "sah_cost": None}
        if frame in ray_frames:
            origins, directions = _scene_rays(sequence, transforms, scene, camera_size, count, threads)
            diffuse_counts.append(len(origins))
            # No second tree to compare with: the timed runs must at least agree with one untimed pass.
            reference = scene.intersect(origins, directions, threads=threads)
            hits, seconds, used = _time_rays(lambda o, d: scene.intersect(o, d, threads=threads),
                                             origins, directions, repeats)
            if not (np.array_equal(hits.prim_id, reference.prim_id[used])
                    and np.array_equal(hits.instance_id, reference.instance_id[used])):
                track.problems.append(f"frame {frame}: timed run disagrees with the first pass")
            record["rays"] = len(hits)
            record["mrays_per_s"] = len(hits) / seconds / 1e6 if len(hits) else None
        track.frames.append(record)
        tick()
    instanced = sequence.triangles
    return {"kind": sequence.kind, "mesh": sequence.name, "triangles": instanced, "instances": sequence.count,
            "blas_triangles": {n: len(f) for n, _, f in sequence.meshes}, "description": sequence.description,
            "diffuse_rays_per_measured_frame": statistics.mean(diffuse_counts) if diffuse_counts else 0,
            "note": "boxwood.Scene offers one way to move instances: set_transform for each, then commit(), which "
                    "rebuilds the TLAS over the instances' world boxes (no TLAS refit, no update policy); the SAH "
                    "cost of a Scene is not exposed",
            "strategies": {SCENE_STRATEGY: {"frames": track.frames, "check": "; ".join(track.problems) or "ok"}}}


def _summarise(strategy: dict, ray_budget: int) -> None:
    """Adds `summary` to a strategy's entry and `total_ms` to each of its frames (update + the ray budget at the
    rate measured last, at this frame or before)."""
    frames = strategy["frames"]
    rate = None
    for record in frames:
        rate = record.get("mrays_per_s") or rate
        record["total_ms"] = record["update_ms"] + ray_budget / (rate * 1e3) if rate else None
    update = [r["update_ms"] for r in frames]
    totals = [r["total_ms"] for r in frames if r["total_ms"] is not None]
    rates = [r["mrays_per_s"] for r in frames if r.get("mrays_per_s")]
    costs = [r["sah_cost"] for r in frames if r["sah_cost"] is not None]
    ratios = [r["sah_ratio_to_rebuilt"] for r in frames if "sah_ratio_to_rebuilt" in r]
    actions: dict[str, int] = {}
    rebuilds: dict[str, int] = {}  # the policy's full rebuilds by builder, and those discarded
    for r in frames:
        actions[r["action"]] = actions.get(r["action"], 0) + 1
        label = _rebuild_label(r)
        if label:
            rebuilds[label] = rebuilds.get(label, 0) + 1
    strategy["summary"] = {
        "update_ms_median": statistics.median(update), "update_ms_max": max(update),
        "update_ms_mean": statistics.mean(update),
        "sah_cost_first": strategy.get("initial_sah_cost"), "sah_cost_last": costs[-1] if costs else None,
        "sah_ratio_to_rebuilt_last": ratios[-1] if ratios else None,
        "mrays_per_s_median": statistics.median(rates) if rates else None,
        "mrays_per_s_last": rates[-1] if rates else None,
        "total_ms_mean": statistics.mean(totals) if totals else None,
        "total_ms_median": statistics.median(totals) if totals else None,
        "actions": actions,
        "rebuilds": rebuilds,
    }


def _verdict(sequences: dict) -> dict:
    """Issue 6's target, as measured: on each of deform and explode the policy's mean total per frame is <= the
    better fixed strategy's, and on at least one it is strictly below both."""
    rows, at_most, strictly = {}, [], []
    for name in ("deform", "explode"):
        entry = sequences.get(name)
        if entry is None:
            continue
        total = {s: entry["strategies"][s]["summary"]["total_ms_mean"] for s in STRATEGIES}
        best_fixed = min(total["refit"], total["rebuild"])
        rows[name] = {"policy_total_ms": total["policy"], "refit_total_ms": total["refit"],
                      "rebuild_total_ms": total["rebuild"], "policy_at_most_best_fixed": total["policy"] <= best_fixed,
                      "policy_below_both": total["policy"] < best_fixed}
        at_most.append(rows[name]["policy_at_most_best_fixed"])
        strictly.append(rows[name]["policy_below_both"])
    met = bool(rows) and all(at_most) and any(strictly)
    return {"sequences": rows, "target_met": met if len(rows) == 2 else None}


def benchmark(sequences: dict[str, object], frames: int = 100, ray_every: int = 10, rays: int = 2**16,
              ray_budget: int = 10**6, repeats: int = 3, threads: int | None = None,
              camera_size: tuple[int, int] = (1024, 1024), progress=None) -> dict:
    """Runs each sequence (from `default_sequences`, or Deform / Explode / Instances built by hand) for
    `frames` timed frames and returns the report (what --json writes). Diffuse rays: from a camera of
    `camera_size` pixels, at most `rays` of them. `progress`: None or a callable invoked once per frame with
    the sequence's name."""
    if min(frames, ray_every, rays, ray_budget, repeats, *camera_size) < 1:
        raise ValueError("frames, ray_every, rays, ray_budget, repeats and the camera size must be at least 1")
    ray_frames = _ray_frames(frames, ray_every)
    results = {}
    for name, sequence in sequences.items():
        tick = (lambda n=name: progress(n)) if progress else (lambda: None)
        run = _run_instances if isinstance(sequence, Instances) else _run_mesh
        entry = run(sequence, frames, ray_frames, tuple(camera_size), rays, repeats, threads, tick, ray_budget)
        for strategy in entry["strategies"].values():
            _summarise(strategy, ray_budget)
        results[name] = entry
    import boxwood

    return {
        "date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
        "cpu": _cli._cpu_model(), "cpu_simd": _cli._cpu_simd(),
        "threads": threads or boxwood.get_num_threads(),
        "frames": frames, "ray_every": ray_every, "ray_frames": sorted(ray_frames),
        "camera": {"width": camera_size[0], "height": camera_size[1]}, "diffuse_rays": rays,
        "ray_budget": ray_budget, "repeats": repeats, "probe_stride": PROBE_STRIDE, "ray_time_cap_s": RAY_TIME_CAP,
        "rebuild_quality": REBUILD_QUALITY, "sequences": results, "target": _verdict(results),
    }


# --- the report ----------------------------------------------------------------------------------------------------


def _ms(value: float | None) -> str:
    if value is None:
        return "-"
    return f"{value:,.0f}" if value >= 1000 else f"{value:.1f}" if value >= 10 else f"{value:.2f}"


def _cost(value: float | None, digits: int = 2) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def _rebuild_label(record: dict) -> str | None:
    """For a policy frame that ran a full rebuild: its builder, "own" or "fast", with " discarded" after it
    when its tree was worse than the refitted one; None otherwise."""
    report = record.get("update_report") or {}
    with_ = report.get("rebuilt_with")
    if with_ is None:
        return None
    return f"{with_} discarded" if report.get("rebuild_discarded") else with_


def _actions(actions: dict[str, int], rebuilds: dict[str, int] | None = None) -> str:
    text = ", ".join(f"{name} {count}" for name, count in actions.items())
    if rebuilds:
        text += " (full: " + ", ".join(f"{name} {count}" for name, count in sorted(rebuilds.items())) + ")"
    return text


def format_report(report: dict, command: str | None = None) -> str:
    """The tables `boxwood bench --animate` prints: one per sequence, then the notes and the summary line."""
    lines = [f"boxwood bench --animate: {report['cpu']} ({report['cpu_simd']}), {report['threads']} threads, "
             f"{report['date']}"]
    if command:
        lines.append(f"command: `{command}`")
    headers = ["strategy", "update ms median", "update ms max", "SAH frame 0", "SAH last", "SAH last / rebuilt",
               "Mrays/s median", "Mrays/s last", "total ms/frame mean", "total ms/frame median", "actions"]
    for name, entry in report["sequences"].items():
        lines += ["", f"### {name}: {entry['mesh']}, {entry['triangles']:,} triangles"
                      f"{', %d instances' % entry['instances'] if 'instances' in entry else ''}, "
                      f"{report['frames']} frames", "", entry["description"] + "; "
                  f"~{entry['diffuse_rays_per_measured_frame']:,.0f} diffuse rays per measured frame", ""]
        rows = []
        for strategy, data in entry["strategies"].items():
            s = data["summary"]
            label = "TLAS rebuild (set_transform + commit)" if strategy == SCENE_STRATEGY else strategy
            if data["check"] != "ok":
                label += " (CHECK FAILED)"
            rows.append([label, _ms(s["update_ms_median"]), _ms(s["update_ms_max"]), _cost(s["sah_cost_first"]),
                         _cost(s["sah_cost_last"]), _cost(s["sah_ratio_to_rebuilt_last"], 3),
                         _cli._rate(s["mrays_per_s_median"]), _cli._rate(s["mrays_per_s_last"]),
                         _ms(s["total_ms_mean"]), _ms(s["total_ms_median"]), _actions(s["actions"], s.get("rebuilds"))])
        lines += _cli._markdown_table(headers, rows, right_aligned=set(range(1, len(headers) - 1)))
        if "note" in entry:
            commit = statistics.median(r["commit_ms"] for r in entry["strategies"][SCENE_STRATEGY]["frames"])
            moves = statistics.median(r["set_transform_ms"] for r in entry["strategies"][SCENE_STRATEGY]["frames"])
            lines += ["", f"{entry['note']}. Update = {entry['instances']} set_transform calls (median {_ms(moves)} "
                          f"ms) + commit (median {_ms(commit)} ms)."]
    lines += ["", f"Update: wall time of the call (refit: bvh.refit; rebuild: boxwood.BVH(..., quality="
                  f"\"{report['rebuild_quality']}\"), the builder update() uses for full rebuilds; policy: "
                  "bvh.update(..., ray_ms=the ray budget at the rate measured last, rebuild=\"auto\"): \"own\" rebuilds use the "
                  "default builder, \"fast\" ones the fast preset), frames 1..N after a build over frame 0 (refit and "
                  "policy: the default builder). SAH cost from bvh.stats() (Ct = Ci = 1), frame 0: that first tree; "
                  "/ rebuilt: over a "
                  "fresh fast-preset tree of the last frame. Mrays/s: closest-hit diffuse rays of the protocol "
                  f"(camera {report['camera']['width']}x{report['camera']['height']} framing the frame's box, or the "
                  f"arena for instances; one bounce per hit, seed 1; {report['diffuse_rays']:,} of them evenly "
                  f"spaced), median of up to {report['repeats']} runs after a warm-up on every "
                  f"{report['probe_stride']}th ray (only those are timed where all would take over "
                  f"{report['ray_time_cap_s']:g} s), on frames {_frame_list(report['ray_frames'])}, each checked "
                  "against the fresh tree's hits first. "
                  f"Total = update + {report['ray_budget']:,} rays at the rate measured last."]
    lines += ["", summary_line(report)]
    return "\n".join(lines)


def _frame_list(frames: list[int]) -> str:
    return ", ".join(str(f) for f in frames) if len(frames) <= 6 else \
        f"{frames[0]}, {frames[1]}, {frames[2]}, ..., {frames[-1]}"


def summary_line(report: dict) -> str:
    target = report["target"]
    if not target["sequences"]:
        return "Target (issue 6): not judged (needs the deform and explode sequences)."
    parts = []
    for name, row in target["sequences"].items():
        relation = "below both" if row["policy_below_both"] else \
            "<= the better" if row["policy_at_most_best_fixed"] else "above the better"
        parts.append(f"{name}: policy {_ms(row['policy_total_ms'])} ms/frame vs refit {_ms(row['refit_total_ms'])}"
                     f", rebuild {_ms(row['rebuild_total_ms'])} ({relation})")
    if target["target_met"] is None:
        verdict = "not judged (needs both deform and explode)"
    else:
        verdict = "met" if target["target_met"] else "NOT met"
    return (f"Target (issue 6: policy's mean total per frame <= the better fixed strategy on deform and explode, "
            f"strictly below both on at least one): {verdict} as measured. " + "; ".join(parts) + ".")


def _command(args: argparse.Namespace) -> str:
    words = ["boxwood", "bench", "--animate"]
    if args.mesh:
        words.append(args.mesh)
    words += ["--width", str(args.width), "--height", str(args.height), "--frames", str(args.frames),
              "--ray-every", str(args.ray_every), "--rays", str(args.rays), "--ray-budget", str(args.ray_budget),
              "--instances", str(args.instances), "--repeats", str(args.repeats), "--sequences",
              ",".join(args.sequences)]
    if args.threads:
        words += ["--threads", str(args.threads)]
    return " ".join(words)


def run_cli(args: argparse.Namespace) -> int:
    """`boxwood bench --animate`: prints the tables, writes --json, exits 1 if a strategy's hits disagreed."""
    from tqdm import tqdm

    if args.builders:
        raise ValueError("--animate and --builders are separate benchmarks: pick one")
    sequences = default_sequences(args.mesh, args.instances, args.sequences)
    bar = tqdm(total=args.frames * len(sequences), file=sys.stderr, disable=not sys.stderr.isatty(), leave=False,
               unit="frame")

    def progress(name: str) -> None:
        bar.set_description(name)
        bar.update()

    report = benchmark(sequences, args.frames, args.ray_every, args.rays, args.ray_budget, args.repeats,
                       args.threads, (args.width, args.height), progress)
    bar.close()
    report["command"] = _command(args)
    print(format_report(report, report["command"]))
    if args.json:
        with open(args.json, "w") as out:
            json.dump(report, out, indent=2, default=_cli._json_value)
            out.write("\n")
    failed = [f"{name} {strategy}: {data['check']}" for name, entry in report["sequences"].items()
              for strategy, data in entry["strategies"].items() if data["check"] != "ok"]
    for failure in failed:
        print(f"boxwood: check failed: {failure}", file=sys.stderr)
    return 1 if failed else 0
