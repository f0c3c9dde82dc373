"""The BVH over a triangle mesh, the result type of ray queries, and BVH files."""
from __future__ import annotations

import json
import math
import os
from typing import Any, NamedTuple

import numpy as np

from . import _core
from .results import ClosestPoints

__all__ = ["BVH", "Hit", "Hits", "BUILDERS", "OPTIMIZERS", "QUALITIES", "load"]

_HIT_FIELDS = ("t", "prim_id", "u", "v", "point", "normal", "nodes_visited", "prims_tested")


class Hit(NamedTuple):
    """One ray's closest hit (``hits[i]``): scalars; ``point`` and ``normal`` are (3,) arrays or None."""

    t: float
    prim_id: int
    u: float
    v: float
    point: np.ndarray | None = None
    normal: np.ndarray | None = None


class Hits:
    """Closest hits of a batch of n rays: one entry per ray, as NumPy arrays.

    Attributes:
        t: (n,) hit distance in units of the ray direction's length, in the BVH's dtype (float32 or float64);
            ``inf`` on a miss.
        prim_id: (n,) int32 index into ``faces`` of the triangle hit; ``-1`` on a miss.
        u, v: (n,) barycentrics of the hit point P = (1-u-v) V[f0] + u V[f1] + v V[f2], BVH dtype; 0 on a miss.
        point: (n, 3) hit points origin + t * direction (BVH dtype, NaN on a miss), or None unless asked for
            with ``want_point=True``.
        normal: (n, 3) unit geometric normals of the triangles hit, (V[f1]-V[f0]) x (V[f2]-V[f0]) normalised
            (so they follow the faces' winding, not the ray), NaN on a miss; None unless ``want_normal=True``.
        nodes_visited, prims_tested: (n,) uint32 per-ray work counters, None unless ``stats=True``.

    ``len(hits)`` is n; ``hits[i]`` is one :class:`Hit`; ``hits[a:b]``, ``hits[mask]`` and ``hits[indices]``
    are a Hits of those rays (NumPy indexing rules: slices are views); ``hits.to_dict()`` maps each present
    field's name to its array.
    """

    __slots__ = _HIT_FIELDS

    def __init__(self, t, prim_id, u, v, point=None, normal=None, nodes_visited=None, prims_tested=None):
        self.t, self.prim_id, self.u, self.v = t, prim_id, u, v
        self.point, self.normal = point, normal
        self.nodes_visited, self.prims_tested = nodes_visited, prims_tested

    @property
    def hit(self) -> np.ndarray:
        """(n,) bool mask of the rays that hit something."""
        return self.prim_id >= 0

    def __len__(self) -> int:
        return len(self.t)

    def __getitem__(self, key) -> Hit | Hits:
        if isinstance(key, (int, np.integer)):
            return Hit(self.t[key].item(), int(self.prim_id[key]), self.u[key].item(), self.v[key].item(),
                       None if self.point is None else self.point[key],
                       None if self.normal is None else self.normal[key])
        return Hits(*(None if getattr(self, k) is None else getattr(self, k)[key] for k in _HIT_FIELDS))

    def to_dict(self) -> dict[str, np.ndarray]:
        """{field name: array} for every field present (t, prim_id, u, v always; the rest when asked for)."""
        return {k: getattr(self, k) for k in _HIT_FIELDS if getattr(self, k) is not None}

    def __repr__(self) -> str:
        return f"Hits(n={len(self)}, hits={int(self.hit.sum())})"


def _check_out(a, name: str, shape: tuple, dtype) -> None:
    """Raises ValueError unless `a` is a C-contiguous writable NumPy array of `shape` and `dtype`."""
    if not isinstance(a, np.ndarray):
        raise ValueError(f"{name} must be a NumPy array, got {type(a).__name__}")
    if a.dtype != np.dtype(dtype) or a.shape != shape:
        raise ValueError(f"{name} must be a {np.dtype(dtype)} array of shape {shape}, got {a.dtype} {a.shape}")
    if not (a.flags.c_contiguous and a.flags.writeable):
        raise ValueError(f"{name} must be C-contiguous and writable")


def _out_array(out: Hits, field: str, shape: tuple, dtype, make: bool = False) -> np.ndarray:
    """out.<field>, checked to take a batch's results; a new array when it is None and `make`."""
    a = getattr(out, field)
    if a is None and make:
        return np.empty(shape, dtype)
    _check_out(a, f"out.{field}", shape, dtype)
    return a


def _as_array(a, name: str) -> np.ndarray:
    """A NumPy view of ``a`` without copying: NumPy arrays as they are, DLPack producers (PyTorch CPU tensors,
    JAX, CuPy host arrays, Open3D tensors) through ``np.from_dlpack``, anything else through the buffer protocol
    or ``__array__`` (``np.asarray``)."""
    if isinstance(a, np.ndarray):
        return a
    if hasattr(a, "__dlpack__"):
        try:
            return np.from_dlpack(a)
        except (TypeError, BufferError, RuntimeError, ValueError):
            pass  # e.g. a device array or a tensor that requires grad: let np.asarray say why, or convert
    try:
        return np.asarray(a)
    except Exception as error:  # noqa: BLE001 - any producer's failure is a bad argument here
        raise TypeError(f"{name} must be an array (NumPy, buffer protocol or DLPack); got {type(a).__name__}: {error}")


_FLOAT32 = np.dtype(np.float32)
_FLOAT64 = np.dtype(np.float64)


def _float_rows(a, cols: int) -> bool:
    """Whether ``a`` is already what the core reads as is: a NumPy (n, cols) array of native float32 or float64.
    Checked by identity (those dtypes are singletons): the general checks compare dtype objects, a few tenths of
    a microsecond each, which a call of one ray notices."""
    return type(a) is np.ndarray and (a.dtype is _FLOAT32 or a.dtype is _FLOAT64) and a.ndim == 2 and a.shape[1] == cols


def _as_cols(a, name: str, kinds: str, cols: int) -> np.ndarray:
    """A 2-D (n, cols) array view of ``a``; copied only to convert an unsupported dtype (float16 -> float64,
    int16 -> int64, byte-swapped -> native)."""
    if kinds == "f" and _float_rows(a, cols):
        return a
    arr = _as_array(a, name)
    if arr.dtype.kind not in kinds:
        want = "float32 or float64" if kinds == "f" else "int32 or int64"
        raise TypeError(f"{name} must be {want}, got {arr.dtype}")
    if kinds == "f" and arr.dtype not in (np.float32, np.float64):
        arr = arr.astype(np.float64)
    if kinds == "iu" and arr.dtype not in (np.int32, np.int64, np.uint32):
        arr = arr.astype(np.int64)
    if arr.ndim != 2 or arr.shape[1] != cols:
        raise ValueError(f"{name} must have shape (n, {cols}), got {arr.shape}")
    return arr


def _as_n3(a, name: str, kinds: str) -> np.ndarray:
    return _as_cols(a, name, kinds, 3)


def _interval(value, n: int, name: str) -> float | np.ndarray:
    """tmin/tmax/radii for the core: a Python float as it is (the core reads it as every query's value), else an
    (n,) float array; another scalar is broadcast without copying."""
    if type(value) is float:
        return value
    arr = _as_array(value, name)
    if arr.dtype is not _FLOAT32 and arr.dtype is not _FLOAT64:
        if arr.dtype.kind not in "iuf":
            raise TypeError(f"{name} must be a number or an array of numbers")
        arr = arr.astype(np.float64)
    if arr.ndim == 0:
        # Every row reads the one value: a stride of 0 over the scalar's own buffer (np.broadcast_to makes the
        # same view, in 3-4 us: most of a call of one ray).
        return np.ndarray((n,), arr.dtype, arr, 0, (0,))
    if arr.shape != (n,):
        raise ValueError(f"{name} must be a scalar or have shape ({n},), got {arr.shape}")
    return arr


def _rows3(a, name: str) -> np.ndarray:
    """(n, 3) float rows (integers are converted to float64); a single (3,) row is read as n = 1."""
    if _float_rows(a, 3):
        return a
    arr = _as_array(a, name)
    if arr.dtype.kind in "iub":
        arr = arr.astype(np.float64)
    if arr.ndim == 1 and arr.shape == (3,):
        arr = arr[None, :]
    return _as_n3(arr, name, "f")


def _radii(value, n: int) -> float | np.ndarray:
    return _interval(value, n, "radii")


def _placement(transform) -> tuple[float, ...] | None:
    """A (3, 4) [M | t] or (4, 4) affine matrix (last row 0 0 0 1) as 12 row-major values; None: identity."""
    if transform is None:
        return None
    m = np.asarray(_as_array(transform, "transform"), dtype=np.float64)
    if m.shape == (4, 4):
        if m[3].tolist() != [0.0, 0.0, 0.0, 1.0]:
            raise ValueError("transform: a (4, 4) matrix must be affine (last row 0, 0, 0, 1)")
        m = m[:3]
    if m.shape != (3, 4):
        raise ValueError(f"transform must have shape (3, 4) or (4, 4), got {m.shape}")
    return tuple(m.ravel().tolist())  # a microsecond less than converting value by value: collide's own time when apart




def _transform_arg(transform):
    """collide's and distance's transform: a float64 2-D array as it is (the core checks its shape and reads
    it: half a call's time on meshes apart went to the conversion), anything else through _placement."""
    if type(transform) is np.ndarray and transform.dtype is _FLOAT64 and transform.ndim == 2:
        return transform
    return _placement(transform)


def _threads(threads) -> int | None:
    if threads is None or type(threads) is int:  # the common cases first (the core checks the value)
        return threads
    if isinstance(threads, bool) or not isinstance(threads, (int, np.integer)):
        raise TypeError(f"threads must be None or a positive int, got {threads!r}")
    return int(threads)


# The names the core knows (build/builder.hpp holds the presets' definitions).
BUILDERS: tuple[str, ...] = tuple(_core.BUILDERS)
OPTIMIZERS: tuple[str, ...] = tuple(_core.OPTIMIZERS)
QUALITIES: tuple[str, ...] = tuple(_core.QUALITIES)

_IMPLS = {"float32": _core.MeshBvhF32, "float64": _core.MeshBvhF64}
_DTYPES = {_core.MeshBvhF32: np.dtype(np.float32), _core.MeshBvhF64: np.dtype(np.float64)}  # BVH.dtype, a lookup
_FORMAT = "boxwood.BVH/1"  # the metadata's tag: the file came from this class and carries its recipe


def _tree_dtype(dtype, vertices: np.ndarray) -> str:
    if dtype is None:
        return "float64" if vertices.dtype == np.float64 else "float32"
    name = np.dtype(dtype).name
    if name not in _IMPLS:
        raise ValueError(f"dtype must be None, float32 or float64, got {dtype!r}")
    return name


class BVH:
    """A bounding volume hierarchy over a triangle mesh, ready for ray queries.

    Args:
        vertices: (N, 3) float32 or float64 array of vertex positions: a NumPy array, a PyTorch CPU tensor or
            any DLPack / buffer-protocol array; read in place (any strides, read-only is fine, no copy unless
            its dtype needs converting).
        faces: (M, 3) int32, int64 or uint32 array of vertex indices, one row per triangle (read likewise).
        builder: the construction algorithm, one of ``BUILDERS``: ``"binned_sah"`` (binned surface area
            heuristic, the default), ``"sweep_sah"`` (full sweep SAH: best SAH, slower), ``"lbvh"`` (Morton
            codes and a radix tree: fastest build), ``"ploc"`` (locally-ordered clustering: near-sweep quality
            at near-LBVH speed), ``"spatial_split"`` (SBVH, Stich et al. 2009: binned SAH that may also cut
            triangles' references at planes, listing a triangle in several leaves; best for long, thin or
            overlapping triangles), ``"hlbvh"`` (Morton clusters under a binned SAH top, LBVH inside). LBVH,
            HLBVH and PLOC leaves are then collapsed by the SAH.
        optimize: ``None`` or one of ``OPTIMIZERS``: ``"reinsertion"`` (moves subtrees to where the SAH cost
            drops most; slower build, faster tracing) or ``"treelet"`` (Karras & Aila 2013: rebuilds small
            treelets of the tree optimally by dynamic programming, then the SAH leaf collapse).
        quality: a preset that picks builder and optimizer: ``"fast"`` (lbvh), ``"balanced"`` (binned_sah),
            ``"high"`` (sweep_sah + reinsertion). An explicit ``builder`` or ``optimize`` overrides it.
        dtype: the tree's precision: ``None`` (default) follows ``vertices``: float64 vertices build a float64
            tree (coordinates, hit distances and barycentrics in double), anything else a float32 tree.
            ``np.float32`` rounds float64 vertices once and traces faster (see docs/python/inputs.md).
        bin_count: SAH bins per axis, 2..64, default 24 (binned_sah; spatial_split's object splits; hlbvh's
            SAH top over the clusters).
        min_leaf_size, max_leaf_size: leaves hold between these many triangles (default 1 and 8); in between,
            the SAH decides (min_leaf_size: binned_sah, sweep_sah, spatial_split; max_leaf_size: every
            builder, LBVH, HLBVH and PLOC through the leaf collapse).
        traversal_cost, intersection_cost: the SAH cost constants, in units of one triangle test (default 1, 1).
        search_radius: PLOC's neighbour search radius (default 16: larger is slower and better).
        morton_bits: 30 or 63, the Morton code length for lbvh, ploc and hlbvh (default 30).
        spatial_bin_count: spatial_split's bins per axis for spatial splits, 2..64 (default 32).
        alpha: spatial_split tries spatial splits where the object split's children overlap by more than
            alpha times the root's surface area, in [0, 1] (default 1e-5; 0: everywhere).
        max_growth: spatial_split's reference budget: at most (1 + max_growth) times the triangles, >= 0
            (default 0.3).
        unsplit: spatial_split's reference unsplitting (undo a cut that does not pay; default True).
        top_bits: hlbvh's cluster size: the Morton code's high bits naming a cluster, 3..30 (default 15).
        treelet_leaves: the treelet optimizer's leaves per treelet, 3..8 (default 7; work grows as 3^n).
        treelet_iterations: its rounds over the tree, >= 1 (default 3).
        min_subtree_prims: its first round roots treelets only at nodes with at least this many triangles
            below (>= 1, default 7; doubled every round).
        wide_cut: how the 8-wide form that rays and point queries traverse is cut from the binary tree (float32
            trees): ``"optimal"``, at the least wide SAH cost (Ylitie et al. 2017; fewer nodes and triangle
            tests per ray); ``"greedy"``, each wide node opening its largest child; ``"auto"`` (the default),
            optimal after binned_sah, sweep_sah, spatial_split and any optimizer, greedy after lbvh, hlbvh and
            ploc alone (the optimal cut's pass costs about 20 ms on a 0.9M-triangle mesh).
        threads: None for the whole pool (see ``boxwood.set_num_threads``), or at most this many threads.

    Raises:
        ValueError: a non-finite vertex, an out-of-range or negative index (naming the first one), an empty
            mesh, a bad shape, an unknown builder or a setting that the chosen builder does not use.
        TypeError: a wrong dtype.

    Zero-area triangles are accepted and never reported as hit. A BVH may be queried from many Python threads
    at once; it is saved with ``save`` / ``to_bytes`` and pickles through the same bytes. It keeps a copy of
    ``faces`` (the index buffer; saved with it) for ``refit``, ``update``, pseudonormal signs and
    self-collision; vertex positions are not kept (the tree's triangles hold them).
    """

    def __init__(self, vertices, faces, builder: str | None = None, *, optimize: str | None = None,
                 quality: str | None = None, dtype=None, bin_count: int | None = None,
                 min_leaf_size: int | None = None, max_leaf_size: int | None = None,
                 traversal_cost: float | None = None, intersection_cost: float | None = None,
                 search_radius: int | None = None, morton_bits: int | None = None,
                 spatial_bin_count: int | None = None, alpha: float | None = None, max_growth: float | None = None,
                 unsplit: bool | None = None, top_bits: int | None = None, treelet_leaves: int | None = None,
                 treelet_iterations: int | None = None, min_subtree_prims: int | None = None,
                 wide_cut: str | None = None, threads: int | None = None):
        settings = {k: v for k, v in dict(bin_count=bin_count, min_leaf_size=min_leaf_size,
                                          max_leaf_size=max_leaf_size, traversal_cost=traversal_cost,
                                          intersection_cost=intersection_cost, search_radius=search_radius,
                                          morton_bits=morton_bits, spatial_bin_count=spatial_bin_count, alpha=alpha,
                                          max_growth=max_growth, unsplit=unsplit, top_bits=top_bits,
                                          treelet_leaves=treelet_leaves, treelet_iterations=treelet_iterations,
                                          min_subtree_prims=min_subtree_prims, wide_cut=wide_cut).items()
                    if v is not None}
        v = _as_n3(vertices, "vertices", "f")
        f = _as_n3(faces, "faces", "iu")
        impl = _IMPLS[_tree_dtype(dtype, v)]
        self._impl = impl(v, f, builder, optimize, quality, settings, _threads(threads))
        # Indices were checked against len(v) by the build, so they fit uint32 whenever the vertices do.
        self._faces: np.ndarray | None = np.array(f, dtype=np.uint32 if len(v) < 2**32 else np.int64)
        self._vertex_count = len(v)
        self._recipe: dict[str, Any] | None = dict(builder=builder, optimize=optimize, quality=quality,
                                                   settings=settings)

    # ---- the meshes people already have ----

    @classmethod
    def from_trimesh(cls, mesh, **kwargs) -> BVH:
        """A BVH over a ``trimesh.Trimesh`` (its ``vertices`` and ``faces``, read in place; float64, so the
        tree is float64 unless ``dtype=np.float32``). Keyword arguments are the constructor's."""
        if not (hasattr(mesh, "vertices") and hasattr(mesh, "faces")):
            hint = " (a trimesh.Scene: use scene.to_mesh() or trimesh.load(..., force='mesh'))" \
                if hasattr(mesh, "geometry") else ""
            raise TypeError(f"from_trimesh needs an object with .vertices and .faces, got {type(mesh).__name__}{hint}")
        return cls(mesh.vertices, mesh.faces, **kwargs)

    @classmethod
    def from_open3d(cls, mesh, **kwargs) -> BVH:
        """A BVH over an Open3D triangle mesh: the legacy ``open3d.geometry.TriangleMesh`` (float64 vertices,
        so a float64 tree unless ``dtype=np.float32``) or the tensor ``open3d.t.geometry.TriangleMesh``
        (``vertex.positions`` and ``triangle.indices``, usually float32 and int64, on the CPU device). Arrays
        are read in place. Keyword arguments are the constructor's."""
        if hasattr(mesh, "vertex") and hasattr(mesh, "triangle"):  # tensor API
            positions, indices = mesh.vertex["positions"], mesh.triangle["indices"]
            device = str(getattr(positions, "device", "CPU:0"))
            if not device.upper().startswith("CPU"):
                raise ValueError(f"from_open3d reads CPU tensors; this mesh is on {device}: use mesh.cpu()")
            return cls(_o3d_array(positions), _o3d_array(indices), **kwargs)
        if hasattr(mesh, "vertices") and hasattr(mesh, "triangles"):  # legacy API
            return cls(np.asarray(mesh.vertices), np.asarray(mesh.triangles), **kwargs)
        raise TypeError(f"from_open3d needs an open3d TriangleMesh (legacy or tensor), got {type(mesh).__name__}")

    # ---- queries ----

    @property
    def dtype(self) -> np.dtype:
        """The tree's scalar type (float32 or float64): that of t, u, v, points and normals."""
        return _DTYPES[type(self._impl)]

    def _rays(self, origins, directions, tmin, tmax):
        if directions is None:  # one (n, 6) array, as Open3D's RaycastingScene takes
            rays = _as_cols(origins, "rays", "f", 6)
            o, d = rays[:, :3], rays[:, 3:]
        else:
            o = _as_n3(origins, "origins", "f")
            d = _as_n3(directions, "directions", "f")
            if len(o) != len(d):
                raise ValueError(f"origins ({len(o)}) and directions ({len(d)}) differ in length")
        return o, d, _interval(tmin, len(o), "tmin"), _interval(tmax, len(o), "tmax")

    def intersect(self, origins, directions=None, tmin=0.0, tmax=np.inf, threads: int | None = None,
                  stats: bool = False, want_point: bool = False, want_normal: bool = False,
                  out: Hits | None = None, ray_order: str = "auto") -> Hits:
        """Closest hit of each ray origin + t * direction, t in (tmin, tmax).

        Args:
            origins, directions: (n, 3) float32 or float64 arrays (any array type the constructor takes); or
                ``origins`` alone as one (n, 6) array of rows (ox, oy, oz, dx, dy, dz), as Open3D takes.
                Directions need not be unit length (t is in units of their length) but must be finite and
                non-zero. Rays are read in place and rounded to the tree's dtype.
            tmin, tmax: scalars or (n,) arrays.
            threads: None for the whole pool, 1 for the calling thread only, k for at most k threads.
            stats: also return per-ray ``nodes_visited`` and ``prims_tested``.
            want_point, want_normal: also return (n, 3) hit points and unit geometric normals.
            out: a :class:`Hits` of n rays (from an earlier call, say) to write into instead of new arrays, for
                a loop that traces batch after batch: its ``t``, ``prim_id``, ``u``, ``v`` (and ``point`` /
                ``normal`` when asked for; new ones are made where it has none) must be C-contiguous, writable
                NumPy arrays of the tree's dtype (int32 for ``prim_id``) and the right shape. It is returned.
                This saves allocating 16 bytes a ray (float32) and the page faults of first writing them,
                which on camera rays is a tenth of the call.
            ray_order: ``"auto"`` (the default) traces a batch of 32,768 rays or more sorted by origin and
                direction when its neighbouring rays start far apart (random rays, bounces gathered from many
                paths) and the tree is 12 MiB or more (about 200k triangles: smaller trees stay in cache
                anyway); ``"sorted"`` always sorts, ``"input"`` never. The results are the same, each at its
                ray's index; sorting scattered rays over large meshes is 1.1-1.4x faster. Camera rays and
                secondary rays kept in pixel order are already coherent and stay as they are.

        Returns:
            :class:`Hits`: ``t`` (inf on a miss), ``prim_id`` (int32, -1 on a miss), ``u``, ``v`` in the
            tree's dtype, and the fields asked for.

        Raises:
            ValueError naming the first ray with a non-finite origin or direction or a zero direction, or the
            first field of ``out`` that does not fit.

        The GIL is released while the rays are traced.
        """
        o, d, lo, hi = self._rays(origins, directions, tmin, tmax)
        n = len(o)
        if out is None:
            t = prim = u = v = None  # the core makes them (four numpy.empty calls were a fifth of a one-ray call)
            point = np.empty((n, 3), self.dtype) if want_point else None
            normal = np.empty((n, 3), self.dtype) if want_normal else None
        else:
            ft = self.dtype
            if not isinstance(out, Hits):
                raise TypeError(f"out must be a boxwood.Hits, got {type(out).__name__}")
            t, prim, u, v = (_out_array(out, k, (n,), np.int32 if k == "prim_id" else ft)
                             for k in ("t", "prim_id", "u", "v"))
            point = _out_array(out, "point", (n, 3), ft, True) if want_point else None
            normal = _out_array(out, "normal", (n, 3), ft, True) if want_normal else None
        counters = np.zeros((n, 2), np.uint32) if stats else None
        t, prim, u, v = self._impl.intersect(o, d, lo, hi, t, prim, u, v, _threads(threads), counters, point, normal,
                                             ray_order)
        visited, tested = (counters[:, 0].copy(), counters[:, 1].copy()) if stats else (None, None)
        if out is None:
            return Hits(t, prim, u, v, point, normal, visited, tested)
        out.point, out.normal, out.nodes_visited, out.prims_tested = point, normal, visited, tested
        return out

    def occluded(self, origins, directions=None, tmin=0.0, tmax=np.inf, threads: int | None = None,
                 out: np.ndarray | None = None, ray_order: str = "auto") -> np.ndarray:
        """Whether anything lies on each ray within (tmin, tmax): an (n,) bool array.

        Stops at the first hit found, so it is faster than ``intersect``. Arguments (``ray_order`` too) as for
        ``intersect``; ``out``, when given, is a C-contiguous writable (n,) bool array to write into, and is returned.
        """
        o, d, lo, hi = self._rays(origins, directions, tmin, tmax)
        if out is not None:
            _check_out(out, "out", (len(o),), np.bool_)
        return self._impl.occluded(o, d, lo, hi, out, _threads(threads), None, ray_order)  # out, or a new array

    # ---- point, region and ray-all queries (include/boxwood/query/) ----

    def closest_point(self, points, max_distance: float = np.inf, threads: int | None = None) -> ClosestPoints:
        """The closest point of the mesh to each point, within ``max_distance`` (inclusive).

        Args:
            points: (n, 3) float32 or float64 array (or one (3,) point), read in place, rounded to the tree's dtype.
            max_distance: search radius (>= 0); points farther than it from the mesh report a miss.
            threads: as for ``intersect``.

        Returns:
            :class:`ClosestPoints` with ``distance``, ``prim_id``, ``point``, ``u``, ``v`` (inf / -1 / NaN / 0
            on a miss). Ties between triangles at the same distance go to either.

        Raises:
            ValueError naming the first non-finite point, or a negative max_distance.
        """
        return ClosestPoints(*_core.closest_point(self._impl, _rows3(points, "points"), float(max_distance),
                                                  _threads(threads)))

    def nearest(self, points, k: int, max_distance: float = np.inf,
                threads: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The k triangles nearest to each point (distance from the point to the triangle).

        Returns:
            (prim_ids, distances): (n, k) int32 ids and (n, k) distances (BVH dtype), nearest first; slots
            past the triangles within ``max_distance`` hold -1 and inf.

        Not available on ``spatial_split`` trees (ValueError: they list some triangles twice).
        """
        return _core.nearest(self._impl, _rows3(points, "points"), int(k), float(max_distance), _threads(threads))

    def signed_distance(self, points, sign: str = "winding", beta: float = 2.0, parity_rays: int = 3,
                        threads: int | None = None) -> np.ndarray:
        """Distance from each point to the mesh, negative inside: an (n,) array of the BVH's dtype.

        The magnitude is the closest-point distance; ``sign`` picks how inside is decided:

        - ``"winding"`` (default): generalized winding number >= 1/2 (fast winding numbers, Barill et al.
          2018). Robust on open meshes, soups and self-intersections; needs consistently oriented faces.
          ``beta`` (> 0, default 2) trades accuracy for speed; ``inf`` sums every triangle exactly.
        - ``"pseudonormal"``: the angle-weighted pseudonormal at the closest feature (Baerentzen & Aanaes
          2005). Exact and cheapest on closed, consistently oriented manifolds; wrong beyond holes. Uses the
          faces the BVH keeps (files saved by this version store them too).
        - ``"parity"``: an odd number of crossings along ``parity_rays`` (odd, 1..7) fixed rays, by majority.
          Orientation-free on closed meshes; unreliable on open ones.

        Points on the surface report +0. Not available on ``spatial_split`` trees (ValueError).
        """
        return _core.signed_distance(self._impl, _rows3(points, "points"), sign, self._faces, self._vertex_count,
                                     float(beta), int(parity_rays), False, _threads(threads))

    def contains(self, points, sign: str = "winding", beta: float = 2.0, parity_rays: int = 3,
                 threads: int | None = None) -> np.ndarray:
        """Whether each point is inside the mesh: an (n,) bool array, decided by ``sign`` as in
        ``signed_distance`` (winding and parity skip the distance, so this is cheaper)."""
        return _core.signed_distance(self._impl, _rows3(points, "points"), sign, self._faces, self._vertex_count,
                                     float(beta), int(parity_rays), True, _threads(threads))

    def overlap_box(self, lo, hi, threads: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The triangles meeting each closed box [lo, hi] (the triangle itself, not its box; touching counts).

        Args:
            lo, hi: (m, 3) corners (or one (3,) box), lo <= hi on every axis.

        Returns:
            (offsets, prim_ids): box i's triangles are ``prim_ids[offsets[i]:offsets[i+1]]``, ascending;
            offsets is (m + 1,) int64, prim_ids int32.

        Raises:
            ValueError naming the first box that is not finite or has lo > hi.
        """
        return _core.overlap_box(self._impl, _rows3(lo, "lo"), _rows3(hi, "hi"), _threads(threads))

    def overlap_sphere(self, centers, radii, threads: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The triangles meeting each closed ball (centers[i], radii[i]): (offsets, prim_ids) as for
        ``overlap_box``. ``centers`` is (m, 3) (or (3,)), ``radii`` a scalar or (m,), finite and >= 0."""
        c = _rows3(centers, "centers")
        return _core.overlap_sphere(self._impl, c, _radii(radii, len(c)), _threads(threads))

    def frustum(self, planes=None, view_projection=None, depth: str = "opengl") -> np.ndarray:
        """Sorted int32 ids of the triangles inside or crossing a view frustum (exact: triangles are clipped).

        Give either ``planes``, a (6, 4) array of half-spaces (nx, ny, nz, d) with n.p + d >= 0 inside (any six
        planes), or ``view_projection``, a (4, 4) matrix M with clip = M @ (x, y, z, 1) (column vectors, as
        NumPy writes it), whose planes are extracted as Gribb & Hartmann describe; ``depth`` is its clip depth
        range: ``"opengl"`` (-w <= z <= w) or ``"zero_to_one"`` (Direct3D, Vulkan, Metal).
        """
        if (planes is None) == (view_projection is None):
            raise ValueError("frustum needs exactly one of planes or view_projection")
        p = None if planes is None else _as_array(planes, "planes")
        m = None if view_projection is None else _as_array(view_projection, "view_projection")
        return _core.frustum(self._impl, p, m, depth)

    def intersect_all(self, origins, directions=None, tmin=0.0, tmax=np.inf, max_hits: int | None = None,
                      threads: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every hit of each ray within (tmin, tmax), nearest first (for thickness, parity, depth peeling).

        Arguments as for ``intersect``; ``max_hits`` keeps at most that many per ray (None: all).

        Returns:
            (offsets, t, prim_id): ray i's hits are entries ``offsets[i]:offsets[i+1]`` of t (BVH dtype) and
            prim_id (int32), in t order. A ray through an edge shared by two triangles may report both.

        Not available on ``spatial_split`` trees (ValueError).
        """
        o, d, lo, hi = self._rays(origins, directions, tmin, tmax)
        cap = 2**62 if max_hits is None else int(max_hits)
        offsets, t, prim, _u, _v, _total = _core.intersect_all(self._impl, o, d, lo, hi, cap, _threads(threads))
        return offsets, t, prim

    # ---- moving geometry (include/boxwood/update/) ----

    def refit(self, vertices, threads: int | None = None) -> None:
        """Moves the mesh to new vertex positions (same faces): every box is recomputed, the topology kept.

        Cheap (one pass) but the tree degrades as triangles move away from their neighbours; ``update``
        decides when to rebuild. Queries running meanwhile finish on the old geometry; a :class:`Scene`
        that holds this BVH keeps the geometry it was added with (add it again to pick up the new one).

        Raises:
            ValueError naming the first non-finite vertex or out-of-range index; for a spatial_split tree.
        """
        self._impl.move_vertices(_as_n3(vertices, "vertices", "f"), self._require_faces("refit"), False,
                                 1.0, 1.0, 0.0, 1.0, 0.0, False, _threads(threads))

    def update(self, vertices, refit_threshold: float = 1.2, rebuild_threshold: float = 3.0,
               partial_max_fraction: float = 0.25, partial_min_share: float = 0.6,
               ray_ms: float | None = None, rebuild: str = "auto", threads: int | None = None) -> dict:
        """Moves the mesh to new vertex positions and repairs the tree as far as its SAH cost says.

        The tree is refitted; if its SAH cost grew by more than ``refit_threshold`` times the cost at the
        last build, the subtrees that degraded are rebuilt (covering at most ``partial_max_fraction`` of the
        triangles and holding at least ``partial_min_share`` of the growth), and past ``rebuild_threshold``
        (or when the growth is spread out) the whole tree is rebuilt (LBVH + leaf collapse). After a search for
        such subtrees finds none, the next 1, 2, 4... searches (up to 16) are skipped and the tree is rebuilt
        whole, until a search succeeds again (an explosion spreads its growth frame after frame, and each
        fruitless search costs about a third of the rebuild that follows it). Growth is measured
        against the tree as built; passing other thresholds than the last call makes the current tree the
        new reference.

        ``ray_ms``, the time your ray work per frame takes on a freshly built tree (in ms, e.g. measured on the
        first frame), replaces ``refit_threshold`` by what the growth costs: the tree is rebuilt once the ray
        time lost since the last rebuild, the sum over frames of ``ray_ms * (cost_after_refit / cost_before -
        1)``, reaches the time a rebuild takes (the last one timed; until one has been, the thresholds decide).
        It may change from call to call without resetting the reference.

        ``rebuild`` picks the full rebuilds' builder. ``"fast"``: always the fast preset (LBVH + leaf collapse).
        ``"auto"`` (default): with ``ray_ms``, the builder this tree was built with is a second choice: each is
        bought once the ray time lost against the tree it would give reaches its build time, the fast one first,
        and the tree's own builder only while the last fast rebuild came out no better than the refitted tree
        (docs/python/dynamic.md). A twisting mesh first built with binned SAH is then rebuilt with binned SAH (a fast tree would be
        worse than the refitted one), an explosion with the fast builder. Without ``ray_ms`` both settings use
        the fast preset. Either way, a full rebuild whose tree has a higher SAH cost than the refitted tree is
        discarded (the refitted tree stays, ``action`` is ``"refit"`` and ``rebuild_discarded`` True), and its
        cost becomes the reference.

        Returns:
            dict: ``action`` (``"refit"``, ``"partial"`` or ``"rebuild"``), ``cost_before``,
            ``cost_after_refit``, ``cost_after``, ``refit_ms``, ``measure_ms``, ``rebuild_ms``,
            ``rebuilt_subtrees``, ``rebuilt_primitives``, ``partial_skipped`` (True when the search for
            subtrees was skipped by that backoff); with ``ray_ms``: ``lost_ray_ms`` (the loss so far,
            this frame included; 0 after a rebuild) and ``expected_rebuild_ms`` (what it was weighed against;
            0 while no rebuild has been timed); ``rebuilt_with`` (``"fast"``, ``"own"`` or None when no full
            rebuild ran), ``rebuilt_cost`` (its tree's SAH cost, 0 if none) and ``rebuild_discarded``.

        Raises:
            ValueError: a threshold out of range, ``ray_ms`` negative or not finite, an unknown ``rebuild``, or
                bad vertices.
        """
        ray = 0.0 if ray_ms is None else float(ray_ms)
        if not (math.isfinite(ray) and ray >= 0):
            raise ValueError(f"ray_ms must be finite and >= 0, got {ray_ms!r}")
        if rebuild not in ("auto", "fast"):
            raise ValueError(f"rebuild must be 'auto' or 'fast', got {rebuild!r}")
        return self._impl.move_vertices(_as_n3(vertices, "vertices", "f"), self._require_faces("update"), True,
                                        float(refit_threshold), float(rebuild_threshold), float(partial_max_fraction),
                                        float(partial_min_share), ray, rebuild == "auto", _threads(threads))

    def _require_faces(self, what: str) -> np.ndarray:
        if self._faces is None:
            raise ValueError(f"{what} needs the mesh's faces, which this BVH's file did not store; build it again")
        return self._faces

    # ---- measures ----

    def stats(self, overlap: bool = False) -> dict:
        """Measures of the built tree.

        Keys: ``builder``; ``optimizer`` (``"none"`` or its name); ``dtype``; ``triangles`` (the input's);
        ``references`` (triangles in the tree's leaves: more than ``triangles`` where spatial splits listed
        some in several leaves); ``sah_cost`` (SAH
        cost normalised by the root's surface area, with ``traversal_cost`` and ``intersection_cost`` as
        constants: sum over inner nodes of Ct A(n) plus sum over leaves of Ci A(l) N(l), divided by A(root));
        ``nodes``; ``leaves``; ``max_depth``; ``mean_depth`` (over leaves); ``min_leaf_prims``,
        ``max_leaf_prims``, ``mean_leaf_prims``; ``tree_bytes`` (nodes and primitive ids); ``bytes`` (tree plus
        the leaf-ordered triangles traversal reads); ``build_ms``; ``threads``; and the builder settings. With
        ``overlap=True`` also ``epo``: the end-point overlap of Aila, Karras and Laine (2013), the surface area
        of geometry inside boxes it does not belong to, weighted by the same cost constants and normalised by
        the total area (0 = no overlap). It clips every triangle against every box it overlaps, so it is
        computed on request (about a second per million triangles per core) and then kept. A tree loaded from
        a file that did not come from this class reports ``builder`` and ``optimizer`` as ``"unknown"``.
        """
        s = self._impl.stats(overlap)
        if self._recipe is None:
            s["builder"] = s["optimizer"] = "unknown"
        return s

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(lo, hi): the mesh's bounding box as two (3,) arrays of the tree's dtype."""
        lo, hi = self._impl.bounds()
        return np.array(lo, self.dtype), np.array(hi, self.dtype)

    def __len__(self) -> int:
        return len(self._impl)

    def __repr__(self) -> str:
        s = self.stats()
        return (f"BVH(triangles={s['triangles']}, dtype={s['dtype']}, builder={s['builder']!r}, "
                f"sah_cost={s['sah_cost']:.2f})")

    # ---- persistence: one versioned, checksummed binary format (include/boxwood/io/serialize.hpp) ----

    def _metadata(self) -> bytes:
        """The JSON recipe, then (after a NUL byte) the faces' bytes, little-endian, which the JSON describes."""
        s = self._impl.stats(False)
        doc = {"format": _FORMAT, "recipe": self._recipe, "build_ms": s["build_ms"], "threads": s["threads"]}
        blob = b""
        if self._faces is not None:
            faces = self._faces.astype(self._faces.dtype.newbyteorder("<"), copy=False)
            doc["faces"] = {"rows": len(faces), "dtype": faces.dtype.str, "vertices": self._vertex_count}
            blob = b"\0" + faces.tobytes()
        return json.dumps(doc).encode("utf-8") + blob

    def to_bytes(self) -> bytes:
        """The BVH file's bytes (what ``save`` writes): the tree, its leaf-ordered triangles and its build
        recipe. ``BVH.from_bytes`` reads them back."""
        return self._impl.to_bytes(self._metadata())

    def save(self, path: str | os.PathLike) -> None:
        """Writes the BVH file to ``path`` (via a temporary file and a rename). ``boxwood.load`` reads it."""
        self._impl.save(os.fspath(path), self._metadata())

    @classmethod
    def from_bytes(cls, data) -> BVH:
        """The BVH held in ``data`` (bytes, bytearray, memoryview, mmap or a uint8 array), as ``to_bytes``
        made it. Raises ValueError naming the field when the data is truncated, corrupted (CRC-32C
        checksum), of another format version or not a BVH file."""
        info = _core.file_info(data)
        impl, meta = _IMPLS[info["dtype"]].from_buffer(data)
        return cls._wrap(impl, meta)

    @classmethod
    def _wrap(cls, impl, meta: bytes) -> BVH:
        self = cls.__new__(cls)
        self._impl = impl
        self._recipe = None
        self._faces, self._vertex_count = None, 0
        text, _, blob = bytes(meta).partition(b"\0")
        try:
            doc = json.loads(text.decode("utf-8")) if text else None
        except (UnicodeDecodeError, json.JSONDecodeError):
            doc = None
        faces = doc.get("faces") if isinstance(doc, dict) else None
        if isinstance(faces, dict):
            try:
                f = np.frombuffer(blob, dtype=np.dtype(faces["dtype"])).reshape(int(faces["rows"]), 3)
                if len(f) == len(impl):
                    self._faces = f.astype(f.dtype.newbyteorder("="), copy=True)
                    self._vertex_count = int(faces["vertices"])
            except (KeyError, TypeError, ValueError):
                pass  # faces unreadable: the queries that need them say so
        if isinstance(doc, dict) and doc.get("format") == _FORMAT and isinstance(doc.get("recipe"), dict):
            r = doc["recipe"]
            impl.set_recipe(r.get("builder"), r.get("optimize"), r.get("quality"), dict(r.get("settings") or {}),
                            float(doc.get("build_ms", 0.0)), int(doc.get("threads", 1)))
            self._recipe = r
        return self

    def __reduce__(self):
        return (BVH.from_bytes, (self.to_bytes(),))


def _o3d_array(tensor) -> np.ndarray:
    """An Open3D tensor as a NumPy view (its ``numpy()`` shares memory on the CPU)."""
    return tensor.numpy() if hasattr(tensor, "numpy") else _as_array(tensor, "open3d tensor")


def load(path: str | os.PathLike) -> BVH:
    """The BVH saved at ``path`` by ``BVH.save``. The file is memory-mapped, checked (header fields, size,
    CRC-32C checksum, tree structure) and each array copied out once; nothing refers to the file afterwards.

    Raises:
        OSError: the file cannot be opened.
        ValueError: naming the field, when it is truncated, corrupted, of another format version or not a
            BVH file.
    """
    p = os.fspath(path)
    info = _core.file_info_path(p)
    impl, meta = _IMPLS[info["dtype"]].from_file(p)
    return BVH._wrap(impl, meta)
