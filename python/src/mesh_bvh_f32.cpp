// MeshBvh<float> bound as boxwood._core.MeshBvhF32.
#include "mesh_bvh.hpp"

namespace boxwood::python {
void register_mesh_bvh_f32(nb::module_& m) { register_mesh_bvh<float>(m, "MeshBvhF32"); }
}  // namespace boxwood::python
