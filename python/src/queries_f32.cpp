// The geometry queries over MeshBvhF32 (queries.hpp).
#include "queries.hpp"

namespace boxwood::python {
void register_queries_f32(nb::module_& m) { register_queries<float>(m); }
bool collide_f32(nb::handle a, nb::handle b, nb::handle ia, nb::handle ib, const std::optional<std::array<double, 12>>& rows,
                 bool first_only, bool self, nb::handle faces, nb::handle threads, nb::object& out) {
    return detail_py::collide_if<float>(a, b, ia, ib, rows, first_only, self, faces, threads, out);
}
}  // namespace boxwood::python
