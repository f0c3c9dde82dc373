"""boxwood's C++ core (use the boxwood package, not this module directly)"""

from collections.abc import Sequence
from typing import Annotated, overload

import numpy
from numpy.typing import NDArray


BUILDERS: list = ...

OPTIMIZERS: list = ...

QUALITIES: list = ...

def hardware_threads() -> int:
    """Hardware threads of this machine (the default pool size)."""

def get_num_threads() -> int:
    """Threads in boxwood's pool: the most any call uses."""

def set_num_threads(n: object | None) -> None:
    """
    Resizes boxwood's pool to n threads (None or 0: one per hardware thread).
    """

class MeshBvhF32:
    def __init__(self, vertices: numpy.ndarray, faces: numpy.ndarray, builder: str | None, optimizer: str | None, quality: str | None, settings: dict, threads: object | None) -> None: ...

    def intersect(self, origins: numpy.ndarray, directions: numpy.ndarray, tmin: float | numpy.ndarray, tmax: float | numpy.ndarray, t: object | None, prim_id: object | None, u: object | None, v: object | None, threads: object | None, counters: object | None, points: object | None, normals: object | None, ray_order: str = ...) -> tuple: ...

    def occluded(self, origins: numpy.ndarray, directions: numpy.ndarray, tmin: float | numpy.ndarray, tmax: float | numpy.ndarray, out: object | None, threads: object | None, counters: object | None, ray_order: str = ...) -> object: ...

    def stats(self, overlap: bool = ...) -> dict: ...

    def bounds(self) -> tuple: ...

    def set_recipe(self, builder: str | None, optimizer: str | None, quality: str | None, settings: dict, build_ms: float, threads: int) -> None: ...

    def move_vertices(self, vertices: numpy.ndarray, faces: numpy.ndarray, repair: bool, refit_threshold: float, rebuild_threshold: float, partial_max_fraction: float, partial_min_share: float, ray_ms: float, own_recipe: bool, threads: object | None) -> object:
        """
        Refit to new vertices (same faces); with repair, refit and repair by the update policy
        """

    def to_bytes(self, metadata: object) -> bytes: ...

    def save(self, path: str, metadata: object) -> None: ...

    @staticmethod
    def from_buffer(buffer: object) -> tuple:
        """(tree, metadata bytes) from a buffer holding a BVH file"""

    @staticmethod
    def from_file(path: str) -> tuple:
        """(tree, metadata bytes) from a BVH file, memory-mapped"""

    def __len__(self) -> int: ...

class MeshBvhF64:
    def __init__(self, vertices: numpy.ndarray, faces: numpy.ndarray, builder: str | None, optimizer: str | None, quality: str | None, settings: dict, threads: object | None) -> None: ...

    def intersect(self, origins: numpy.ndarray, directions: numpy.ndarray, tmin: float | numpy.ndarray, tmax: float | numpy.ndarray, t: object | None, prim_id: object | None, u: object | None, v: object | None, threads: object | None, counters: object | None, points: object | None, normals: object | None, ray_order: str = ...) -> tuple: ...

    def occluded(self, origins: numpy.ndarray, directions: numpy.ndarray, tmin: float | numpy.ndarray, tmax: float | numpy.ndarray, out: object | None, threads: object | None, counters: object | None, ray_order: str = ...) -> object: ...

    def stats(self, overlap: bool = ...) -> dict: ...

    def bounds(self) -> tuple: ...

    def set_recipe(self, builder: str | None, optimizer: str | None, quality: str | None, settings: dict, build_ms: float, threads: int) -> None: ...

    def move_vertices(self, vertices: numpy.ndarray, faces: numpy.ndarray, repair: bool, refit_threshold: float, rebuild_threshold: float, partial_max_fraction: float, partial_min_share: float, ray_ms: float, own_recipe: bool, threads: object | None) -> object:
        """
        Refit to new vertices (same faces); with repair, refit and repair by the update policy
        """

    def to_bytes(self, metadata: object) -> bytes: ...

    def save(self, path: str, metadata: object) -> None: ...

    @staticmethod
    def from_buffer(buffer: object) -> tuple:
        """(tree, metadata bytes) from a buffer holding a BVH file"""

    @staticmethod
    def from_file(path: str) -> tuple:
        """(tree, metadata bytes) from a BVH file, memory-mapped"""

    def __len__(self) -> int: ...

def file_info(buffer: object) -> dict:
    """The header of a BVH file held in a buffer (header checks only)."""

def file_info_path(path: str) -> dict:
    """The header of a BVH file (header checks only)."""

@overload
def closest_point(bvh: MeshBvhF32, points: numpy.ndarray, max_distance: float, threads: object | None) -> tuple: ...

@overload
def closest_point(bvh: MeshBvhF64, points: numpy.ndarray, max_distance: float, threads: object | None) -> tuple:
    """
    (distance, prim_id, point, u, v) of the closest point of the mesh to each point
    """

@overload
def nearest(bvh: MeshBvhF32, points: numpy.ndarray, k: int, max_distance: float, threads: object | None) -> tuple: ...

@overload
def nearest(bvh: MeshBvhF64, points: numpy.ndarray, k: int, max_distance: float, threads: object | None) -> tuple:
    """
    (prim ids (n, k), distances (n, k)) of the k nearest triangles to each point
    """

@overload
def signed_distance(bvh: MeshBvhF32, points: numpy.ndarray, sign: str, faces: numpy.ndarray | None, vertex_count: int, beta: float, parity_rays: int, inside: bool, threads: object | None) -> object: ...

@overload
def signed_distance(bvh: MeshBvhF64, points: numpy.ndarray, sign: str, faces: numpy.ndarray | None, vertex_count: int, beta: float, parity_rays: int, inside: bool, threads: object | None) -> object:
    """Signed distances (negative inside), or inside flags with inside=True"""

@overload
def overlap_box(bvh: MeshBvhF32, lo: numpy.ndarray, hi: numpy.ndarray, threads: object | None) -> tuple: ...

@overload
def overlap_box(bvh: MeshBvhF64, lo: numpy.ndarray, hi: numpy.ndarray, threads: object | None) -> tuple:
    """
    (offsets, prim ids): the triangles meeting each closed box, in compressed rows
    """

@overload
def overlap_sphere(bvh: MeshBvhF32, centers: numpy.ndarray, radii: float | numpy.ndarray, threads: object | None) -> tuple: ...

@overload
def overlap_sphere(bvh: MeshBvhF64, centers: numpy.ndarray, radii: float | numpy.ndarray, threads: object | None) -> tuple:
    """
    (offsets, prim ids): the triangles meeting each closed ball, in compressed rows
    """

@overload
def frustum(bvh: MeshBvhF32, planes: numpy.ndarray | None, view_projection: numpy.ndarray | None, depth: str) -> object: ...

@overload
def frustum(bvh: MeshBvhF64, planes: numpy.ndarray | None, view_projection: numpy.ndarray | None, depth: str) -> object:
    """Sorted ids of the triangles inside or crossing a frustum"""

@overload
def intersect_all(bvh: MeshBvhF32, origins: numpy.ndarray, directions: numpy.ndarray, tmin: float | numpy.ndarray, tmax: float | numpy.ndarray, max_hits: int, threads: object | None) -> tuple: ...

@overload
def intersect_all(bvh: MeshBvhF64, origins: numpy.ndarray, directions: numpy.ndarray, tmin: float | numpy.ndarray, tmax: float | numpy.ndarray, max_hits: int, threads: object | None) -> tuple:
    """
    (offsets, t, prim ids, u, v, totals): every hit of each ray, in t order
    """

@overload
def distance(a: MeshBvhF32, b: MeshBvhF32, transform: object | None, threads: object | None) -> dict: ...

@overload
def distance(a: MeshBvhF64, b: MeshBvhF64, transform: object | None, threads: object | None) -> dict:
    """
    Minimum distance between two meshes, the closest points (in a's frame) and their triangles
    """

def collide(a: object, b: object, transform: object | None = None, first_only: bool = False, threads: int | None = None) -> numpy.ndarray:
    """
    The pairs of intersecting triangles of two meshes (touching counts), as a (K, 2) int32 array of
    (triangle of a, triangle of b), sorted.

    Args:
        a, b: BVHs of the same dtype.
        transform: None, or a (3, 4) [M | t] or (4, 4) affine matrix placing b in a's frame (p_a = M p_b + t;
            any invertible M). Under it b's node boxes are tested as oriented boxes (Gottschalk et al. 1996).
        first_only: stop at the first pair found (at most one row; which one may vary with the threads).
        threads: 1 for the calling thread only; otherwise boxwood's pool.

    ``collide(a, a)`` (the same object, no transform) is self-collision: pairs (i, j), i < j, of a's
    triangles that intersect, skipping triangles that share a vertex index in a's faces.

    Raises:
        TypeError: a or b is not a boxwood.BVH.
        ValueError: a singular or non-finite transform, or BVHs of different dtypes.
    """

class SceneF32:
    def __init__(self) -> None: ...

    def add(self, bvh: MeshBvhF32, transform: Sequence[float] | None, mask: int) -> int: ...

    def set_transform(self, id: int, transform: Sequence[float] | None) -> None: ...

    def set_mask(self, id: int, mask: int) -> None: ...

    def remove(self, id: int) -> None: ...

    def commit(self, threads: object | None) -> None: ...

    def intersect(self, origins: numpy.ndarray, directions: numpy.ndarray, tmin: float | numpy.ndarray, tmax: float | numpy.ndarray, mask: int, threads: object | None, ray_order: str = ...) -> tuple: ...

    def occluded(self, origins: numpy.ndarray, directions: numpy.ndarray, tmin: float | numpy.ndarray, tmax: float | numpy.ndarray, mask: int, threads: object | None, ray_order: str = ...) -> object: ...

    def closest_point(self, points: numpy.ndarray, max_distance: float, mask: int, threads: object | None) -> tuple: ...

    def overlap_box(self, lo: numpy.ndarray, hi: numpy.ndarray, mask: int, threads: object | None) -> tuple: ...

    def overlap_sphere(self, centers: numpy.ndarray, radii: float | numpy.ndarray, mask: int, threads: object | None) -> tuple: ...

    def __len__(self) -> int: ...

class SceneF64:
    def __init__(self) -> None: ...

    def add(self, bvh: MeshBvhF64, transform: Sequence[float] | None, mask: int) -> int: ...

    def set_transform(self, id: int, transform: Sequence[float] | None) -> None: ...

    def set_mask(self, id: int, mask: int) -> None: ...

    def remove(self, id: int) -> None: ...

    def commit(self, threads: object | None) -> None: ...

    def intersect(self, origins: numpy.ndarray, directions: numpy.ndarray, tmin: float | numpy.ndarray, tmax: float | numpy.ndarray, mask: int, threads: object | None, ray_order: str = ...) -> tuple: ...

    def occluded(self, origins: numpy.ndarray, directions: numpy.ndarray, tmin: float | numpy.ndarray, tmax: float | numpy.ndarray, mask: int, threads: object | None, ray_order: str = ...) -> object: ...

    def closest_point(self, points: numpy.ndarray, max_distance: float, mask: int, threads: object | None) -> tuple: ...

    def overlap_box(self, lo: numpy.ndarray, hi: numpy.ndarray, mask: int, threads: object | None) -> tuple: ...

    def overlap_sphere(self, centers: numpy.ndarray, radii: float | numpy.ndarray, mask: int, threads: object | None) -> tuple: ...

    def __len__(self) -> int: ...

class DynamicTree:
    def __init__(self, margin: float) -> None: ...

    def insert(self, lo: numpy.ndarray, hi: numpy.ndarray) -> object: ...

    def remove(self, handles: Annotated[NDArray[numpy.int64], dict(shape=(None,), device='cpu', writable=False)]) -> None: ...

    def move(self, handles: Annotated[NDArray[numpy.int64], dict(shape=(None,), device='cpu', writable=False)], lo: numpy.ndarray, hi: numpy.ndarray) -> object: ...

    def query(self, lo: numpy.ndarray, hi: numpy.ndarray) -> tuple: ...

    def pairs(self) -> object: ...

    def box(self, handle: int) -> tuple: ...

    def rebuild(self, threads: object | None) -> None: ...

    def height(self) -> int: ...

    def check(self) -> "std::__cxx11::basic_string<char, std::char_traits<char>, std::allocator<char> >": ...

    def __len__(self) -> int: ...
