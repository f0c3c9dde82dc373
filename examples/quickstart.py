import numpy as np
import boxwood

# A unit square in the z = 0 plane, as two triangles.
vertices = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], dtype=np.float32)
faces = np.array([[0, 1, 2], [0, 2, 3]], dtype=np.int32)
bvh = boxwood.BVH(vertices, faces)

origins = np.array([[0.25, 0.5, 1.0], [2.0, 2.0, 1.0]], dtype=np.float32)
directions = np.array([[0, 0, -1], [0, 0, -1]], dtype=np.float32)
hits = bvh.intersect(origins, directions)
print(hits.t, hits.prim_id)                 # [ 1. inf] [ 1 -1]
print(bvh.occluded(origins, directions))    # [ True False]
print(bvh.stats()["sah_cost"])
closest = bvh.closest_point(np.array([[2.0, 0.5, 0.0]], dtype=np.float32))
print(closest.distance, closest.prim_id)    # [1.] [0]
