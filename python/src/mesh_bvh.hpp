// The MeshBvh<T> binding: build from arrays, batch ray queries, measures, and bytes/files (io/serialize.hpp).
// Instantiated for float (MeshBvhF32) and double (MeshBvhF64) in two sources, so they compile in parallel.
#pragma once

#include <nanobind/stl/optional.h>
#include <nanobind/stl/string.h>
#include <nanobind/stl/tuple.h>

#include <array>
#include <chrono>
#include <cmath>
#include <limits>
#include <mutex>
#include <span>
#include <vector>

#include "boxwood/boxwood.hpp"
#include "boxwood/io/serialize.hpp"
#include "common.hpp"

namespace boxwood::python {

using namespace nb::literals;

template <class T>
class PyMeshBvh {
public:
    PyMeshBvh(const AnyArray& vertices, const AnyArray& faces, const std::optional<std::string>& builder,
              const std::optional<std::string>& optimizer, const std::optional<std::string>& quality,
              const nb::dict& settings, nb::handle threads)
        : recipe_(make_recipe<T>(builder, optimizer, quality, settings)) {
        const auto v = view_n3<double>(vertices, "vertices", true);
        const auto f = view_n3<std::int64_t>(faces, "faces", false);
        const std::size_t nv = vertices.shape(0), nf = faces.shape(0);
        const std::size_t cap = resolve_threads(threads);
        const std::shared_ptr<ThreadPool> lease = pool_lease();
        threads_ = cap == 0 ? lease->size() : std::min(cap, lease->size());
        ThreadPool* p = threads_ > 1 ? lease.get() : nullptr;

        nb::gil_scoped_release release;
        const auto t0 = std::chrono::steady_clock::now();
        // Vertices are read in their own dtype and rounded to T once: finiteness is checked after rounding,
        // so float64 values beyond float range are reported too.
        std::vector<Triangle<T>> tris = make_triangles<T>(
            nv, [&](std::size_t i) { return std::array<double, 3>{v(i, 0), v(i, 1), v(i, 2)}; }, nf,
            [&](std::size_t i) { return std::array<std::int64_t, 3>{f(i, 0), f(i, 1), f(i, 2)}; }, p);
        mesh_ = build_mesh_bvh<T>(tris, recipe_, p);
        build_ms_ = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
        metrics_ = compute_metrics(mesh_.bvh, sah());
    }

    // A loaded tree; the recipe (for stats) is restored by set_recipe from the file's metadata.
    explicit PyMeshBvh(MeshBvh<T>&& mesh) : mesh_(std::move(mesh)) { metrics_ = compute_metrics(mesh_.bvh, sah()); }

    void set_recipe(const std::optional<std::string>& builder, const std::optional<std::string>& optimizer,
                    const std::optional<std::string>& quality, const nb::dict& settings, double build_ms,
                    std::size_t threads) {
        recipe_ = make_recipe<T>(builder, optimizer, quality, settings);
        build_ms_ = build_ms;
        threads_ = threads;
        metrics_ = compute_metrics(mesh_.bvh, sah());
    }

    // Fills t, prim_id, u, v (and counters, points, normals when given) for each ray.
    void intersect(const AnyArray& origins, const AnyArray& directions, const AnyArray& tmin, const AnyArray& tmax,
                   Out1D<T> t, Out1D<std::int32_t> prim, Out1D<T> u, Out1D<T> v, nb::handle threads,
                   nb::object counters, nb::object points, nb::object normals) {
        const BatchOptions options{resolve_threads(threads)};
        const std::shared_ptr<ThreadPool> lease = pool_lease();
        const std::vector<Ray<T>> rays = gather_rays(origins, directions, tmin, tmax, *lease, options.threads);
        const std::size_t n = rays.size();
        if (t.shape(0) != n || prim.shape(0) != n || u.shape(0) != n || v.shape(0) != n)
            throw nb::value_error("output arrays must match the ray count");
        const std::span<TraversalCounters> c = counter_span(counters, n);
        T* pts = optional_n3(points, n, "points");
        T* nrm = optional_n3(normals, n, "normals");
        if (nrm) ensure_leaf_slots();
        nb::gil_scoped_release release;
        std::vector<Hit<T>> hits(n);
        intersect_batch<T>(mesh_.bvh, mesh_.triangles, rays, hits, lease.get(), options, c);
        constexpr T nan = std::numeric_limits<T>::quiet_NaN();
        parallel_for(lease.get(), 0, n, 1 << 14, [&](std::size_t b, std::size_t e) {
            for (std::size_t i = b; i < e; ++i) {
                const Hit<T>& h = hits[i];
                t.data()[i] = h.t;
                prim.data()[i] = h.found() ? std::int32_t(h.prim) : -1;
                u.data()[i] = h.u;
                v.data()[i] = h.v;
                if (pts) {
                    const Vec3<T> p = h.found() ? rays[i].org + rays[i].dir * h.t : Vec3<T>{nan};
                    pts[3 * i] = p.x, pts[3 * i + 1] = p.y, pts[3 * i + 2] = p.z;
                }
                if (nrm) {
                    Vec3<T> g{nan};
                    if (h.found()) {
                        const Triangle<T>& tri = mesh_.triangles[leaf_slot_[h.prim]];
                        g = cross(tri.p1 - tri.p0, tri.p2 - tri.p0);
                        g = g * (T(1) / std::sqrt(dot(g, g)));
                    }
                    nrm[3 * i] = g.x, nrm[3 * i + 1] = g.y, nrm[3 * i + 2] = g.z;
                }
            }
        }, options.threads);
    }

    void occluded(const AnyArray& origins, const AnyArray& directions, const AnyArray& tmin, const AnyArray& tmax,
                  Out1D<bool> out, nb::handle threads, nb::object counters) {
        const BatchOptions options{resolve_threads(threads)};
        const std::shared_ptr<ThreadPool> lease = pool_lease();
        const std::vector<Ray<T>> rays = gather_rays(origins, directions, tmin, tmax, *lease, options.threads);
        const std::size_t n = rays.size();
        if (out.shape(0) != n) throw nb::value_error("output array must match the ray count");
        const std::span<TraversalCounters> c = counter_span(counters, n);
        nb::gil_scoped_release release;
        occluded_batch<T>(mesh_.bvh, mesh_.triangles, rays, {out.data(), n}, lease.get(), options, c);
    }

    nb::dict stats(bool overlap) {
        if (overlap) {
            nb::gil_scoped_release release;
            std::lock_guard lock(*mutex_);
            if (!epo_) epo_ = end_point_overlap<T>(mesh_.bvh, mesh_.triangles, sah(), pool_lease().get());
        }
        nb::dict d;
        d["builder"] = std::string(name(recipe_.builder));
        d["optimizer"] = std::string(name(recipe_.optimizer));
        {
            std::lock_guard lock(*mutex_);
            if (epo_) d["epo"] = *epo_;
        }
        d["dtype"] = std::is_same_v<T, float> ? "float32" : "float64";
        d["triangles"] = mesh_.triangles.size();
        d["sah_cost"] = metrics_.sah_cost;
        d["traversal_cost"] = metrics_.constants.traversal_cost;
        d["intersection_cost"] = metrics_.constants.intersection_cost;
        d["nodes"] = metrics_.nodes;
        d["leaves"] = metrics_.leaves;
        d["max_depth"] = metrics_.max_depth;
        d["mean_depth"] = metrics_.mean_depth;
        d["min_leaf_prims"] = metrics_.min_leaf_size;
        d["max_leaf_prims"] = metrics_.max_leaf_size;
        d["mean_leaf_prims"] = metrics_.mean_leaf_size;
        d["tree_bytes"] = metrics_.bytes;
        d["bytes"] = mesh_.bytes();
        d["build_ms"] = build_ms_;
        d["threads"] = threads_;
        if (recipe_.builder == BuilderKind::binned_sah) d["bin_count"] = recipe_.binned_sah.bin_count;
        d["max_leaf_size"] = recipe_.builder == BuilderKind::binned_sah  ? recipe_.binned_sah.max_leaf_size
                             : recipe_.builder == BuilderKind::sweep_sah ? recipe_.sweep_sah.max_leaf_size
                                                                         : recipe_.collapse.max_leaf_size;
        return d;
    }

    std::size_t size() const { return mesh_.triangles.size(); }
    nb::tuple bounds() const {
        if (mesh_.bvh.empty()) {
            constexpr T inf = std::numeric_limits<T>::infinity();
            return nb::make_tuple(nb::make_tuple(inf, inf, inf), nb::make_tuple(-inf, -inf, -inf));
        }
        const auto b = mesh_.bvh.nodes[0].bounds();
        return nb::make_tuple(nb::make_tuple(b.lo.x, b.lo.y, b.lo.z), nb::make_tuple(b.hi.x, b.hi.y, b.hi.z));
    }

    // ---- persistence (io/serialize.hpp); metadata is the Python layer's JSON recipe ----
    nb::bytes to_bytes(const std::string& metadata) const {
        std::vector<std::byte> bytes;
        {
            nb::gil_scoped_release release;
            bytes = serialize_mesh_bvh(mesh_, metadata);
        }
        return nb::bytes(reinterpret_cast<const char*>(bytes.data()), bytes.size());
    }
    void save(const std::string& path, const std::string& metadata) const {
        nb::gil_scoped_release release;
        try {
            save_mesh_bvh(path, mesh_, metadata);
        } catch (const std::exception& e) {
            throw OsError(e.what());
        }
    }
    // (tree, metadata) from any contiguous buffer (bytes, bytearray, memoryview, mmap, a NumPy uint8 array).
    static nb::tuple from_buffer(nb::handle buffer) {
        Py_buffer view;
        if (PyObject_GetBuffer(buffer.ptr(), &view, PyBUF_C_CONTIGUOUS) != 0) throw nb::python_error();
        std::optional<LoadedMeshBvh<T>> loaded;
        try {
            nb::gil_scoped_release release;
            loaded = deserialize_mesh_bvh<T>({static_cast<const std::byte*>(view.buf), std::size_t(view.len)});
        } catch (...) {
            PyBuffer_Release(&view);
            throw;
        }
        PyBuffer_Release(&view);
        return wrap(std::move(*loaded));
    }
    static nb::tuple from_file(const std::string& path) {
        std::optional<LoadedMeshBvh<T>> loaded;
        {
            nb::gil_scoped_release release;
            std::unique_ptr<MappedFile> file;
            try {
                file = std::make_unique<MappedFile>(path);
            } catch (const std::runtime_error& e) {
                throw OsError(e.what());
            }
            loaded = deserialize_mesh_bvh<T>(file->bytes());
        }
        return wrap(std::move(*loaded));
    }

private:
    static nb::tuple wrap(LoadedMeshBvh<T>&& loaded) {
        nb::object tree = nb::cast(PyMeshBvh(std::move(loaded.mesh)));
        return nb::make_tuple(tree, nb::bytes(loaded.metadata.data(), loaded.metadata.size()));
    }

    std::vector<Ray<T>> gather_rays(const AnyArray& origins, const AnyArray& directions, const AnyArray& tmin,
                                    const AnyArray& tmax, ThreadPool& pool, std::size_t threads) {
        const auto o = view_n3<T>(origins, "origins", true);
        const auto d = view_n3<T>(directions, "directions", true);
        const std::size_t n = origins.shape(0);
        if (directions.shape(0) != n) throw nb::value_error("origins and directions must have the same length");
        const Strided1D<T> lo = view_n<T>(tmin, "tmin", n), hi = view_n<T>(tmax, "tmax", n);
        std::vector<Ray<T>> rays(n);
        nb::gil_scoped_release release;
        parallel_for(&pool, 0, n, 1 << 14, [&](std::size_t b, std::size_t e) {
            for (std::size_t i = b; i < e; ++i)
                rays[i] = {{o(i, 0), o(i, 1), o(i, 2)}, lo(i), {d(i, 0), d(i, 1), d(i, 2)}, hi(i)};
        }, threads);
        check_rays<T>(rays, &pool);
        return rays;
    }

    // The optional (n, 2) uint32 counters array, viewed as the core's per-ray counter records.
    static std::span<TraversalCounters> counter_span(nb::object counters, std::size_t n) {
        if (counters.is_none()) return {};
        auto c = nb::cast<nb::ndarray<std::uint32_t, nb::shape<-1, 2>, nb::c_contig>>(counters);
        if (c.shape(0) != n) throw nb::value_error("counters must have shape (n, 2)");
        static_assert(sizeof(TraversalCounters) == 2 * sizeof(std::uint32_t));
        return {reinterpret_cast<TraversalCounters*>(c.data()), n};
    }
    static T* optional_n3(nb::object out, std::size_t n, const char* name) {
        if (out.is_none()) return nullptr;
        auto a = nb::cast<OutN3<T>>(out);
        if (a.shape(0) != n) throw nb::value_error((std::string(name) + " must have shape (n, 3)").c_str());
        return a.data();
    }

    // leaf_slot_[caller's id] = its index in mesh_.triangles: built on the first request for normals.
    void ensure_leaf_slots() {
        std::call_once(*slots_once_, [&] {
            leaf_slot_.resize(mesh_.bvh.prim_ids.size());
            for (std::size_t i = 0; i < leaf_slot_.size(); ++i) leaf_slot_[mesh_.bvh.prim_ids[i]] = std::uint32_t(i);
        });
    }

    // The cost constants the tree was built with (every config carries the same ones).
    [[nodiscard]] const SahCost& sah() const { return recipe_.binned_sah.sah; }

    BuildRecipe<T> recipe_;
    MeshBvh<T> mesh_;
    TreeMetrics metrics_;
    std::optional<double> epo_;  // guarded by mutex_
    double build_ms_ = 0;
    std::size_t threads_ = 1;
    std::vector<std::uint32_t> leaf_slot_;
    std::unique_ptr<std::once_flag> slots_once_ = std::make_unique<std::once_flag>();
    std::unique_ptr<std::mutex> mutex_ = std::make_unique<std::mutex>();
};

template <class T>
void register_mesh_bvh(nb::module_& m, const char* name) {
    using C = PyMeshBvh<T>;
    nb::class_<C>(m, name)
        .def(nb::init<const AnyArray&, const AnyArray&, const std::optional<std::string>&, const std::optional<std::string>&,
                      const std::optional<std::string>&, const nb::dict&, nb::handle>(),
             "vertices"_a, "faces"_a, "builder"_a.none(), "optimizer"_a.none(), "quality"_a.none(), "settings"_a,
             "threads"_a.none())
        .def("intersect", &C::intersect, "origins"_a, "directions"_a, "tmin"_a, "tmax"_a, "t"_a, "prim_id"_a, "u"_a,
             "v"_a, "threads"_a.none(), "counters"_a.none(), "points"_a.none(), "normals"_a.none())
        .def("occluded", &C::occluded, "origins"_a, "directions"_a, "tmin"_a, "tmax"_a, "out"_a, "threads"_a.none(),
             "counters"_a.none())
        .def("stats", &C::stats, "overlap"_a = false)
        .def("bounds", &C::bounds)
        .def("set_recipe", &C::set_recipe, "builder"_a.none(), "optimizer"_a.none(), "quality"_a.none(), "settings"_a,
             "build_ms"_a, "threads"_a)
        .def("to_bytes", &C::to_bytes, "metadata"_a)
        .def("save", &C::save, "path"_a, "metadata"_a)
        .def_static("from_buffer", &C::from_buffer, "buffer"_a, "(tree, metadata bytes) from a buffer holding a BVH file")
        .def_static("from_file", &C::from_file, "path"_a, "(tree, metadata bytes) from a BVH file, memory-mapped")
        .def("__len__", &C::size);
}

}  // namespace boxwood::python
