// The geometry queries over MeshBvhF32 (queries.hpp).
#include "queries.hpp"

namespace boxwood::python {
void register_queries_f32(nb::module_& m) { register_queries<float>(m); }
}  // namespace boxwood::python
