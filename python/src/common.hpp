// Shared by the binding sources of boxwood._core: reading NumPy/DLPack arrays of any supported dtype and
// strides, the process's thread pool, and the build recipe parsed from Python arguments. Each capability is
// bound in its own source file by a register_* function (declared at the end) that core.cpp calls.
#pragma once

#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>

#include <array>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <memory>
#include <vector>
#include <optional>
#include <stdexcept>
#include <string>
#include <type_traits>

#include "boxwood/build/builder.hpp"
#include "boxwood/parallel/thread_pool.hpp"
#include "boxwood/traverse/batch.hpp"

namespace boxwood::python {

namespace nb = nanobind;

// ---- the thread pool (threads.cpp) ----

// The pool that queries and builds run on. A call holds a lease (the shared_ptr) for its duration, so
// set_num_threads can swap in a pool of another size at any time: running calls finish on the old pool,
// which is destroyed when the last of them returns.
std::shared_ptr<ThreadPool> pool_lease();
void set_pool_size(std::size_t threads);  // 0: one per hardware thread
std::size_t pool_size();

// threads=None -> 0 (the whole pool), threads=k -> k (>= 1).
std::size_t resolve_threads(nb::handle threads);

// A ray batch's options from its Python arguments: threads as resolve_threads, ray_order "auto", "input" or
// "sorted" (traverse/ray_order.hpp; anything else: ValueError).
BatchOptions batch_options(nb::handle threads, const std::string& ray_order);

// ---- input arrays ----

// An array argument read through the buffer protocol: NumPy answers PyObject_GetBuffer in a fraction of the time
// nanobind's ndarray import takes (DLPack: __dlpack__ called with keywords, a capsule, reference counts), which
// was most of a call of one ray (five to eight array arguments). Objects without a usable buffer (DLPack-only
// producers, byte-swapped or oddly strided views) go through nb::ndarray as before. The interface is the
// nb::ndarray one the bindings read: ndim, shape, stride (in elements), data, itemsize, dtype.
class BufferArray {
public:
    BufferArray() = default;
    BufferArray(const BufferArray&) = delete;
    BufferArray& operator=(const BufferArray&) = delete;
    BufferArray(BufferArray&& o) noexcept
        : view_(o.view_), held_(o.held_), direct_(o.direct_), dtype_(o.dtype_), array_(std::move(o.array_)) {
        o.held_ = false;
    }
    BufferArray& operator=(BufferArray&& o) noexcept {
        if (this != &o) {
            release();
            view_ = o.view_, held_ = o.held_, direct_ = o.direct_, dtype_ = o.dtype_, array_ = std::move(o.array_);
            o.held_ = false;
        }
        return *this;
    }
    ~BufferArray() { release(); }

    // Reads `src` (writable: asks for a writable buffer). False when it is not an array either way. A NumPy
    // array of a plain native dtype is read from its own fields (the view filled in here, a reference held):
    // the buffer protocol's export of one cost about a tenth of a microsecond, several per small call.
    bool acquire(nb::handle src, bool writable, std::uint8_t flags, nb::detail::cleanup_list* cleanup) noexcept;

    [[nodiscard]] std::size_t ndim() const { return held_ ? std::size_t(view_.ndim) : array_.ndim(); }
    [[nodiscard]] std::size_t shape(std::size_t i) const { return held_ ? std::size_t(view_.shape[i]) : array_.shape(i); }
    [[nodiscard]] std::int64_t stride(std::size_t i) const {
        return held_ ? std::int64_t(view_.strides[i] / view_.itemsize) : array_.stride(i);
    }
    [[nodiscard]] const void* data() const { return held_ ? view_.buf : array_.data(); }
    // A writable acquire's data (only buffers are taken for writing).
    [[nodiscard]] void* mutable_data() const { return view_.buf; }
    [[nodiscard]] std::size_t itemsize() const { return held_ ? std::size_t(view_.itemsize) : array_.itemsize(); }
    [[nodiscard]] nb::dlpack::dtype dtype() const { return held_ ? dtype_ : array_.dtype(); }

private:
    void release() noexcept {
        if (held_) {
            if (direct_) Py_DECREF(view_.obj);
            else PyBuffer_Release(&view_);
        }
        held_ = direct_ = false;
    }
    bool acquire_numpy(nb::handle src, bool writable) noexcept;  // core.cpp: the NumPy fields into view_
    Py_buffer view_{};
    bool held_ = false, direct_ = false;
    nb::dlpack::dtype dtype_{};
    nb::ndarray<nb::ro, nb::device::cpu> array_;
};
using AnyArray = BufferArray;

// A writable, C-contiguous 1-D output array of T, the caller's (see OutArray).
template <class T>
class Out1D {
public:
    bool acquire(nb::handle src, std::uint8_t flags, nb::detail::cleanup_list* cleanup) noexcept {
        if (!array_.acquire(src, true, flags, cleanup)) return false;
        const nb::dlpack::dtype want = nb::dtype<T>();
        return array_.ndim() == 1 && array_.dtype() == want && array_.itemsize() == sizeof(T) &&
               (array_.shape(0) <= 1 || array_.stride(0) == 1);
    }
    [[nodiscard]] std::size_t shape(std::size_t) const { return array_.shape(0); }
    [[nodiscard]] T* data() const { return static_cast<T*>(array_.mutable_data()); }

private:
    BufferArray array_;
};
template <class T>
using OutN3 = nb::ndarray<T, nb::shape<-1, 3>, nb::c_contig, nb::device::cpu>;

namespace detail_numpy {
// A new C-contiguous NumPy array of `as` (uninitialised), rows long (rows x cols when cols > 0), its data in
// *data. Call with the GIL held.
nb::object new_array(std::size_t rows, std::size_t cols, nb::dlpack::dtype as, void** data);
}  // namespace detail_numpy

// An output array of n elements: the caller's (read as Out1D reads it; a TypeError naming `name` otherwise, or a
// ValueError when its length is not n), or, given None, a new one (NumPy's allocation from C: four numpy.empty
// calls from Python were a fifth of a call of one ray).
template <class T>
struct OutArray {
    Out1D<T> view;  // the caller's array, held while it is written
    nb::object array;
    T* data = nullptr;

    OutArray(nb::handle given, std::size_t n, const char* name) {
        if (given.is_none()) {
            void* p = nullptr;
            array = detail_numpy::new_array(n, 0, nb::dtype<T>(), &p);
            data = static_cast<T*>(p);
            return;
        }
        if (!view.acquire(given, 0, nullptr))
            throw nb::type_error((std::string(name) + " must be a writable, C-contiguous 1-D array of the tree's dtype")
                                     .c_str());
        if (view.shape(0) != n) throw nb::value_error("output arrays must match the ray count");
        array = nb::borrow(given);
        data = view.data();
    }
};

// A per-query scalar argument (tmin, tmax, radii): a Python float, read as itself (the Python layer passes
// scalars through, not a broadcast array: two array arguments fewer per ray call), or an array (BufferArray).
class IntervalArg {
public:
    bool acquire(nb::handle src, std::uint8_t flags, nb::detail::cleanup_list* cleanup) noexcept {
        scalar_ = PyFloat_CheckExact(src.ptr());
        if (scalar_) {
            value_ = PyFloat_AS_DOUBLE(src.ptr());
            return true;
        }
        return array_.acquire(src, false, flags, cleanup);
    }
    [[nodiscard]] bool scalar() const { return scalar_; }
    [[nodiscard]] const double* value() const { return &value_; }
    [[nodiscard]] const BufferArray& array() const { return array_; }

private:
    bool scalar_ = false;
    double value_ = 0.0;
    BufferArray array_;
};

enum class Kind { f32, f64, i32, i64, u32, other };
Kind dtype_kind(const AnyArray& a);

// Element (i, j) of a 2-D array of any supported dtype and strides, as T.
template <class T>
struct Strided2D {
    const std::uint8_t* data;
    std::int64_t s0, s1;  // strides in bytes
    Kind kind;

    T operator()(std::size_t i, std::size_t j) const {
        const std::uint8_t* p = data + std::int64_t(i) * s0 + std::int64_t(j) * s1;
        switch (kind) {
            case Kind::f32: return T(*reinterpret_cast<const float*>(p));
            case Kind::f64: return T(*reinterpret_cast<const double*>(p));
            case Kind::i32: return T(*reinterpret_cast<const std::int32_t*>(p));
            case Kind::i64: return T(*reinterpret_cast<const std::int64_t*>(p));
            default: return T(*reinterpret_cast<const std::uint32_t*>(p));
        }
    }
};

// Checks `a` is (n, 3) of a float (floating) or integer dtype and returns a reader for it.
template <class T>
Strided2D<T> view_n3(const AnyArray& a, const char* name, bool floating) {
    const Kind kind = dtype_kind(a);
    const bool ok = floating ? (kind == Kind::f32 || kind == Kind::f64)
                             : (kind == Kind::i32 || kind == Kind::i64 || kind == Kind::u32);
    if (!ok)
        throw nb::type_error((std::string(name) + (floating ? " must be float32 or float64" : " must be int32, int64 or uint32"))
                                 .c_str());
    if (a.ndim() != 2 || a.shape(1) != 3) throw nb::value_error((std::string(name) + " must have shape (n, 3)").c_str());
    const auto item = std::int64_t(a.itemsize());
    return {static_cast<const std::uint8_t*>(a.data()), a.stride(0) * item, a.stride(1) * item, kind};
}

// A 1-D float32/float64 array of length n (any stride, 0 included: broadcast scalars), read as T.
template <class T>
struct Strided1D {
    const std::uint8_t* data;
    std::int64_t s0;
    bool f64;
    T operator()(std::size_t i) const {
        const std::uint8_t* p = data + std::int64_t(i) * s0;
        return f64 ? T(*reinterpret_cast<const double*>(p)) : T(*reinterpret_cast<const float*>(p));
    }
};
template <class T>
Strided1D<T> view_n(const AnyArray& a, const char* name, std::size_t n) {
    const Kind kind = dtype_kind(a);
    if (kind != Kind::f32 && kind != Kind::f64)
        throw nb::type_error((std::string(name) + " must be float32 or float64").c_str());
    if (a.ndim() != 1 || a.shape(0) != n)
        throw nb::value_error((std::string(name) + " must have shape (n,) matching the rays").c_str());
    return {static_cast<const std::uint8_t*>(a.data()), a.stride(0) * std::int64_t(a.itemsize()), kind == Kind::f64};
}
// A scalar is every query's value (stride 0); an array must be (n,) as above.
template <class T>
Strided1D<T> view_n(const IntervalArg& a, const char* name, std::size_t n) {
    if (a.scalar()) return {reinterpret_cast<const std::uint8_t*>(a.value()), 0, true};
    return view_n<T>(a.array(), name, n);
}

// The transform argument of collide and distance: None (the identity), the 12 row-major values [M | t] that
// boxwood.bvh._placement makes of any (3, 4) or (4, 4) input, or a float64 (3, 4) / (4, 4) array as the caller
// gave it, read (BufferArray: a NumPy array's own fields) and checked here (_placement's conversion was most of a
// call on meshes that are apart). `convert`, where given, is the Python layer's conversion of any other input
// (boxwood.bvh._transform_arg: lists, other dtypes) to one of these forms, with its messages (core.cpp).
std::optional<std::array<double, 12>> read_placement(nb::handle h, nb::handle convert = nb::handle());

// ---- results handed to NumPy ----

namespace detail_numpy {
// A new C-contiguous NumPy array of `as` holding `bytes` bytes copied from `data`.
nb::object small_numpy(const void* data, std::size_t bytes, std::size_t rows, std::size_t cols, nb::dlpack::dtype as);
// NumPy's C API (core.cpp is the one source that includes its headers): loaded once when the module is
// imported, before anything in detail_numpy is called.
void import_api();
}  // namespace detail_numpy

// Results of at most this many bytes are copied into an array NumPy allocates (PyArray_SimpleNew and a copy;
// even numpy.empty and a copy were about a third of handing NumPy the vector through nanobind's ndarray, which
// a query of a few points or rays returns several of per call); larger ones are handed over without a copy.
inline constexpr std::size_t small_result_bytes = 4096;

// A NumPy array of `v` (rows, or rows x cols when cols > 0): small ones copied (small_numpy), larger ones taking
// ownership of the vector without a copy. `as` reinterprets the elements: caller ids (uint32 with invalid_id =
// 2^32 - 1) become int32 with -1 for "none" this way. Call with the GIL held.
template <class X>
nb::object to_numpy(std::vector<X>&& v, std::size_t rows, std::size_t cols = 0,
                    nb::dlpack::dtype as = nb::dtype<X>()) {
    static_assert(std::is_trivially_copyable_v<X>);
    if (v.size() * sizeof(X) <= small_result_bytes)
        return detail_numpy::small_numpy(v.data(), v.size() * sizeof(X), rows, cols, as);
    auto* heap = new std::vector<X>(std::move(v));
    nb::capsule owner(heap, [](void* p) noexcept { delete static_cast<std::vector<X>*>(p); });
    const std::size_t shape[2] = {rows, cols};
    return nb::cast(nb::ndarray<nb::numpy>(heap->data(), cols ? 2 : 1, shape, owner, nullptr, as));
}
inline nb::object ids_to_numpy(std::vector<std::uint32_t>&& v, std::size_t rows, std::size_t cols = 0) {
    return to_numpy(std::move(v), rows, cols, nb::dtype<std::int32_t>());
}

// ---- build recipes (core.cpp) ----

// The recipe for a builder name, an optimizer name and a quality preset (each optional), with the caller's
// settings applied to the configs that use them. A setting the chosen builder does not use is an error.
template <class T>
BuildRecipe<T> make_recipe(const std::optional<std::string>& builder, const std::optional<std::string>& optimizer,
                           const std::optional<std::string>& quality, const nb::dict& settings);

// A file that cannot be opened or written: raised as OSError.
struct OsError : std::runtime_error {
    using std::runtime_error::runtime_error;
};

// ---- registration: one function per binding source ----
void register_threads(nb::module_& m);
void register_mesh_bvh_f32(nb::module_& m);  // class MeshBvhF32 (mesh_bvh_f32.cpp)
void register_mesh_bvh_f64(nb::module_& m);  // class MeshBvhF64 (mesh_bvh_f64.cpp)
void register_serialize(nb::module_& m);     // file_info (serialize.cpp)
void register_queries_f32(nb::module_& m);   // point, region, pair and ray-all queries (queries_f32.cpp)
void register_queries_f64(nb::module_& m);   // the same over MeshBvhF64 (queries_f64.cpp)
// collide over two MeshBvhF32 (queries_f32.cpp) or two MeshBvhF64 (queries_f64.cpp): detail_py::collide_if.
bool collide_f32(nb::handle a, nb::handle b, nb::handle ia, nb::handle ib, const std::optional<std::array<double, 12>>& rows,
                 bool first_only, bool self, nb::handle faces, nb::handle threads, nb::object& out);
bool collide_f64(nb::handle a, nb::handle b, nb::handle ia, nb::handle ib, const std::optional<std::array<double, 12>>& rows,
                 bool first_only, bool self, nb::handle faces, nb::handle threads, nb::object& out);
void register_scene(nb::module_& m);         // SceneF32, SceneF64 (scene.cpp)
void register_dynamic_tree(nb::module_& m);  // DynamicTree (dynamic_tree.cpp)

}  // namespace boxwood::python

// nanobind argument casters for the two array types above.
namespace nanobind::detail {
template <>
struct type_caster<boxwood::python::BufferArray> {
    NB_TYPE_CASTER(boxwood::python::BufferArray, const_name("numpy.ndarray"))
    bool from_python(handle src, uint8_t flags, cleanup_list* cleanup) noexcept {
        return value.acquire(src, false, flags, cleanup);
    }
    static handle from_cpp(const boxwood::python::BufferArray&, rv_policy, cleanup_list*) noexcept { return {}; }
};
template <>
struct type_caster<boxwood::python::IntervalArg> {
    NB_TYPE_CASTER(boxwood::python::IntervalArg, const_name("float | numpy.ndarray"))
    bool from_python(handle src, uint8_t flags, cleanup_list* cleanup) noexcept { return value.acquire(src, flags, cleanup); }
    static handle from_cpp(const boxwood::python::IntervalArg&, rv_policy, cleanup_list*) noexcept { return {}; }
};
template <class T>
struct type_caster<boxwood::python::Out1D<T>> {
    NB_TYPE_CASTER(boxwood::python::Out1D<T>, const_name("numpy.ndarray"))
    bool from_python(handle src, uint8_t flags, cleanup_list* cleanup) noexcept { return value.acquire(src, flags, cleanup); }
    static handle from_cpp(const boxwood::python::Out1D<T>&, rv_policy, cleanup_list*) noexcept { return {}; }
};
}  // namespace nanobind::detail
