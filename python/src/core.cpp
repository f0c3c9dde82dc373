// boxwood._core: the nanobind module. Arrays in, arrays out; the GIL is released around every build and
// batch query. Results are NumPy arrays made here (NumPy's C API, this source alone), or a caller's `out=`
// arrays that python/boxwood/bvh.py checks and passes in.
//
// Each capability is bound in its own source (threads.cpp, mesh_bvh_f32.cpp / mesh_bvh_f64.cpp over
// mesh_bvh.hpp, serialize.cpp) through a register_* function declared in common.hpp; a new binding adds a
// source to python/CMakeLists.txt and one call below.
#include <nanobind/nanobind.h>
#include <nanobind/stl/array.h>
#include <nanobind/stl/optional.h>
#include <nanobind/stl/string.h>

// NumPy's C API, in this source alone (common.hpp's detail_numpy declares what the others use of it).
#define NPY_NO_DEPRECATED_API NPY_1_7_API_VERSION
#include <numpy/arrayobject.h>

#include <bit>
#include <cstring>
#include <string>
#include <vector>

#include "boxwood/input.hpp"
#include "common.hpp"

namespace boxwood::python {

Kind dtype_kind(const AnyArray& a) {
    const nb::dlpack::dtype d = a.dtype();
    if (d == nb::dtype<float>()) return Kind::f32;
    if (d == nb::dtype<double>()) return Kind::f64;
    if (d == nb::dtype<std::int32_t>()) return Kind::i32;
    if (d == nb::dtype<std::int64_t>()) return Kind::i64;
    if (d == nb::dtype<std::uint32_t>()) return Kind::u32;
    return Kind::other;
}

namespace {
// The DLPack dtype of a buffer's format, for the native byte order and the plain scalar formats; false otherwise.
bool buffer_dtype(const Py_buffer& v, nb::dlpack::dtype& out) {
    static_assert(std::endian::native == std::endian::little, "'<' is read as the native order");
    const char* f = v.format ? v.format : "B";
    if (*f == '@' || *f == '=' || *f == '<') ++f;
    if (f[0] == '\0' || f[1] != '\0') return false;  // '>' / '!', structs, sub-arrays
    using C = nb::dlpack::dtype_code;
    C code;
    switch (*f) {
        case 'e': case 'f': case 'd': code = C::Float; break;
        case 'b': case 'h': case 'i': case 'l': case 'q': code = C::Int; break;
        case 'B': case 'H': case 'I': case 'L': case 'Q': code = C::UInt; break;
        case '?': code = C::Bool; break;
        default: return false;
    }
    out = nb::dlpack::dtype{std::uint8_t(code), std::uint8_t(8 * v.itemsize), 1};
    return true;
}
}  // namespace

bool BufferArray::acquire_numpy(nb::handle src, bool writable) noexcept {
    if (!PyArray_Check(src.ptr())) return false;
    auto* a = reinterpret_cast<PyArrayObject*>(src.ptr());
    const PyArray_Descr* d = PyArray_DESCR(a);
    const npy_intp size = PyArray_ITEMSIZE(a);
    if (!PyArray_ISNOTSWAPPED(a) || (writable && !PyArray_ISWRITEABLE(a)) || size <= 0) return false;
    // The dtypes buffer_dtype reads from a format: float16/32/64, signed and unsigned integers, bool.
    using C = nb::dlpack::dtype_code;
    C code;
    switch (d->kind) {
        case 'f': code = C::Float; if (size != 2 && size != 4 && size != 8) return false; break;
        case 'i': code = C::Int; break;
        case 'u': code = C::UInt; break;
        case 'b': code = C::Bool; break;
        default: return false;
    }
    if ((code == C::Int || code == C::UInt) && size != 1 && size != 2 && size != 4 && size != 8) return false;
    const int ndim = PyArray_NDIM(a);
    const npy_intp* strides = PyArray_STRIDES(a);
    for (int i = 0; i < ndim; ++i)
        if (strides[i] % size != 0) return false;
    static_assert(sizeof(npy_intp) == sizeof(Py_ssize_t));
    view_ = Py_buffer{};
    view_.buf = PyArray_DATA(a);
    view_.obj = src.ptr();
    Py_INCREF(view_.obj);
    view_.len = PyArray_NBYTES(a);
    view_.itemsize = size;
    view_.readonly = !PyArray_ISWRITEABLE(a);
    view_.ndim = ndim;
    view_.shape = reinterpret_cast<Py_ssize_t*>(PyArray_DIMS(a));
    view_.strides = reinterpret_cast<Py_ssize_t*>(PyArray_STRIDES(a));
    dtype_ = nb::dlpack::dtype{std::uint8_t(code), std::uint8_t(8 * size), 1};
    held_ = direct_ = true;
    return true;
}

bool BufferArray::acquire(nb::handle src, bool writable, std::uint8_t flags, nb::detail::cleanup_list* cleanup) noexcept {
    release();
    array_ = {};
    if (acquire_numpy(src, writable)) return true;
    if (PyObject_CheckBuffer(src.ptr())) {
        if (PyObject_GetBuffer(src.ptr(), &view_, PyBUF_RECORDS_RO | (writable ? PyBUF_WRITABLE : 0)) == 0) {
            held_ = true;
            bool usable = view_.itemsize > 0 && buffer_dtype(view_, dtype_) && (view_.ndim == 0 || view_.strides);
            for (int i = 0; usable && i < view_.ndim; ++i) usable = view_.strides[i] % view_.itemsize == 0;
            if (usable) return true;
            release();
        } else {
            PyErr_Clear();
        }
    }
    if (writable) return false;  // outputs are NumPy arrays the Python layer made or checked
    nb::detail::make_caster<nb::ndarray<nb::ro, nb::device::cpu>> caster;
    if (!caster.from_python(src, flags, cleanup)) return false;
    array_ = std::move(caster.value);
    return true;
}

namespace detail_numpy {
namespace {
// NumPy's type number for a result dtype.
int type_number(nb::dlpack::dtype as) {
    using C = nb::dlpack::dtype_code;
    if (as.lanes == 1) {
        const bool one = as.bits == 8, two = as.bits == 16, four = as.bits == 32, eight = as.bits == 64;
        if (as.code == std::uint8_t(C::Float))
            if (two || four || eight) return two ? NPY_FLOAT16 : four ? NPY_FLOAT32 : NPY_FLOAT64;
        if (as.code == std::uint8_t(C::Int))
            if (one || two || four || eight) return one ? NPY_INT8 : two ? NPY_INT16 : four ? NPY_INT32 : NPY_INT64;
        if (as.code == std::uint8_t(C::UInt))
            if (one || two || four || eight) return one ? NPY_UINT8 : two ? NPY_UINT16 : four ? NPY_UINT32 : NPY_UINT64;
        if (as.code == std::uint8_t(C::Bool) && one) return NPY_BOOL;
    }
    throw std::logic_error("small_numpy: unsupported result dtype");
}
}  // namespace

nb::object new_array(std::size_t rows, std::size_t cols, nb::dlpack::dtype as, void** data) {
    npy_intp shape[2] = {npy_intp(rows), npy_intp(cols)};
    nb::object array = nb::steal(PyArray_SimpleNew(cols ? 2 : 1, shape, type_number(as)));
    if (!array.is_valid()) throw nb::python_error();
    *data = PyArray_DATA(reinterpret_cast<PyArrayObject*>(array.ptr()));
    return array;
}

nb::object small_numpy(const void* data, std::size_t bytes, std::size_t rows, std::size_t cols, nb::dlpack::dtype as) {
    void* out = nullptr;
    nb::object array = new_array(rows, cols, as, &out);
    if (std::size_t(PyArray_NBYTES(reinterpret_cast<PyArrayObject*>(array.ptr()))) != bytes)
        throw std::logic_error("small_numpy: the new array's size differs from the result's");
    if (bytes > 0) std::memcpy(out, data, bytes);
    return array;
}

void import_api() {
    if (_import_array() < 0) throw nb::python_error();
}
}  // namespace detail_numpy

std::optional<std::array<double, 12>> read_placement(nb::handle h, nb::handle convert) {
    if (h.is_none()) return std::nullopt;
    // Not nb::ndarray: its import goes through __dlpack__, a capsule and a few attribute lookups, a fifth of a
    // call that finds nothing. Anything else (tuples, other dtypes) is converted or cast.
    BufferArray a;
    if (!PyObject_CheckBuffer(h.ptr()) || !a.acquire(h, false, 0, nullptr) || a.ndim() != 2 || a.dtype() != nb::dtype<double>()) {
        if (convert.is_valid()) return read_placement(convert(h));
        return nb::cast<std::array<double, 12>>(h);
    }
    const std::size_t rows = a.shape(0), cols = a.shape(1);
    if (!((rows == 3 || rows == 4) && cols == 4))
        throw nb::value_error(("transform must have shape (3, 4) or (4, 4), got (" + std::to_string(rows) + ", " +
                               std::to_string(cols) + ")").c_str());
    auto at = [&](std::size_t r, std::size_t c) {
        double x;
        std::memcpy(&x, static_cast<const double*>(a.data()) + std::int64_t(r) * a.stride(0) + std::int64_t(c) * a.stride(1),
                    sizeof x);
        return x;
    };
    if (rows == 4 && !(at(3, 0) == 0.0 && at(3, 1) == 0.0 && at(3, 2) == 0.0 && at(3, 3) == 1.0))
        throw nb::value_error("transform: a (4, 4) matrix must be affine (last row 0, 0, 0, 1)");
    std::array<double, 12> out;
    for (std::size_t r = 0; r < 3; ++r)
        for (std::size_t c = 0; c < 4; ++c) out[4 * r + c] = at(r, c);
    return out;
}

namespace {
// What boxwood.collide needs of the Python layer, looked up once and kept for the life of the process (never
// released, as in detail_numpy): the BVH class, its conversions of a transform and of a thread count (for the
// inputs the core does not read itself: lists, other dtypes, NumPy integers), and the attribute names.
struct CollideNames {
    PyObject* bvh_class;
    PyObject* transform_arg;
    PyObject* threads_arg;
    PyObject* impl;
    PyObject* faces;
};
const CollideNames& collide_names() {
    static const CollideNames names = [] {
        const nb::module_ bvh = nb::module_::import_("boxwood.bvh");
        return CollideNames{nb::object(bvh.attr("BVH")).release().ptr(), nb::object(bvh.attr("_transform_arg")).release().ptr(),
                            nb::object(bvh.attr("_threads")).release().ptr(), PyUnicode_InternFromString("_impl"),
                            PyUnicode_InternFromString("_faces")};
    }();
    return names;
}

// boxwood.collide itself, with the checks a Python wrapper made: between meshes apart the whole call is
// overhead (a kernel of tens of nanoseconds), and the wrapper was a third of it.
nb::object collide(nb::handle a, nb::handle b, nb::handle transform, nb::handle first_only, nb::handle threads) {
    const CollideNames& names = collide_names();
    const int a_is = PyObject_IsInstance(a.ptr(), names.bvh_class), b_is = PyObject_IsInstance(b.ptr(), names.bvh_class);
    if (a_is < 0 || b_is < 0) throw nb::python_error();
    if (!a_is || !b_is) throw nb::type_error("a and b must be boxwood.BVH objects");
    const nb::object ia = nb::steal(PyObject_GetAttr(a.ptr(), names.impl));
    const nb::object ib = nb::steal(PyObject_GetAttr(b.ptr(), names.impl));
    if (!ia.is_valid() || !ib.is_valid()) throw nb::python_error();
    const int first = PyObject_IsTrue(first_only.ptr());
    if (first < 0) throw nb::python_error();
    const bool self = a.is(b) && transform.is_none();
    nb::object faces = nb::none();
    if (self) {
        faces = nb::steal(PyObject_GetAttr(a.ptr(), names.faces));
        if (!faces.is_valid()) throw nb::python_error();
    }
    nb::object count = nb::borrow(threads);
    if (!threads.is_none() && !PyLong_CheckExact(threads.ptr())) count = nb::handle(names.threads_arg)(threads);
    resolve_threads(count);  // checked before the answer between meshes apart, as in every call
    const std::optional<std::array<double, 12>> rows = read_placement(transform, names.transform_arg);
    nb::object out;
    if (collide_f32(a, b, ia, ib, rows, first != 0, self, faces, count, out) ||
        collide_f64(a, b, ia, ib, rows, first != 0, self, faces, count, out))
        return out;
    throw nb::type_error("a and b must be boxwood.BVH objects");
}

constexpr const char* collide_doc = R"(The pairs of intersecting triangles of two meshes (touching counts), as a (K, 2) int32 array of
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
    ValueError: a singular or non-finite transform, or BVHs of different dtypes.)";
}  // namespace

namespace {
template <class Names>
std::string joined(const Names& names) {
    std::string out;
    for (const auto& [kind, text] : names) out += (out.empty() ? "'" : ", '") + std::string(text) + "'";
    return out;
}
}  // namespace

template <class T>
BuildRecipe<T> make_recipe(const std::optional<std::string>& builder, const std::optional<std::string>& optimizer,
                           const std::optional<std::string>& quality, const nb::dict& settings) {
    BuildRecipe<T> r;
    if (quality) {
        const auto q = parse_quality(*quality);
        if (!q) throw nb::value_error(("unknown quality '" + *quality + "'; available: " + joined(quality_names)).c_str());
        r = preset<T>(*q);
    }
    if (builder) {
        const auto k = parse_builder(*builder);
        if (!k) throw nb::value_error(("unknown builder '" + *builder + "'; available: " + joined(builder_names)).c_str());
        r.builder = *k;
    }
    if (optimizer) {
        const auto k = parse_optimizer(*optimizer);
        if (!k) throw nb::value_error(("unknown optimizer '" + *optimizer + "'; available: " + joined(optimizer_names)).c_str());
        r.optimizer = *k;
    }
    const BuilderKind b = r.builder;
    const bool binned = b == BuilderKind::binned_sah, sweep = b == BuilderKind::sweep_sah;
    const bool spatial = b == BuilderKind::spatial_split, hlbvh = b == BuilderKind::hlbvh;
    const bool treelet = r.optimizer == OptimizerKind::treelet;
    auto only_for = [&](const std::string& key, bool ok, const char* which) {
        if (!ok) throw nb::value_error((key + " applies to builder " + which + ", not '" + std::string(name(b)) + "'").c_str());
    };
    auto count = [](const std::string& key, nb::handle value) {
        const long n = nb::cast<long>(value);
        if (n < 0) throw nb::value_error((key + " must be >= 0").c_str());
        return std::size_t(n);
    };
    for (auto [key_obj, value] : settings) {
        const std::string key = nb::cast<std::string>(key_obj);
        if (key == "bin_count") {
            // Object-split bins: the top-down SAH's, the spatial split builder's, and HLBVH's top over clusters.
            only_for(key, binned || spatial || hlbvh, "'binned_sah', 'spatial_split' or 'hlbvh'");
            r.binned_sah.bin_count = r.spatial_split.bin_count = r.hlbvh.top_bin_count = count(key, value);
        } else if (key == "min_leaf_size") {
            only_for(key, binned || sweep || spatial, "'binned_sah', 'sweep_sah' or 'spatial_split'");
            r.binned_sah.min_leaf_size = r.sweep_sah.min_leaf_size = r.spatial_split.min_leaf_size = count(key, value);
        } else if (key == "max_leaf_size") {
            r.binned_sah.max_leaf_size = r.sweep_sah.max_leaf_size = r.spatial_split.max_leaf_size =
                r.collapse.max_leaf_size = count(key, value);
        } else if (key == "traversal_cost" || key == "intersection_cost") {
            const float c = nb::cast<float>(value);
            for (SahCost* sah : {&r.binned_sah.sah, &r.sweep_sah.sah, &r.spatial_split.sah, &r.collapse.sah,
                                 &r.reinsertion.sah, &r.treelet.collapse.sah})
                (key == "traversal_cost" ? sah->traversal_cost : sah->intersection_cost) = c;
        } else if (key == "search_radius") {
            only_for(key, b == BuilderKind::ploc, "'ploc'");
            r.ploc.search_radius = count(key, value);
        } else if (key == "morton_bits") {
            only_for(key, b == BuilderKind::lbvh || b == BuilderKind::ploc || hlbvh, "'lbvh', 'ploc' or 'hlbvh'");
            const long bits = nb::cast<long>(value);
            if (bits != 30 && bits != 63) throw nb::value_error("morton_bits must be 30 or 63");
            r.lbvh.bits = r.ploc.bits = r.hlbvh.lbvh.bits = bits == 30 ? MortonBits::b30 : MortonBits::b63;
        } else if (key == "spatial_bin_count") {
            only_for(key, spatial, "'spatial_split'");
            r.spatial_split.spatial_bin_count = count(key, value);
        } else if (key == "alpha") {
            only_for(key, spatial, "'spatial_split'");
            r.spatial_split.alpha = nb::cast<double>(value);
        } else if (key == "max_growth") {
            only_for(key, spatial, "'spatial_split'");
            r.spatial_split.max_growth = nb::cast<double>(value);
        } else if (key == "unsplit") {
            only_for(key, spatial, "'spatial_split'");
            r.spatial_split.unsplit = nb::cast<bool>(value);
        } else if (key == "top_bits") {
            only_for(key, hlbvh, "'hlbvh'");
            const long bits = nb::cast<long>(value);
            if (bits < 0) throw nb::value_error("top_bits must be in [3, 30]");
            r.hlbvh.top_bits = unsigned(bits);
        } else if (key == "wide_cut") {
            const std::string cut = nb::cast<std::string>(value);
            if (cut == "auto") r.wide_cut = WideCut::automatic;
            else if (cut == "greedy") r.wide_cut = WideCut::greedy;
            else if (cut == "optimal") r.wide_cut = WideCut::optimal;
            else throw nb::value_error(("wide_cut must be 'auto', 'greedy' or 'optimal', got '" + cut + "'").c_str());
        } else if (key == "treelet_leaves" || key == "treelet_iterations" || key == "min_subtree_prims") {
            if (!treelet)
                throw nb::value_error((key + " applies to optimize='treelet', not '" + std::string(name(r.optimizer)) + "'").c_str());
            const std::size_t n = count(key, value);
            (key == "treelet_leaves" ? r.treelet.treelet_leaves
             : key == "treelet_iterations" ? r.treelet.iterations : r.treelet.min_subtree_prims) = n;
        } else {
            throw nb::value_error(("unknown setting '" + key + "'").c_str());
        }
    }
    return r;
}
template BuildRecipe<float> make_recipe<float>(const std::optional<std::string>&, const std::optional<std::string>&,
                                               const std::optional<std::string>&, const nb::dict&);
template BuildRecipe<double> make_recipe<double>(const std::optional<std::string>&, const std::optional<std::string>&,
                                                 const std::optional<std::string>&, const nb::dict&);

}  // namespace boxwood::python

NB_MODULE(_core, m) {
    namespace nb = nanobind;
    namespace bp = boxwood::python;
    m.doc() = "boxwood's C++ core (use the boxwood package, not this module directly)";
    bp::detail_numpy::import_api();
    nb::register_exception_translator([](const std::exception_ptr& p, void*) {
        try {
            std::rethrow_exception(p);
        } catch (const std::invalid_argument& e) {  // InputError, SerializeError and config validation
            PyErr_SetString(PyExc_ValueError, e.what());
        } catch (const bp::OsError& e) {
            PyErr_SetString(PyExc_OSError, e.what());
        } catch (const std::out_of_range& e) {
            PyErr_SetString(PyExc_IndexError, e.what());
        } catch (const std::logic_error& e) {  // e.g. a Scene queried before commit()
            PyErr_SetString(PyExc_RuntimeError, e.what());
        }
    });
    auto names = [](const auto& table) {
        nb::list out;
        for (const auto& [kind, text] : table) out.append(std::string(text));
        return out;
    };
    m.attr("BUILDERS") = names(boxwood::builder_names);
    nb::list optimizers;
    for (const auto& [kind, text] : boxwood::optimizer_names)
        if (kind != boxwood::OptimizerKind::none) optimizers.append(std::string(text));
    m.attr("OPTIMIZERS") = optimizers;
    m.attr("QUALITIES") = names(boxwood::quality_names);

    bp::register_threads(m);
    bp::register_mesh_bvh_f32(m);
    bp::register_mesh_bvh_f64(m);
    bp::register_serialize(m);
    bp::register_queries_f32(m);
    bp::register_queries_f64(m);
    using namespace nb::literals;
    m.def("collide", &bp::collide, "a"_a, "b"_a, "transform"_a.none() = nb::none(), "first_only"_a = false,
          "threads"_a.none() = nb::none(),
          nb::sig("def collide(a: object, b: object, transform: object | None = None, first_only: bool = False, "
                  "threads: int | None = None) -> numpy.ndarray"),
          bp::collide_doc);
    bp::register_scene(m);
    bp::register_dynamic_tree(m);
}
