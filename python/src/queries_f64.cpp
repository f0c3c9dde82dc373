// The geometry queries over MeshBvhF64 (queries.hpp).
#include "queries.hpp"

namespace boxwood::python {
void register_queries_f64(nb::module_& m) { register_queries<double>(m); }
}  // namespace boxwood::python
