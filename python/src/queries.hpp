// Geometry queries on a MeshBvhF32 / MeshBvhF64 (include/boxwood/query/*.hpp), bound as module functions
// that take the tree first (the Python BVH's methods call them): closest point, k nearest, signed distance
// and inside tests, box / sphere / frustum overlap, every hit along rays, and the two-mesh collide and
// distance. Results are NumPy arrays that own the core's vectors (no copy); ids are int32 with -1 for none.
// Instantiated for float and double in two sources, so they compile in parallel.
#pragma once

#include <nanobind/stl/array.h>
#include <nanobind/stl/optional.h>
#include <nanobind/stl/string.h>

#include <algorithm>
#include <array>
#include <cstring>
#include <limits>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "boxwood/query/closest_point.hpp"
#include "boxwood/query/collide.hpp"
#include "boxwood/query/distance.hpp"
#include "boxwood/query/frustum.hpp"
#include "boxwood/query/nearest.hpp"
#include "boxwood/query/overlap.hpp"
#include "boxwood/query/ray_all.hpp"
#include "boxwood/query/signed_distance.hpp"
#include "mesh_bvh.hpp"

namespace boxwood::python {

// The pool a call runs on and how much of it (threads=None: all of it; 1: the calling thread alone).
struct Lease {
    std::shared_ptr<ThreadPool> pool;
    BatchOptions options;
    explicit Lease(nb::handle threads) : pool(pool_lease()), options{resolve_threads(threads)} {}
    // A ray batch's: ray_order as batch_options reads it.
    Lease(nb::handle threads, const std::string& ray_order) : pool(pool_lease()), options(batch_options(threads, ray_order)) {}
    // For the kernels that take a pool but no thread cap (collide, distance, builds).
    [[nodiscard]] ThreadPool* whole() const { return options.threads == 1 ? nullptr : pool.get(); }
};

// (n, 3) points read into the tree's scalar type; the first non-finite one is named.
template <class T>
std::vector<Vec3<T>> gather_points(const AnyArray& points, const char* name, const Lease& lease) {
    const auto p = view_n3<T>(points, name, true);
    const std::size_t n = points.shape(0);
    std::vector<Vec3<T>> out(n);
    std::size_t bad;
    {
        nb::gil_scoped_release release;
        parallel_for(lease.pool.get(), 0, n, 1 << 14, [&](std::size_t b, std::size_t e) {
            for (std::size_t i = b; i < e; ++i) out[i] = {p(i, 0), p(i, 1), p(i, 2)};
        }, lease.options.threads);
        bad = detail::first_bad(n, [&](std::size_t i) { return !is_finite(out[i]); }, lease.pool.get());
    }
    if (bad != InputError::npos)
        throw nb::value_error((std::string(name) + "[" + std::to_string(bad) + "] is not finite").c_str());
    return out;
}

// Affine placement from 12 row-major values [M | t] (the Python layer accepts (3, 4) and (4, 4)).
template <class T>
Transform<T> placement(const std::optional<std::array<double, 12>>& m) {
    if (!m) return Transform<T>::identity();
    std::array<T, 12> v;
    for (std::size_t i = 0; i < 12; ++i) v[i] = T((*m)[i]);
    return Transform<T>::from_rows(v);
}

namespace detail_py {

// A spatial split tree lists some triangles more than once; queries that count or rank triangles would
// count those twice, so they refuse such trees (region queries drop the repeats instead).
template <class T>
void refuse_duplicates(const MeshState<T>& state, const char* what) {
    if (state.has_duplicates())
        throw nb::value_error((std::string(what) + " is not available on a tree that lists triangles more than "
                               "once (builder 'spatial_split'): build with another builder")
                                  .c_str());
}

// Drops repeated ids within each CSR row (rows are sorted), in place.
inline void unique_rows(std::vector<std::int64_t>& offsets, std::vector<std::uint32_t>& ids) {
    std::size_t out = 0;
    std::int64_t begin = 0;
    for (std::size_t q = 0; q + 1 < offsets.size(); ++q) {
        const std::int64_t end = offsets[q + 1];
        const std::size_t row = out;
        for (std::int64_t i = begin; i < end; ++i)
            if (out == row || ids[out - 1] != ids[std::size_t(i)]) ids[out++] = ids[std::size_t(i)];
        begin = end;
        offsets[q + 1] = std::int64_t(out);
    }
    ids.resize(out);
}

template <class T>
nb::tuple csr(OverlapIds&& r, bool duplicates) {
    if (duplicates) unique_rows(r.offsets, r.ids);
    const std::size_t rows = r.offsets.size(), m = r.ids.size();
    return nb::make_tuple(to_numpy(std::move(r.offsets), rows), ids_to_numpy(std::move(r.ids), m));
}

template <class T>
nb::tuple closest_point(const PyMeshBvh<T>& bvh, const AnyArray& points, double max_distance, nb::handle threads) {
    const Lease lease(threads);
    const std::vector<Vec3<T>> p = gather_points<T>(points, "points", lease);
    const std::size_t n = p.size();
    if (!(max_distance >= 0)) throw nb::value_error("max_distance must be >= 0 (inf for no limit)");
    const auto state = bvh.snapshot_wide();  // closest points read the wide form where there is one
    std::vector<T> distance(n), point(3 * n), u(n), v(n);
    std::vector<std::uint32_t> prim(n);
    {
        nb::gil_scoped_release release;
        std::vector<ClosestPoint<T>> out(n);
        closest_point_batch<T>(state->mesh, p, out, lease.pool.get(), lease.options, T(max_distance));
        parallel_for(lease.pool.get(), 0, n, 1 << 14, [&](std::size_t b, std::size_t e) {
            for (std::size_t i = b; i < e; ++i) {
                const ClosestPoint<T>& c = out[i];
                constexpr T nan = std::numeric_limits<T>::quiet_NaN();
                distance[i] = c.distance, prim[i] = c.prim, u[i] = c.u, v[i] = c.v;
                for (std::size_t a = 0; a < 3; ++a) point[3 * i + a] = c.found() ? c.point[a] : nan;
            }
        }, lease.options.threads);
    }
    return nb::make_tuple(to_numpy(std::move(distance), n), ids_to_numpy(std::move(prim), n),
                          to_numpy(std::move(point), n, 3), to_numpy(std::move(u), n), to_numpy(std::move(v), n));
}

template <class T>
nb::tuple nearest(const PyMeshBvh<T>& bvh, const AnyArray& points, long k, double max_distance, nb::handle threads) {
    if (k < 1) throw nb::value_error("k must be >= 1");
    if (!(max_distance >= 0)) throw nb::value_error("max_distance must be >= 0 (inf for no limit)");
    const Lease lease(threads);
    const std::vector<Vec3<T>> p = gather_points<T>(points, "points", lease);
    const auto state = bvh.snapshot();
    refuse_duplicates(*state, "nearest");
    const std::size_t n = p.size(), kk = std::size_t(k);
    std::vector<std::uint32_t> ids(n * kk);
    std::vector<T> dist(n * kk);
    {
        nb::gil_scoped_release release;
        nearest_batch<T>(state->mesh, p, kk, ids, dist, lease.pool.get(), lease.options, T(max_distance));
    }
    return nb::make_tuple(ids_to_numpy(std::move(ids), n, kk), to_numpy(std::move(dist), n, kk));
}

// Signed distances (want_inside false) or inside flags (true). faces: the caller's (F, 3) index buffer,
// needed by sign "pseudonormal" only.
template <class T>
nb::object signed_distance(const PyMeshBvh<T>& bvh, const AnyArray& points, const std::string& sign,
                           std::optional<AnyArray> faces, std::size_t vertex_count, double beta, long parity_rays,
                           bool want_inside, nb::handle threads) {
    SignedDistanceConfig<T> config;
    if (sign == "winding") config.method = SignMethod::winding;
    else if (sign == "pseudonormal") config.method = SignMethod::pseudonormal;
    else if (sign == "parity") config.method = SignMethod::parity;
    else throw nb::value_error(("unknown sign '" + sign + "'; available: 'winding', 'pseudonormal', 'parity'").c_str());
    if (!(beta > 0)) throw nb::value_error("beta must be > 0 (inf: exact winding numbers)");
    if (parity_rays < 1 || parity_rays > 7 || parity_rays % 2 == 0) throw nb::value_error("parity_rays must be odd, 1 to 7");
    config.winding.beta = T(beta);
    config.parity_rays = std::size_t(parity_rays);
    const Lease lease(threads);
    const std::vector<Vec3<T>> p = gather_points<T>(points, "points", lease);
    const auto state = bvh.snapshot();
    refuse_duplicates(*state, want_inside ? "contains" : "signed_distance");
    std::optional<Strided2D<std::int64_t>> f;
    if (config.method == SignMethod::pseudonormal) {
        if (!faces)
            throw nb::value_error("sign='pseudonormal' needs the mesh's faces, which this BVH does not have "
                                  "(a file written before faces were stored): use sign='winding' or build again");
        f = view_n3<std::int64_t>(*faces, "faces", false);
        if (faces->shape(0) != state->face_count) throw nb::value_error("faces does not match the tree's triangle count");
    }
    const std::size_t n = p.size();
    std::vector<T> distance(want_inside ? 0 : n);
    std::vector<std::uint8_t> inside(want_inside ? n : 0);
    {
        nb::gil_scoped_release release;
        ThreadPool* pool = lease.pool.get();
        SignSources<T> sources;
        if (config.method == SignMethod::winding) sources.winding = &state->winding(pool);
        if (config.method == SignMethod::pseudonormal)
            sources.pseudonormals = &state->pseudonormals([&] {
                std::vector<std::array<std::int64_t, 3>> out(state->face_count);
                for (std::size_t i = 0; i < out.size(); ++i) out[i] = {(*f)(i, 0), (*f)(i, 1), (*f)(i, 2)};
                return out;
            }, vertex_count, pool);
        if (want_inside) {
            static_assert(sizeof(bool) == 1);
            contains_batch<T>(state->mesh, p, {reinterpret_cast<bool*>(inside.data()), n}, pool, lease.options, config,
                              sources);
        } else {
            signed_distance_batch<T>(state->mesh, p, distance, pool, lease.options, config, sources);
        }
    }
    if (want_inside) return to_numpy(std::move(inside), n, 0, nb::dtype<bool>());
    return to_numpy(std::move(distance), n);
}

template <class T>
nb::tuple overlap_box(const PyMeshBvh<T>& bvh, const AnyArray& lo, const AnyArray& hi, nb::handle threads) {
    const Lease lease(threads);
    const auto l = view_n3<T>(lo, "lo", true), h = view_n3<T>(hi, "hi", true);
    const std::size_t n = lo.shape(0);
    if (hi.shape(0) != n) throw nb::value_error("lo and hi must have the same length");
    std::vector<Aabb<T>> boxes(n);
    for (std::size_t i = 0; i < n; ++i) boxes[i] = {{l(i, 0), l(i, 1), l(i, 2)}, {h(i, 0), h(i, 1), h(i, 2)}};
    const auto state = bvh.snapshot();
    OverlapIds r;
    {
        nb::gil_scoped_release release;
        r = overlap_box_batch<T>(state->mesh, boxes, lease.pool.get(), lease.options);
    }
    return csr<T>(std::move(r), state->has_duplicates());
}

template <class T>
nb::tuple overlap_sphere(const PyMeshBvh<T>& bvh, const AnyArray& centers, const IntervalArg& radii, nb::handle threads) {
    const Lease lease(threads);
    const auto c = view_n3<T>(centers, "centers", true);
    const std::size_t n = centers.shape(0);
    const Strided1D<T> r = view_n<T>(radii, "radii", n);
    std::vector<Vec3<T>> cs(n);
    std::vector<T> rs(n);
    for (std::size_t i = 0; i < n; ++i) cs[i] = {c(i, 0), c(i, 1), c(i, 2)}, rs[i] = r(i);
    const auto state = bvh.snapshot();
    OverlapIds out;
    {
        nb::gil_scoped_release release;
        out = overlap_sphere_batch<T>(state->mesh, cs, rs, lease.pool.get(), lease.options);
    }
    return csr<T>(std::move(out), state->has_duplicates());
}

// planes: (6, 4) rows (nx, ny, nz, d) of half-spaces n.p + d >= 0; or matrix: a (4, 4) view-projection
// (row-major, column vectors: clip = M (x, y, z, 1)) with the clip depth range named by depth.
template <class T>
nb::object frustum(const PyMeshBvh<T>& bvh, std::optional<AnyArray> planes, std::optional<AnyArray> matrix,
                   const std::string& depth) {
    auto read = [](const AnyArray& a, const char* name, std::size_t rows, std::size_t cols) {
        const Kind kind = dtype_kind(a);
        if (kind != Kind::f32 && kind != Kind::f64) throw nb::type_error((std::string(name) + " must be float32 or float64").c_str());
        if (a.ndim() != 2 || a.shape(0) != rows || a.shape(1) != cols)
            throw nb::value_error((std::string(name) + " must have shape (" + std::to_string(rows) + ", " +
                                   std::to_string(cols) + ")").c_str());
        const auto item = std::int64_t(a.itemsize());
        return Strided2D<T>{static_cast<const std::uint8_t*>(a.data()), a.stride(0) * item, a.stride(1) * item, kind};
    };
    Frustum<T> f;
    if (planes) {
        const Strided2D<T> p = read(*planes, "planes", 6, 4);
        for (std::size_t k = 0; k < 6; ++k) f.planes[k] = {{p(k, 0), p(k, 1), p(k, 2)}, p(k, 3)};
    } else if (matrix) {
        const Strided2D<T> m = read(*matrix, "view_projection", 4, 4);
        ClipDepth d;
        if (depth == "opengl") d = ClipDepth::negative_one_to_one;
        else if (depth == "zero_to_one") d = ClipDepth::zero_to_one;
        else throw nb::value_error(("unknown depth '" + depth + "'; available: 'opengl', 'zero_to_one'").c_str());
        std::array<T, 16> v;
        for (std::size_t i = 0; i < 16; ++i) v[i] = m(i / 4, i % 4);
        f = Frustum<T>::from_matrix(std::span<const T, 16>(v), MatrixLayout::row_major, d);
    } else {
        throw nb::value_error("frustum needs planes or view_projection");
    }
    const auto state = bvh.snapshot();
    OverlapIds r;
    {
        nb::gil_scoped_release release;
        r.ids = overlap_frustum<T>(state->mesh, f);
        r.offsets = {0, std::int64_t(r.ids.size())};
    }
    if (state->has_duplicates()) detail_py::unique_rows(r.offsets, r.ids);
    const std::size_t m = r.ids.size();
    return ids_to_numpy(std::move(r.ids), m);
}

template <class T>
nb::tuple intersect_all(const PyMeshBvh<T>& bvh, const AnyArray& origins, const AnyArray& directions,
                        const IntervalArg& tmin, const IntervalArg& tmax, long max_hits, nb::handle threads) {
    if (max_hits < 0) throw nb::value_error("max_hits must be >= 0");
    const Lease lease(threads);
    const std::vector<Ray<T>> rays =
        PyMeshBvh<T>::gather_rays(origins, directions, tmin, tmax, *lease.pool, lease.options.threads);
    const auto state = bvh.snapshot();
    refuse_duplicates(*state, "intersect_all");
    RayHits<T> r;
    {
        nb::gil_scoped_release release;
        r = intersect_all_batch<T>(state->mesh, rays, std::size_t(max_hits), lease.pool.get(), lease.options);
    }
    const std::size_t rows = r.offsets.size(), m = r.t.size(), n = r.total.size();
    return nb::make_tuple(to_numpy(std::move(r.offsets), rows), to_numpy(std::move(r.t), m),
                          ids_to_numpy(std::move(r.prim), m), to_numpy(std::move(r.u), m), to_numpy(std::move(r.v), m),
                          to_numpy(std::move(r.total), n));
}

// Pairs (K, 2) of intersecting triangles of a and b (b placed in a's frame by `rows`, read_placement's values,
// and `threads` already checked: core.cpp's boxwood.collide does both); with self (a is b), a's own
// intersecting pairs instead, skipping triangles that share a vertex index in `faces` (None: none skipped).
template <class T>
nb::object collide(const PyMeshBvh<T>& a, const PyMeshBvh<T>& b, const std::optional<std::array<double, 12>>& rows,
                   bool first_only, bool self, nb::handle faces, nb::handle threads) {
    CollideConfig config;
    config.stop = first_only ? CollideStop::first_contact : CollideStop::all_pairs;
    const Transform<T> b_to_a = placement<T>(rows);
    const auto sa = a.snapshot(), sb = &a == &b ? sa : b.snapshot();
    // Meshes whose roots are apart are answered here, without the pool, the GIL's release or any buffer: in a
    // loop over placements that is most calls, and this set-up was most of their time.
    if (!self && !may_collide<T>(sa->mesh, sb->mesh, b_to_a, config)) return ids_to_numpy({}, 0, 2);
    const Lease lease(threads);
    std::vector<std::array<std::int64_t, 3>> f;
    if (self && !faces.is_none()) {
        refuse_duplicates(*sa, "self-collision with faces");
        BufferArray faces_array;
        if (!faces_array.acquire(faces, false, 0, nullptr)) throw nb::type_error("faces must be an array");
        const auto v = view_n3<std::int64_t>(faces_array, "faces", false);
        f.resize(faces_array.shape(0));
        if (f.size() != sa->face_count) throw nb::value_error("faces does not match the tree's triangle count");
        for (std::size_t i = 0; i < f.size(); ++i) f[i] = {v(i, 0), v(i, 1), v(i, 2)};
    }
    std::vector<ContactPair> pairs;
    {
        nb::gil_scoped_release release;
        pairs = self ? self_collide<T>(sa->mesh, f, config, lease.whole())
                     : boxwood::collide<T>(sa->mesh, sb->mesh, b_to_a, config, lease.whole());
        if (sa->has_duplicates() || sb->has_duplicates()) {
            std::sort(pairs.begin(), pairs.end());
            pairs.erase(std::unique(pairs.begin(), pairs.end()), pairs.end());
        }
    }
    std::vector<std::uint32_t> flat(2 * pairs.size());
    for (std::size_t i = 0; i < pairs.size(); ++i) flat[2 * i] = pairs[i].a, flat[2 * i + 1] = pairs[i].b;
    return ids_to_numpy(std::move(flat), pairs.size(), 2);
}

template <class T>
nb::dict distance(const PyMeshBvh<T>& a, const PyMeshBvh<T>& b, nb::handle transform,
                  nb::handle threads) {
    const Lease lease(threads);
    const Transform<T> b_to_a = placement<T>(read_placement(transform));
    const auto sa = a.snapshot(), sb = b.snapshot();
    MeshDistance<T> r;
    {
        nb::gil_scoped_release release;
        r = mesh_distance<T>(sa->mesh, sb->mesh, b_to_a, {}, lease.whole());
    }
    auto point = [](const Vec3<T>& p) { return std::vector<T>{p.x, p.y, p.z}; };
    nb::dict d;
    const bool found = r.prim_a != invalid_id;
    constexpr T nan = std::numeric_limits<T>::quiet_NaN();
    d["distance"] = r.distance;
    d["point_a"] = to_numpy(point(found ? r.point_a : Vec3<T>(nan)), 3);
    d["point_b"] = to_numpy(point(found ? r.point_b : Vec3<T>(nan)), 3);
    d["prim_a"] = found ? std::int64_t(r.prim_a) : -1;
    d["prim_b"] = found ? std::int64_t(r.prim_b) : -1;
    return d;
}

// collide (core.cpp's boxwood.collide) over the trees `ia` and `ib` when both are PyMeshBvh<T>: false, and
// nothing done, when neither is; a ValueError when only one is (their dtypes differ; `a` and `b` name them).
template <class T>
bool collide_if(nb::handle a, nb::handle b, nb::handle ia, nb::handle ib, const std::optional<std::array<double, 12>>& rows,
                bool first_only, bool self, nb::handle faces, nb::handle threads, nb::object& out) {
    const bool is_a = nb::isinstance<PyMeshBvh<T>>(ia), is_b = nb::isinstance<PyMeshBvh<T>>(ib);
    if (!is_a && !is_b) return false;
    if (!(is_a && is_b)) {
        // str(x.dtype) of each: nb::str of an attribute would wrap the dtype object itself, not its str().
        const nb::object da = a.attr("dtype"), db = b.attr("dtype");
        throw nb::value_error((std::string("a and b must have the same dtype, got ") + nb::str(nb::handle(da)).c_str() +
                               " and " + nb::str(nb::handle(db)).c_str()).c_str());
    }
    out = collide<T>(*nb::inst_ptr<PyMeshBvh<T>>(ia), *nb::inst_ptr<PyMeshBvh<T>>(ib), rows, first_only, self, faces,
                     threads);
    return true;
}

}  // namespace detail_py

template <class T>
void register_queries(nb::module_& m) {
    using namespace detail_py;
    m.def("closest_point", &closest_point<T>, "bvh"_a, "points"_a, "max_distance"_a, "threads"_a.none(),
          "(distance, prim_id, point, u, v) of the closest point of the mesh to each point");
    m.def("nearest", &nearest<T>, "bvh"_a, "points"_a, "k"_a, "max_distance"_a, "threads"_a.none(),
          "(prim ids (n, k), distances (n, k)) of the k nearest triangles to each point");
    m.def("signed_distance", &signed_distance<T>, "bvh"_a, "points"_a, "sign"_a, "faces"_a.none(), "vertex_count"_a,
          "beta"_a, "parity_rays"_a, "inside"_a, "threads"_a.none(),
          "Signed distances (negative inside), or inside flags with inside=True");
    m.def("overlap_box", &overlap_box<T>, "bvh"_a, "lo"_a, "hi"_a, "threads"_a.none(),
          "(offsets, prim ids): the triangles meeting each closed box, in compressed rows");
    m.def("overlap_sphere", &overlap_sphere<T>, "bvh"_a, "centers"_a, "radii"_a, "threads"_a.none(),
          "(offsets, prim ids): the triangles meeting each closed ball, in compressed rows");
    m.def("frustum", &frustum<T>, "bvh"_a, "planes"_a.none(), "view_projection"_a.none(), "depth"_a,
          "Sorted ids of the triangles inside or crossing a frustum");
    m.def("intersect_all", &intersect_all<T>, "bvh"_a, "origins"_a, "directions"_a, "tmin"_a, "tmax"_a, "max_hits"_a,
          "threads"_a.none(), "(offsets, t, prim ids, u, v, totals): every hit of each ray, in t order");
    m.def("distance", &distance<T>, "a"_a, "b"_a, "transform"_a.none(), "threads"_a.none(),
          "Minimum distance between two meshes, the closest points (in a's frame) and their triangles");
}

}  // namespace boxwood::python
