// MeshBvh<double> bound as boxwood._core.MeshBvhF64.
#include "mesh_bvh.hpp"

namespace boxwood::python {
void register_mesh_bvh_f64(nb::module_& m) { register_mesh_bvh<double>(m, "MeshBvhF64"); }
}  // namespace boxwood::python
