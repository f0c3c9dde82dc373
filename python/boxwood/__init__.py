"""boxwood: bounding volume hierarchies for ray tracing and geometry queries.

    import boxwood
    bvh = boxwood.BVH(vertices, faces)        # (N,3) float, (M,3) int; or BVH.from_trimesh / from_open3d
    hits = bvh.intersect(origins, directions) # hits.t, hits.prim_id, hits.u, hits.v (inf / -1 on a miss)
    bvh.save("mesh.bvh"); bvh = boxwood.load("mesh.bvh")
    with boxwood.threads(4): ...              # or boxwood.set_num_threads(4), threads= on any call
    bvh.closest_point(p), bvh.signed_distance(p), bvh.overlap_box(lo, hi), boxwood.collide(a, b), ...
    boxwood.Scene() (instances of BVHs), boxwood.DynamicTree() (broad phase), bvh.refit / bvh.update
"""
from .bvh import BUILDERS, BVH, OPTIMIZERS, QUALITIES, Hit, Hits, load
from .dynamic import DynamicTree
from .instances import Scene
from .queries import collide, distance
from .results import ClosestPoints, MeshDistance, SceneClosestPoints, SceneHits
from .threads import get_num_threads, set_num_threads, threads

__all__ = ["BVH", "Hit", "Hits", "BUILDERS", "OPTIMIZERS", "QUALITIES", "load", "get_num_threads",
           "set_num_threads", "threads", "Scene", "DynamicTree", "collide", "distance", "ClosestPoints",
           "SceneHits", "SceneClosestPoints", "MeshDistance", "__version__"]
__version__ = "0.1.0"
