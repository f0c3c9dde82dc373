"""boxwood's C++ core (use the boxwood package, not this module directly)"""

from typing import Annotated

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
    def __init__(self, vertices: Annotated[NDArray, dict(device='cpu', writable=False)], faces: Annotated[NDArray, dict(device='cpu', writable=False)], builder: str | None, optimizer: str | None, quality: str | None, settings: dict, threads: object | None) -> None: ...

    def intersect(self, origins: Annotated[NDArray, dict(device='cpu', writable=False)], directions: Annotated[NDArray, dict(device='cpu', writable=False)], tmin: Annotated[NDArray, dict(device='cpu', writable=False)], tmax: Annotated[NDArray, dict(device='cpu', writable=False)], t: Annotated[NDArray[numpy.float32], dict(shape=(None,), order='C', device='cpu')], prim_id: Annotated[NDArray[numpy.int32], dict(shape=(None,), order='C', device='cpu')], u: Annotated[NDArray[numpy.float32], dict(shape=(None,), order='C', device='cpu')], v: Annotated[NDArray[numpy.float32], dict(shape=(None,), order='C', device='cpu')], threads: object | None, counters: object | None, points: object | None, normals: object | None) -> None: ...

    def occluded(self, origins: Annotated[NDArray, dict(device='cpu', writable=False)], directions: Annotated[NDArray, dict(device='cpu', writable=False)], tmin: Annotated[NDArray, dict(device='cpu', writable=False)], tmax: Annotated[NDArray, dict(device='cpu', writable=False)], out: Annotated[NDArray[numpy.bool_], dict(shape=(None,), order='C', device='cpu')], threads: object | None, counters: object | None) -> None: ...

    def stats(self, overlap: bool = ...) -> dict: ...

    def bounds(self) -> tuple: ...

    def set_recipe(self, builder: str | None, optimizer: str | None, quality: str | None, settings: dict, build_ms: float, threads: int) -> None: ...

    def to_bytes(self, metadata: str) -> bytes: ...

    def save(self, path: str, metadata: str) -> None: ...

    @staticmethod
    def from_buffer(buffer: object) -> tuple:
        """(tree, metadata bytes) from a buffer holding a BVH file"""

    @staticmethod
    def from_file(path: str) -> tuple:
        """(tree, metadata bytes) from a BVH file, memory-mapped"""

    def __len__(self) -> int: ...

class MeshBvhF64:
    def __init__(self, vertices: Annotated[NDArray, dict(device='cpu', writable=False)], faces: Annotated[NDArray, dict(device='cpu', writable=False)], builder: str | None, optimizer: str | None, quality: str | None, settings: dict, threads: object | None) -> None: ...

    def intersect(self, origins: Annotated[NDArray, dict(device='cpu', writable=False)], directions: Annotated[NDArray, dict(device='cpu', writable=False)], tmin: Annotated[NDArray, dict(device='cpu', writable=False)], tmax: Annotated[NDArray, dict(device='cpu', writable=False)], t: Annotated[NDArray[numpy.float64], dict(shape=(None,), order='C', device='cpu')], prim_id: Annotated[NDArray[numpy.int32], dict(shape=(None,), order='C', device='cpu')], u: Annotated[NDArray[numpy.float64], dict(shape=(None,), order='C', device='cpu')], v: Annotated[NDArray[numpy.float64], dict(shape=(None,), order='C', device='cpu')], threads: object | None, counters: object | None, points: object | None, normals: object | None) -> None: ...

    def occluded(self, origins: Annotated[NDArray, dict(device='cpu', writable=False)], directions: Annotated[NDArray, dict(device='cpu', writable=False)], tmin: Annotated[NDArray, dict(device='cpu', writable=False)], tmax: Annotated[NDArray, dict(device='cpu', writable=False)], out: Annotated[NDArray[numpy.bool_], dict(shape=(None,), order='C', device='cpu')], threads: object | None, counters: object | None) -> None: ...

    def stats(self, overlap: bool = ...) -> dict: ...

    def bounds(self) -> tuple: ...

    def set_recipe(self, builder: str | None, optimizer: str | None, quality: str | None, settings: dict, build_ms: float, threads: int) -> None: ...

    def to_bytes(self, metadata: str) -> bytes: ...

    def save(self, path: str, metadata: str) -> None: ...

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
