// The MeshBvh<T> binding: build from arrays, batch ray queries, measures, and bytes/files (io/serialize.hpp).
// Instantiated for float (MeshBvhF32) and double (MeshBvhF64) in two sources, so they compile in parallel.
#pragma once

#include <nanobind/stl/optional.h>
#include <nanobind/stl/string.h>
#include <nanobind/stl/tuple.h>

#include <array>
#include <atomic>
#include <chrono>
#include <cstdint>
#include <cmath>
#include <limits>
#include <mutex>
#include <span>
#include <vector>

#include "boxwood/boxwood.hpp"
#include "boxwood/io/serialize.hpp"
#include "boxwood/query/signed_distance.hpp"
#include "boxwood/update/policy.hpp"
#include "boxwood/update/vertex_refit.hpp"
#include "common.hpp"

namespace boxwood::python {

using namespace nb::literals;

// One version of a tree: what queries read. Refit and update make a new one and swap it in, so a query
// that started on the old one finishes on it, and a Scene holding it (by shared_ptr, aliased to `mesh`)
// keeps the geometry it was given. What queries derive from the tree is built on first use and kept here.
template <class T>
struct MeshState {
    MeshBvh<T> mesh;
    std::size_t face_count = 0;  // the caller's triangles; mesh.triangles has one per reference (spatial splits)
    // Set when update() rebuilt the whole tree: the builder (and optimizer) of that rebuild, which stats()
    // reports instead of the recipe's.
    std::optional<BuildRecipe<T>> rebuilt_with;
    // Which tree this is, up to refits: a refit keeps it, anything else (build, load, partial or full rebuild)
    // draws a new one. Two states with the same topology differ only in positions, which a refit rewrites all of.
    std::uint64_t topology = next_topology();

    static std::uint64_t next_topology() {
        static std::atomic<std::uint64_t> counter{0};
        return ++counter;
    }

    // Whether some triangle is listed more than once (a spatial split build).
    [[nodiscard]] bool has_duplicates() const { return mesh.triangles.size() != face_count; }

    // Set by a vertex refit (float), which rewrites only the wide form that ray and closest-point queries read:
    // the map that brings the binary form (mesh.bvh's boxes, mesh.triangles) up to date from the blocks. Set
    // before the state is shared, read-only after.
    std::shared_ptr<const VertexRefitMap> binary_from_wide;

    // Brings the binary form up to date when a vertex refit left it behind (once; concurrent callers wait).
    // Every reader of mesh.bvh or mesh.triangles calls it first, through PyMeshBvh::snapshot.
    void sync_binary(ThreadPool* pool) {
        if constexpr (std::is_same_v<T, float>) {
            if (binary_from_wide) std::call_once(binary_once, [&] { refit_binary_from_wide(mesh, *binary_from_wide, pool); });
        }
    }

    // leaf_slot[caller's id] = one index of it in mesh.triangles.
    const std::vector<std::uint32_t>& leaf_slots() {
        std::call_once(slots_once, [&] {
            leaf_slot.resize(face_count);
            for (std::size_t i = 0; i < mesh.bvh.prim_ids.size(); ++i) leaf_slot[mesh.bvh.prim_ids[i]] = std::uint32_t(i);
        });
        return leaf_slot;
    }
    const WindingData<T>& winding(ThreadPool* pool) {
        std::call_once(winding_once, [&] { winding_data = build_winding_data(mesh, pool); });
        return winding_data;
    }
    // The angle-weighted pseudonormals of faces (the caller's, over vertex_count vertices). Vertex positions
    // are read back from the leaf-ordered triangles (make_triangles stores a face's vertices in order; a
    // zero-area face's may be reordered, but it adds nothing to any pseudonormal).
    // get_faces() returns them (called only the first time).
    template <class GetFaces>
    const Pseudonormals<T>& pseudonormals(GetFaces&& get_faces, std::size_t vertex_count, ThreadPool* pool) {
        std::call_once(normals_once, [&] {
            const std::vector<std::array<std::int64_t, 3>> faces = get_faces();
            const MeshTopology topology = build_mesh_topology(vertex_count, faces);
            std::vector<Vec3<T>> vertices(vertex_count, Vec3<T>(T(0)));
            for (int pass = 0; pass < 2; ++pass)  // zero-area faces first, so proper faces have the last word
                for (std::size_t i = 0; i < mesh.triangles.size(); ++i) {
                    const Triangle<T>& t = mesh.triangles[i];
                    const bool flat = cross(t.p1 - t.p0, t.p2 - t.p0) == Vec3<T>(T(0));
                    if (flat != (pass == 0)) continue;
                    const auto& f = faces[mesh.bvh.prim_ids[i]];
                    vertices[std::size_t(f[0])] = t.p0, vertices[std::size_t(f[1])] = t.p1, vertices[std::size_t(f[2])] = t.p2;
                }
            normals = build_pseudonormals<T>(vertices, topology, pool);
        });
        return normals;
    }

    // The tree's metrics under the cost constants `sah`: computed when stats() first asks (not on every refit,
    // where they would cost a fifth of the refit of a large mesh) and kept for those constants.
    TreeMetrics tree_metrics(const SahCost& sah) {
        std::lock_guard lock(epo_mutex);
        if (!metrics || metrics->constants.traversal_cost != sah.traversal_cost ||
            metrics->constants.intersection_cost != sah.intersection_cost)
            metrics = compute_metrics(mesh.bvh, sah);
        return *metrics;
    }

    std::optional<double> epo;  // end-point overlap, guarded by epo_mutex (as the metrics are)
    std::optional<TreeMetrics> metrics;
    std::mutex epo_mutex;

private:
    std::once_flag slots_once, winding_once, normals_once, binary_once;
    std::vector<std::uint32_t> leaf_slot;
    WindingData<T> winding_data;
    Pseudonormals<T> normals;
};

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
        auto state = std::make_shared<MeshState<T>>();
        state->mesh = build_mesh_bvh<T>(tris, recipe_, p);
        state->face_count = nf;
        build_ms_ = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
        install(std::move(state));
    }

    // A loaded tree; the recipe (for stats) is restored by set_recipe from the file's metadata.
    explicit PyMeshBvh(MeshBvh<T>&& mesh) {
        auto state = std::make_shared<MeshState<T>>();
        state->mesh = std::move(mesh);
        // Every caller triangle is referenced at least once, so the largest id names the count.
        for (const std::uint32_t id : state->mesh.bvh.prim_ids) state->face_count = std::max<std::size_t>(state->face_count, id + 1);
        install(std::move(state));
    }

    // The tree as it is now, both forms up to date; queries hold it for their duration.
    [[nodiscard]] std::shared_ptr<MeshState<T>> snapshot() const {
        std::shared_ptr<MeshState<T>> state = snapshot_wide();
        if (state->binary_from_wide) state->sync_binary(pool_lease().get());
        return state;
    }
    // The same for queries that read only the wide form of a float tree (rays, closest points) or no form at
    // all: the binary form may be behind it (a vertex refit's; MeshState::sync_binary).
    [[nodiscard]] std::shared_ptr<MeshState<T>> snapshot_wide() const {
        std::lock_guard lock(*mutex_);
        return state_;
    }
    [[nodiscard]] const BuildRecipe<T>& recipe() const { return recipe_; }

    void set_recipe(const std::optional<std::string>& builder, const std::optional<std::string>& optimizer,
                    const std::optional<std::string>& quality, const nb::dict& settings, double build_ms,
                    std::size_t threads) {
        recipe_ = make_recipe<T>(builder, optimizer, quality, settings);
        build_ms_ = build_ms;
        threads_ = threads;
        // A just-loaded tree, not yet shared: the policy's reference follows the recipe's cost constants.
        std::lock_guard lock(*mutex_);
        policy_.emplace(state_->mesh, policy_config(policy_->config()));
    }

    // New vertex positions for the same faces (the caller's index buffer, kept by the Python layer): refit
    // only, or, with a policy config, refit and repair as update/policy.hpp decides. Returns the report.
    nb::object move_vertices(const AnyArray& vertices, const AnyArray& faces, bool repair, double refit_threshold,
                             double rebuild_threshold, double partial_max_fraction, double partial_min_share,
                             double ray_ms, bool own_recipe, nb::handle threads) {
        const auto v = view_n3<double>(vertices, "vertices", true);
        const auto f = view_n3<std::int64_t>(faces, "faces", false);
        const std::size_t nv = vertices.shape(0), nf = faces.shape(0);
        const std::size_t cap = resolve_threads(threads);
        const std::shared_ptr<ThreadPool> lease = pool_lease();
        ThreadPool* p = (cap == 0 ? lease->size() : std::min(cap, lease->size())) > 1 ? lease.get() : nullptr;
        const auto face_at = [&](std::size_t i) { return std::array<std::int64_t, 3>{f(i, 0), f(i, 1), f(i, 2)}; };
        UpdateReport report;
        {
            nb::gil_scoped_release release;
            std::lock_guard writer(*writer_mutex_);  // one refit at a time; queries go on on the old state
            const std::shared_ptr<MeshState<T>> old = snapshot_wide();
            if (nf != old->face_count)
                throw std::invalid_argument("faces has " + std::to_string(nf) + " rows for a tree of " +
                                            std::to_string(old->face_count) + " triangles");
            if (old->has_duplicates())
                throw std::invalid_argument("refit and update do not support trees that list triangles more than once "
                                            "(builder 'spatial_split'); rebuild instead");
            // A float tree with its wide form refits from the vertices (update/vertex_refit.hpp): a refit only
            // rewrites the wide form and leaves the binary form to the first query that reads it; an update
            // refits both (its policy measures the binary tree) and makes triangles only to rebuild. Null when
            // the slow path below must run instead.
            std::shared_ptr<const VertexRefitMap> map = vertex_map(*old, faces, nv, face_at, p);
            std::span<const float> xyz;
            if (map) xyz = float_vertices(vertices, v, nv, p);
            // A bad vertex (or too few for the faces) is reported by the slow path, in its own words.
            if constexpr (std::is_same_v<T, float>) {
                if (map) {
                    try {
                        detail::check_vertex_refit(old->mesh.wide, *map, xyz, p);
                    } catch (const InputError&) {
                        map = nullptr;
                    }
                }
            }
            std::vector<Triangle<T>>& tris = scratch_triangles_;
            if (!map)
                make_triangles_into<T>(
                    tris, nv, [&](std::size_t i) { return std::array<double, 3>{v(i, 0), v(i, 1), v(i, 2)}; }, nf,
                    face_at, p);
            auto state = std::make_shared<MeshState<T>>();
            // Into the buffers of the state before last when nobody held it any more: copying into memory
            // already paged in, rather than fresh pages, was most of a Python refit of a large mesh. When that
            // state has the old one's topology (the usual case: refits frame after frame), not even a copy:
            // the refit below rewrites every position in it (100 MB less to move each frame for the dragon).
            const bool same_topology = spare_topology_ == old->topology;
            state->mesh = std::move(spare_);
            spare_ = {};
            spare_topology_ = 0;
            if (!same_topology) state->mesh = old->mesh;
            state->topology = old->topology;
            state->face_count = nf;
            state->rebuilt_with = old->rebuilt_with;
            if (repair) {
                typename UpdatePolicy<T>::Config config = policy_->config();
                config.refit_threshold = refit_threshold;
                config.rebuild_threshold = rebuild_threshold;
                config.partial_max_fraction = partial_max_fraction;
                config.partial_min_share = partial_min_share;
                // With ray_ms, full rebuilds may also use the builder that made this tree (see policy.hpp's
                // two recipes), priced at its first build's time until one is timed.
                config.quality_rebuild.reset();
                config.quality_rebuild_ms = 0;
                if (own_recipe && recipe_.builder != BuilderKind::spatial_split &&
                    (recipe_.builder != config.rebuild.builder || recipe_.optimizer != config.rebuild.optimizer)) {
                    config.quality_rebuild = recipe_;
                    config.quality_rebuild_ms = build_ms_;
                }
                // New thresholds: the tree as it is now becomes the reference that growth is measured against.
                if (!same_policy(policy_->config(), config)) {
                    old->sync_binary(p);  // the policy measures the binary tree
                    policy_.emplace(old->mesh, config);
                }
                policy_->set_ray_ms(ray_ms);  // the caller's ray time may change every frame: not a new reference
                if constexpr (std::is_same_v<T, float>) {
                    if (map)
                        report = detail::update_vertices_checked(state->mesh, *map, xyz, nf, face_at, *policy_, p);
                    else
                        report = update<T>(state->mesh, tris, *policy_, p);
                } else {
                    report = update<T>(state->mesh, tris, *policy_, p);
                }
                if (report.action != UpdateAction::refit) state->topology = MeshState<T>::next_topology();
                if (report.action == UpdateAction::full_rebuild)
                    state->rebuilt_with = report.rebuilt_with_quality ? *config.quality_rebuild : config.rebuild;
            } else if (map) {
                if constexpr (std::is_same_v<T, float>) detail::refit_wide_vertices_checked(state->mesh.wide, *map, xyz, p);
                state->binary_from_wide = map;
            } else {
                detail::refit_checked<T>(state->mesh, tris, p);  // make_triangles_into checked them
            }
            install(std::move(state));
            // The old state's buffers are kept for the next refit if this was its last holder (no query,
            // Scene or snapshot has it): a moving mesh keeps two sets of buffers, not one per frame.
            if (old.use_count() == 1) {
                spare_ = std::move(old->mesh);
                spare_topology_ = old->topology;
            }
        }
        if (!repair) return nb::none();
        static constexpr const char* actions[] = {"refit", "partial", "rebuild"};
        nb::dict d;
        d["action"] = actions[int(report.action)];
        d["cost_before"] = report.cost_before;
        d["cost_after_refit"] = report.cost_after_refit;
        d["cost_after"] = report.cost_after;
        d["refit_ms"] = report.refit_ms;
        d["measure_ms"] = report.measure_ms;
        d["rebuild_ms"] = report.rebuild_ms;
        d["rebuilt_subtrees"] = report.rebuilt_subtrees;
        d["rebuilt_primitives"] = report.rebuilt_primitives;
        d["partial_skipped"] = report.partial_skipped;
        d["lost_ray_ms"] = report.lost_ray_ms;
        d["expected_rebuild_ms"] = report.expected_rebuild_ms;
        const bool full = report.action == UpdateAction::full_rebuild || report.rebuild_discarded;
        d["rebuilt_with"] = full ? nb::cast(report.rebuilt_with_quality ? "own" : "fast") : nb::none();
        d["rebuild_discarded"] = report.rebuild_discarded;
        d["rebuilt_cost"] = report.rebuilt_cost;
        return d;
    }

    // The vertex refit map for `state`'s tree and these faces (the Python layer's own array, the same every
    // call): made on the first refit of a tree, kept while refits keep its topology. Null where a vertex
    // refit does not apply: double, no wide form, a spatial split tree, faces out of range (the slow path
    // reports them). Called under writer_mutex_.
    template <class FaceAt>
    std::shared_ptr<const VertexRefitMap> vertex_map(const MeshState<T>& state, const AnyArray& faces, std::size_t nv,
                                                     const FaceAt& face_at, ThreadPool* pool) {
        if constexpr (!std::is_same_v<T, float>) {
            return nullptr;
        } else {
            if (state.mesh.wide.empty() || state.has_duplicates()) return nullptr;
            if (vertex_map_ && vertex_map_topology_ == state.topology && vertex_map_faces_ == faces.data())
                return vertex_map_;
            vertex_map_.reset();
            try {
                vertex_map_ = std::make_shared<const VertexRefitMap>(make_vertex_refit_map(
                    state.mesh, nv, faces.shape(0), face_at, pool));
            } catch (const InputError&) {
                return nullptr;  // faces out of range for these vertices: the slow path says which
            }
            vertex_map_topology_ = state.topology;
            vertex_map_faces_ = faces.data();
            return vertex_map_;
        }
    }

    // The vertices as 3 nv floats: the caller's array itself when it is C-contiguous float32, else converted
    // (rounded to float as make_triangles rounds) into a buffer kept for the next refit. Under writer_mutex_.
    std::span<const float> float_vertices(const AnyArray& vertices, const Strided2D<double>& v, std::size_t nv,
                                          ThreadPool* pool) {
        if (dtype_kind(vertices) == Kind::f32 && (nv < 2 || vertices.stride(0) == 3) && vertices.stride(1) == 1)
            return {static_cast<const float*>(vertices.data()), 3 * nv};
        scratch_vertices_.resize(3 * nv);
        float* out = scratch_vertices_.data();
        parallel_for(pool, 0, nv, 1 << 14, [&](std::size_t b, std::size_t e) {
            for (std::size_t i = b; i < e; ++i)
                for (std::size_t a = 0; a < 3; ++a) out[3 * i + a] = static_cast<float>(v(i, a));
        });
        return scratch_vertices_;
    }

    // Fills t, prim_id, u, v (and counters, points, normals when given) for each ray and returns (t, prim_id, u,
    // v): the caller's arrays, or new ones where it passed None.
    nb::tuple intersect(const AnyArray& origins, const AnyArray& directions, const IntervalArg& tmin,
                        const IntervalArg& tmax, nb::handle t_given, nb::handle prim_given, nb::handle u_given,
                        nb::handle v_given, nb::handle threads, nb::object counters, nb::object points,
                        nb::object normals, const std::string& ray_order) {
        const BatchOptions options = batch_options(threads, ray_order);
        const std::shared_ptr<ThreadPool> lease = pool_lease();
        const RayViews rays = ray_views(origins, directions, tmin, tmax);
        const std::size_t n = rays.size();
        const OutArray<T> t(t_given, n, "t"), u(u_given, n, "u"), v(v_given, n, "v");
        const OutArray<std::int32_t> prim(prim_given, n, "prim_id");
        const std::span<TraversalCounters> c = counter_span(counters, n);
        T* pts = optional_n3(points, n, "points");
        T* nrm = optional_n3(normals, n, "normals");
        // Normals are read from the leaf-order triangles; hits and points need the wide form only.
        const std::shared_ptr<MeshState<T>> state = nrm ? snapshot() : snapshot_wide();
        const MeshBvh<T>& mesh = state->mesh;
        std::optional<nb::gil_scoped_release> release(std::in_place);  // taken again to make the result
        const std::uint32_t* slot = nrm ? state->leaf_slots().data() : nullptr;
        constexpr T nan = std::numeric_limits<T>::quiet_NaN();
        // Rays are read from the caller's arrays, checked, traced (the 8-wide SIMD kernel for float, chosen once)
        // and written out in one pass, with no gathered copy of the rays or the hits (for cheap rays, such as
        // camera rays that mostly miss, those copies and a separate checking pass are a visible share).
        T *const t_out = t.data, *const u_out = u.data, *const v_out = v.data;
        std::int32_t* const prim_out = prim.data;
        // Without points or normals, this write alone: small enough to be inlined into the loop (the general
        // one below was a call per ray, 5% of a camera batch's time).
        auto write_hit = [t_out, u_out, v_out, prim_out](std::size_t i, const Ray<T>&, const Hit<T>& h) {
            t_out[i] = h.t;
            prim_out[i] = h.found() ? std::int32_t(h.prim) : -1;
            u_out[i] = h.u;
            v_out[i] = h.v;
        };
        auto write = [&](std::size_t i, const Ray<T>& ray, const Hit<T>& h) {
            write_hit(i, ray, h);
            if (pts) {
                const Vec3<T> p = h.found() ? ray.org + ray.dir * h.t : Vec3<T>{nan};
                pts[3 * i] = p.x, pts[3 * i + 1] = p.y, pts[3 * i + 2] = p.z;
            }
            if (nrm) {
                Vec3<T> g{nan};
                if (h.found()) {
                    const Triangle<T>& tri = mesh.triangles[slot[h.prim]];
                    g = cross(tri.p1 - tri.p0, tri.p2 - tri.p0);
                    g = g * (T(1) / std::sqrt(dot(g, g)));
                }
                nrm[3 * i] = g.x, nrm[3 * i + 1] = g.y, nrm[3 * i + 2] = g.z;
            }
        };
        with_rays(rays, [&](const auto& ray_at) {
            if (pts || nrm) intersect_each<T>(mesh, n, ray_at, write, lease.get(), options, c);
            else intersect_each<T>(mesh, n, ray_at, write_hit, lease.get(), options, c);
        });
        release.reset();
        return nb::make_tuple(t.array, prim.array, u.array, v.array);
    }

    // Fills out (None: a new array) with whether each ray hits anything, and returns it.
    nb::object occluded(const AnyArray& origins, const AnyArray& directions, const IntervalArg& tmin,
                        const IntervalArg& tmax, nb::handle out_given, nb::handle threads, nb::object counters,
                        const std::string& ray_order) {
        const BatchOptions options = batch_options(threads, ray_order);
        const std::shared_ptr<ThreadPool> lease = pool_lease();
        const RayViews rays = ray_views(origins, directions, tmin, tmax);
        const std::size_t n = rays.size();
        const OutArray<bool> out(out_given, n, "out");
        const std::span<TraversalCounters> c = counter_span(counters, n);
        const std::shared_ptr<MeshState<T>> state = snapshot_wide();
        const MeshBvh<T>& mesh = state->mesh;
        {
            nb::gil_scoped_release release;
            bool* result = out.data;
            with_rays(rays, [&](const auto& ray_at) {
                occluded_each<T>(mesh, n, ray_at, [result](std::size_t i, const Ray<T>&, bool o) { result[i] = o; },
                                 lease.get(), options, c);
            });
        }
        return out.array;
    }

    nb::dict stats(bool overlap) {
        const std::shared_ptr<MeshState<T>> state = snapshot();
        const MeshBvh<T>& mesh = state->mesh;
        TreeMetrics metrics;
        {
            nb::gil_scoped_release release;
            metrics = state->tree_metrics(sah());
        }
        if (overlap) {
            nb::gil_scoped_release release;
            std::lock_guard lock(state->epo_mutex);
            if (!state->epo) state->epo = end_point_overlap<T>(mesh.bvh, mesh.triangles, sah(), pool_lease().get());
        }
        nb::dict d;
        const BuildRecipe<T>& built = state->rebuilt_with ? *state->rebuilt_with : recipe_;
        d["builder"] = std::string(name(built.builder));
        d["optimizer"] = std::string(name(built.optimizer));
        {
            std::lock_guard lock(state->epo_mutex);
            if (state->epo) d["epo"] = *state->epo;
        }
        d["dtype"] = std::is_same_v<T, float> ? "float32" : "float64";
        d["triangles"] = state->face_count;
        d["references"] = mesh.triangles.size();  // more than triangles where spatial splits listed some twice
        d["sah_cost"] = metrics.sah_cost;
        d["traversal_cost"] = metrics.constants.traversal_cost;
        d["intersection_cost"] = metrics.constants.intersection_cost;
        d["nodes"] = metrics.nodes;
        d["leaves"] = metrics.leaves;
        d["max_depth"] = metrics.max_depth;
        d["mean_depth"] = metrics.mean_depth;
        d["min_leaf_prims"] = metrics.min_leaf_size;
        d["max_leaf_prims"] = metrics.max_leaf_size;
        d["mean_leaf_prims"] = metrics.mean_leaf_size;
        d["tree_bytes"] = metrics.bytes;
        d["bytes"] = mesh.bytes();
        // What ray queries traverse: the 8-wide SIMD form (float trees) or the binary tree (float64).
        d["ray_layout"] = mesh.wide.empty() ? "binary" : "wide8";
        d["wide_bytes"] = mesh.wide.bytes();
        d["wide_nodes"] = mesh.wide.nodes.size();
        d["simd"] = std::string(name(resolve(Isa::best)));
        d["build_ms"] = build_ms_;
        d["threads"] = threads_;
        const BuilderKind b = recipe_.builder;
        if (b == BuilderKind::binned_sah) d["bin_count"] = recipe_.binned_sah.bin_count;
        if (b == BuilderKind::spatial_split) {
            const auto& c = recipe_.spatial_split;
            d["bin_count"] = c.bin_count;
            d["spatial_bin_count"] = c.spatial_bin_count;
            d["alpha"] = c.alpha;
            d["max_growth"] = c.max_growth;
            d["unsplit"] = c.unsplit;
        }
        if (b == BuilderKind::hlbvh) {
            d["bin_count"] = recipe_.hlbvh.top_bin_count;
            d["top_bits"] = recipe_.hlbvh.top_bits;
        }
        if (recipe_.optimizer == OptimizerKind::treelet) {
            d["treelet_leaves"] = recipe_.treelet.treelet_leaves;
            d["treelet_iterations"] = recipe_.treelet.iterations;
            d["min_subtree_prims"] = recipe_.treelet.min_subtree_prims;
        }
        d["max_leaf_size"] = b == BuilderKind::binned_sah      ? recipe_.binned_sah.max_leaf_size
                             : b == BuilderKind::sweep_sah     ? recipe_.sweep_sah.max_leaf_size
                             : b == BuilderKind::spatial_split ? recipe_.spatial_split.max_leaf_size
                                                               : recipe_.collapse.max_leaf_size;
        return d;
    }

    std::size_t size() const { return snapshot_wide()->face_count; }
    nb::tuple bounds() const {
        const std::shared_ptr<MeshState<T>> state = snapshot();
        const MeshBvh<T>& mesh_ = state->mesh;
        if (mesh_.bvh.empty()) {
            constexpr T inf = std::numeric_limits<T>::infinity();
            return nb::make_tuple(nb::make_tuple(inf, inf, inf), nb::make_tuple(-inf, -inf, -inf));
        }
        const auto b = mesh_.bvh.nodes[0].bounds();
        return nb::make_tuple(nb::make_tuple(b.lo.x, b.lo.y, b.lo.z), nb::make_tuple(b.hi.x, b.hi.y, b.hi.z));
    }

    // ---- persistence (io/serialize.hpp); metadata is the Python layer's JSON recipe ----
    nb::bytes to_bytes(nb::handle metadata) const {
        const std::shared_ptr<MeshState<T>> state = snapshot();
        const std::string meta = blob(metadata);
        std::vector<std::byte> bytes;
        {
            nb::gil_scoped_release release;
            bytes = serialize_mesh_bvh(state->mesh, meta);
        }
        return nb::bytes(reinterpret_cast<const char*>(bytes.data()), bytes.size());
    }
    void save(const std::string& path, nb::handle metadata) const {
        const std::shared_ptr<MeshState<T>> state = snapshot();
        const std::string meta = blob(metadata);
        nb::gil_scoped_release release;
        try {
            save_mesh_bvh(path, state->mesh, meta);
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

    // The cache lines of a row of three floats (it may straddle two).
    static void prefetch_row(const std::uint8_t* p) {
        __builtin_prefetch(p);
        __builtin_prefetch(p + 11);
    }

    // Rays from arrays (checked: the first bad ray is named).
    // The caller's ray arrays read in place, ray by ray, rounded to T (shapes and dtypes checked here; values
    // by check_rays).
    struct RayViews {
        Strided2D<T> o, d;
        Strided1D<T> lo, hi;
        std::size_t n;
        [[nodiscard]] std::size_t size() const { return n; }
        Ray<T> operator()(std::size_t i) const {
            return {{o(i, 0), o(i, 1), o(i, 2)}, lo(i), {d(i, 0), d(i, 1), d(i, 2)}, hi(i)};
        }
    };
    // The common case read without a dtype switch per element (float32 trees): float32 origins and directions
    // with each row's three floats adjacent (any row stride), tmin and tmax float32 arrays or broadcast scalars.
    struct FloatRays {
        const std::uint8_t *o, *d, *lo, *hi;
        std::int64_t so, sd, slo, shi;  // strides in bytes
        Ray<T> operator()(std::size_t i) const {
            const auto* a = reinterpret_cast<const float*>(o + std::int64_t(i) * so);
            const auto* b = reinterpret_cast<const float*>(d + std::int64_t(i) * sd);
            return {{a[0], a[1], a[2]}, *reinterpret_cast<const float*>(lo + std::int64_t(i) * slo),
                    {b[0], b[1], b[2]}, *reinterpret_cast<const float*>(hi + std::int64_t(i) * shi)};
        }
        // Ray i asked for ahead (a batch traced in sorted order reads its rays scattered).
        void prefetch(std::size_t i) const {
            prefetch_row(o + std::int64_t(i) * so);
            prefetch_row(d + std::int64_t(i) * sd);
        }
        // Rays [i, i + 8) as one packet: straight from the arrays where tmin and tmax are scalars (an (n, 6)
        // array's halves, say), else through copies of the rays.
        bool make_packet(std::size_t i, float spread, RayPacket& p) const
            requires std::is_same_v<T, float>
        {
            if (slo == 0 && shi == 0)
                return boxwood::make_packet_strided(o + std::int64_t(i) * so, so, d + std::int64_t(i) * sd, sd,
                                                    *reinterpret_cast<const float*>(lo), *reinterpret_cast<const float*>(hi),
                                                    spread, p);
            Ray<float> rays[packet_width];
            for (std::size_t k = 0; k < packet_width; ++k) rays[k] = (*this)(i + k);
            return boxwood::make_packet(rays, spread, p);
        }
    };
    // The commonest case of all: C-contiguous (n, 3) float32 origins and directions and scalar tmin and tmax.
    // Read at a fixed stride, it costs a camera ray a few ns less than FloatRays' strided reads.
    struct PackedFloatRays {
        const float *o, *d;
        float lo, hi;
        Ray<T> operator()(std::size_t i) const {
            const float* a = o + 3 * i;
            const float* b = d + 3 * i;
            return {{a[0], a[1], a[2]}, lo, {b[0], b[1], b[2]}, hi};
        }
        void prefetch(std::size_t i) const {
            prefetch_row(reinterpret_cast<const std::uint8_t*>(o + 3 * i));
            prefetch_row(reinterpret_cast<const std::uint8_t*>(d + 3 * i));
        }
        // Rays [i, i + 8) as one packet straight from the arrays (intersect_each's optional reader call).
        bool make_packet(std::size_t i, float spread, RayPacket& p) const
            requires std::is_same_v<T, float>
        {
            return boxwood::make_packet_xyz(o + 3 * i, d + 3 * i, lo, hi, spread, p);
        }
    };
    // Calls f(ray_at) with PackedFloatRays or FloatRays where they apply and the general RayViews otherwise.
    template <class F>
    static void with_rays(const RayViews& r, F&& f) {
        if constexpr (std::is_same_v<T, float>) {
            // A broadcast scalar (stride 0, float64 from a Python float) is read once, as RayViews reads it,
            // and the fast view points at that float.
            float lo_value = 0, hi_value = 0;
            const bool lo_ok = !r.lo.f64 || r.lo.s0 == 0, hi_ok = !r.hi.f64 || r.hi.s0 == 0;
            if (r.o.kind == Kind::f32 && r.d.kind == Kind::f32 && r.o.s1 == 4 && r.d.s1 == 4 && lo_ok && hi_ok && r.n > 0) {
                const std::uint8_t* lo = r.lo.data;
                const std::uint8_t* hi = r.hi.data;
                if (r.lo.f64) lo_value = r.lo(0), lo = reinterpret_cast<const std::uint8_t*>(&lo_value);
                if (r.hi.f64) hi_value = r.hi(0), hi = reinterpret_cast<const std::uint8_t*>(&hi_value);
                if (r.o.s0 == 12 && r.d.s0 == 12 && r.lo.s0 == 0 && r.hi.s0 == 0)
                    return f(PackedFloatRays{reinterpret_cast<const float*>(r.o.data), reinterpret_cast<const float*>(r.d.data),
                                             *reinterpret_cast<const float*>(lo), *reinterpret_cast<const float*>(hi)});
                return f(FloatRays{r.o.data, r.d.data, lo, hi, r.o.s0, r.d.s0, r.lo.s0, r.hi.s0});
            }
        }
        f(r);
    }

    static RayViews ray_views(const AnyArray& origins, const AnyArray& directions, const IntervalArg& tmin,
                              const IntervalArg& tmax) {
        const auto o = view_n3<T>(origins, "origins", true);
        const auto d = view_n3<T>(directions, "directions", true);
        const std::size_t n = origins.shape(0);
        if (directions.shape(0) != n) throw nb::value_error("origins and directions must have the same length");
        return {o, d, view_n<T>(tmin, "tmin", n), view_n<T>(tmax, "tmax", n), n};
    }

    // The rays gathered into one array and checked, for the queries that take a span of rays.
    static std::vector<Ray<T>> gather_rays(const AnyArray& origins, const AnyArray& directions, const IntervalArg& tmin,
                                           const IntervalArg& tmax, ThreadPool& pool, std::size_t threads) {
        const RayViews views = ray_views(origins, directions, tmin, tmax);
        std::vector<Ray<T>> rays(views.size());
        nb::gil_scoped_release release;
        parallel_for(&pool, 0, rays.size(), 1 << 14, [&](std::size_t b, std::size_t e) {
            for (std::size_t i = b; i < e; ++i) rays[i] = views(i);
        }, threads);
        check_rays<T>(rays, &pool);
        return rays;
    }

private:
    // Metadata as bytes: the Python layer's JSON recipe and faces (bytes), or any str (UTF-8).
    static std::string blob(nb::handle metadata) {
        if (nb::isinstance<nb::bytes>(metadata)) {
            const nb::bytes b = nb::borrow<nb::bytes>(metadata);
            return {b.c_str(), b.size()};
        }
        return nb::cast<std::string>(metadata);
    }

    // The update policy's config for a fresh tree: the defaults with this recipe's cost constants.
    typename UpdatePolicy<T>::Config policy_config(typename UpdatePolicy<T>::Config config = {}) const {
        config.sah = sah();
        return config;
    }
    void install(std::shared_ptr<MeshState<T>> state) {
        if (!policy_) policy_.emplace(state->mesh, policy_config());  // the built tree is the reference
        std::lock_guard lock(*mutex_);
        state_ = std::move(state);
    }
    static bool same_policy(const typename UpdatePolicy<T>::Config& a, const typename UpdatePolicy<T>::Config& b) {
        return a.refit_threshold == b.refit_threshold && a.rebuild_threshold == b.rebuild_threshold &&
               a.partial_max_fraction == b.partial_max_fraction && a.partial_min_share == b.partial_min_share &&
               a.quality_rebuild.has_value() == b.quality_rebuild.has_value();
    }

    static nb::tuple wrap(LoadedMeshBvh<T>&& loaded) {
        nb::object tree = nb::cast(PyMeshBvh(std::move(loaded.mesh)));
        return nb::make_tuple(tree, nb::bytes(loaded.metadata.data(), loaded.metadata.size()));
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

    // The cost constants the tree was built with (every config carries the same ones).
    [[nodiscard]] const SahCost& sah() const { return recipe_.binned_sah.sah; }

    BuildRecipe<T> recipe_;
    std::shared_ptr<MeshState<T>> state_;  // guarded by mutex_
    double build_ms_ = 0;
    std::size_t threads_ = 1;
    std::optional<UpdatePolicy<T>> policy_;  // guarded by writer_mutex_; made by the first update()
    // Guarded by writer_mutex_: the triangles of the last refit, and the buffers of the tree before last (see
    // move_vertices), reused frame after frame.
    std::vector<Triangle<T>> scratch_triangles_;
    std::vector<float> scratch_vertices_;
    // The vertex refit map of the tree with topology vertex_map_topology_ and the faces at vertex_map_faces_.
    std::shared_ptr<const VertexRefitMap> vertex_map_;
    std::uint64_t vertex_map_topology_ = 0;
    const void* vertex_map_faces_ = nullptr;
    MeshBvh<T> spare_;
    std::uint64_t spare_topology_ = 0;  // spare_'s MeshState::topology; 0 for none
    std::unique_ptr<std::mutex> mutex_ = std::make_unique<std::mutex>();
    std::unique_ptr<std::mutex> writer_mutex_ = std::make_unique<std::mutex>();
};

template <class T>
void register_mesh_bvh(nb::module_& m, const char* name) {
    using C = PyMeshBvh<T>;
    nb::class_<C>(m, name)
        .def(nb::init<const AnyArray&, const AnyArray&, const std::optional<std::string>&, const std::optional<std::string>&,
                      const std::optional<std::string>&, const nb::dict&, nb::handle>(),
             "vertices"_a, "faces"_a, "builder"_a.none(), "optimizer"_a.none(), "quality"_a.none(), "settings"_a,
             "threads"_a.none())
        .def("intersect", &C::intersect, "origins"_a, "directions"_a, "tmin"_a, "tmax"_a, "t"_a.none(),
             "prim_id"_a.none(), "u"_a.none(), "v"_a.none(), "threads"_a.none(), "counters"_a.none(), "points"_a.none(),
             "normals"_a.none(), "ray_order"_a = "auto")
        .def("occluded", &C::occluded, "origins"_a, "directions"_a, "tmin"_a, "tmax"_a, "out"_a.none(),
             "threads"_a.none(), "counters"_a.none(), "ray_order"_a = "auto")
        .def("stats", &C::stats, "overlap"_a = false)
        .def("bounds", &C::bounds)
        .def("set_recipe", &C::set_recipe, "builder"_a.none(), "optimizer"_a.none(), "quality"_a.none(), "settings"_a,
             "build_ms"_a, "threads"_a)
        .def("move_vertices", &C::move_vertices, "vertices"_a, "faces"_a, "repair"_a, "refit_threshold"_a,
             "rebuild_threshold"_a, "partial_max_fraction"_a, "partial_min_share"_a, "ray_ms"_a, "own_recipe"_a,
             "threads"_a.none(),
             "Refit to new vertices (same faces); with repair, refit and repair by the update policy")
        .def("to_bytes", &C::to_bytes, "metadata"_a)
        .def("save", &C::save, "path"_a, "metadata"_a)
        .def_static("from_buffer", &C::from_buffer, "buffer"_a, "(tree, metadata bytes) from a buffer holding a BVH file")
        .def_static("from_file", &C::from_file, "path"_a, "(tree, metadata bytes) from a BVH file, memory-mapped")
        .def("__len__", &C::size);
}

}  // namespace boxwood::python
