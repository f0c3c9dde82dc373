// What a BVH file's header says (io/serialize.hpp), so the Python layer can pick MeshBvhF32 or MeshBvhF64.
#include <nanobind/stl/string.h>

#include "boxwood/io/serialize.hpp"
#include "common.hpp"

namespace boxwood::python {

namespace {
nb::dict info_dict(const FileInfo& info) {
    nb::dict d;
    d["version"] = info.version;
    d["dtype"] = info.scalar == ScalarType::float32 ? "float32" : "float64";
    d["nodes"] = info.node_count;
    d["triangles"] = info.triangle_count;
    d["metadata_bytes"] = info.metadata_bytes;
    d["file_bytes"] = info.file_bytes;
    return d;
}
}  // namespace

void register_serialize(nb::module_& m) {
    m.def(
        "file_info",
        [](nb::handle buffer) {
            Py_buffer view;
            if (PyObject_GetBuffer(buffer.ptr(), &view, PyBUF_C_CONTIGUOUS) != 0) throw nb::python_error();
            FileInfo info;
            try {
                info = read_file_info({static_cast<const std::byte*>(view.buf), std::size_t(view.len)});
            } catch (...) {
                PyBuffer_Release(&view);
                throw;
            }
            PyBuffer_Release(&view);
            return info_dict(info);
        },
        nb::arg("buffer"), "The header of a BVH file held in a buffer (header checks only).");
    m.def(
        "file_info_path",
        [](const std::string& path) {
            try {
                const MappedFile file(path);
                return info_dict(read_file_info(file.bytes()));
            } catch (const std::runtime_error& e) {
                throw OsError(e.what());
            }
        },
        nb::arg("path"), "The header of a BVH file (header checks only).");
}

}  // namespace boxwood::python
