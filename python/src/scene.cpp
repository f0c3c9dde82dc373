// Two-level scenes (include/boxwood/scene.hpp) bound as SceneF32 and SceneF64: instances of MeshBvhF32 /
// MeshBvhF64 trees, which are shared (the instance holds the tree's current state by shared_ptr, not a
// copy), placed by affine transforms under a top-level BVH. Queries may run from several Python threads;
// changes wait for running queries (a shared mutex, taken after the GIL is released, so neither side can
// hold the GIL while it waits).
#include <shared_mutex>

#include "boxwood/scene.hpp"
#include "queries.hpp"

namespace boxwood::python {

namespace {

template <class T>
class PyScene {
public:
    std::uint32_t add(const PyMeshBvh<T>& bvh, const std::optional<std::array<double, 12>>& transform,
                      std::uint32_t mask) {
        const std::shared_ptr<MeshState<T>> state = bvh.snapshot();
        const Transform<T> to_world = placement<T>(transform);
        nb::gil_scoped_release release;
        std::unique_lock lock(*mutex_);
        return scene_.add(std::shared_ptr<const MeshBvh<T>>(state, &state->mesh), to_world, mask);
    }
    void set_transform(std::uint32_t id, const std::optional<std::array<double, 12>>& transform) {
        const Transform<T> to_world = placement<T>(transform);
        nb::gil_scoped_release release;
        std::unique_lock lock(*mutex_);
        scene_.set_transform(id, to_world);
    }
    void set_mask(std::uint32_t id, std::uint32_t mask) {
        nb::gil_scoped_release release;
        std::unique_lock lock(*mutex_);
        scene_.set_mask(id, mask);
    }
    void remove(std::uint32_t id) {
        nb::gil_scoped_release release;
        std::unique_lock lock(*mutex_);
        scene_.remove(id);
    }
    void commit(nb::handle threads) {
        const Lease lease(threads);
        nb::gil_scoped_release release;
        std::unique_lock lock(*mutex_);
        scene_.commit({}, lease.whole());
    }
    std::size_t size() const { return scene_.size(); }

    nb::tuple intersect(const AnyArray& origins, const AnyArray& directions, const IntervalArg& tmin,
                        const IntervalArg& tmax, std::uint32_t mask, nb::handle threads, const std::string& ray_order) {
        const Lease lease(threads, ray_order);
        const std::vector<Ray<T>> rays =
            PyMeshBvh<T>::gather_rays(origins, directions, tmin, tmax, *lease.pool, lease.options.threads);
        const std::size_t n = rays.size();
        std::vector<T> t(n), u(n), v(n);
        std::vector<std::uint32_t> instance(n), prim(n);
        {
            nb::gil_scoped_release release;
            std::shared_lock lock(*mutex_);
            std::vector<SceneHit<T>> hits(n);
            scene_.intersect_batch(rays, hits, lease.pool.get(), lease.options, mask);
            for (std::size_t i = 0; i < n; ++i)
                t[i] = hits[i].t, u[i] = hits[i].u, v[i] = hits[i].v, instance[i] = hits[i].instance, prim[i] = hits[i].prim;
        }
        return nb::make_tuple(to_numpy(std::move(t), n), ids_to_numpy(std::move(instance), n),
                              ids_to_numpy(std::move(prim), n), to_numpy(std::move(u), n), to_numpy(std::move(v), n));
    }

    nb::object occluded(const AnyArray& origins, const AnyArray& directions, const IntervalArg& tmin,
                        const IntervalArg& tmax, std::uint32_t mask, nb::handle threads, const std::string& ray_order) {
        const Lease lease(threads, ray_order);
        const std::vector<Ray<T>> rays =
            PyMeshBvh<T>::gather_rays(origins, directions, tmin, tmax, *lease.pool, lease.options.threads);
        const std::size_t n = rays.size();
        std::vector<std::uint8_t> out(n);
        {
            nb::gil_scoped_release release;
            std::shared_lock lock(*mutex_);
            scene_.occluded_batch(rays, {reinterpret_cast<bool*>(out.data()), n}, lease.pool.get(), lease.options, mask);
        }
        return to_numpy(std::move(out), n, 0, nb::dtype<bool>());
    }

    nb::tuple closest_point(const AnyArray& points, double max_distance, std::uint32_t mask, nb::handle threads) {
        const Lease lease(threads);
        const std::vector<Vec3<T>> p = gather_points<T>(points, "points", lease);
        if (!(max_distance >= 0)) throw nb::value_error("max_distance must be >= 0 (inf for no limit)");
        const std::size_t n = p.size();
        std::vector<T> distance(n), point(3 * n), u(n), v(n);
        std::vector<std::uint32_t> instance(n), prim(n);
        {
            nb::gil_scoped_release release;
            std::shared_lock lock(*mutex_);
            std::vector<SceneClosestPoint<T>> out(n);
            scene_.closest_point_batch(p, out, lease.pool.get(), lease.options, T(max_distance), mask);
            constexpr T nan = std::numeric_limits<T>::quiet_NaN();
            for (std::size_t i = 0; i < n; ++i) {
                const SceneClosestPoint<T>& c = out[i];
                distance[i] = c.distance, instance[i] = c.instance, prim[i] = c.prim, u[i] = c.u, v[i] = c.v;
                for (std::size_t a = 0; a < 3; ++a) point[3 * i + a] = c.found() ? c.point[a] : nan;
            }
        }
        return nb::make_tuple(to_numpy(std::move(distance), n), ids_to_numpy(std::move(instance), n),
                              ids_to_numpy(std::move(prim), n), to_numpy(std::move(point), n, 3),
                              to_numpy(std::move(u), n), to_numpy(std::move(v), n));
    }

    nb::tuple overlap_box(const AnyArray& lo, const AnyArray& hi, std::uint32_t mask, nb::handle threads) {
        const auto l = view_n3<T>(lo, "lo", true), h = view_n3<T>(hi, "hi", true);
        const std::size_t n = lo.shape(0);
        if (hi.shape(0) != n) throw nb::value_error("lo and hi must have the same length");
        std::vector<Aabb<T>> boxes(n);
        for (std::size_t i = 0; i < n; ++i) {
            boxes[i] = {{l(i, 0), l(i, 1), l(i, 2)}, {h(i, 0), h(i, 1), h(i, 2)}};
            if (!detail::valid_box(boxes[i]))
                throw nb::value_error(("boxes[" + std::to_string(i) + "]: need finite corners with lo <= hi on every axis").c_str());
        }
        return region(n, threads, [&](std::size_t i, auto& inst, auto& prim) { scene_.overlap_box(boxes[i], inst, prim, mask); });
    }

    nb::tuple overlap_sphere(const AnyArray& centers, const IntervalArg& radii, std::uint32_t mask, nb::handle threads) {
        const auto c = view_n3<T>(centers, "centers", true);
        const std::size_t n = centers.shape(0);
        const Strided1D<T> r = view_n<T>(radii, "radii", n);
        std::vector<Vec3<T>> cs(n);
        std::vector<T> rs(n);
        for (std::size_t i = 0; i < n; ++i) {
            cs[i] = {c(i, 0), c(i, 1), c(i, 2)}, rs[i] = r(i);
            if (!detail::valid_sphere(cs[i], rs[i]))
                throw nb::value_error(("spheres[" + std::to_string(i) + "]: need a finite centre and a finite radius >= 0").c_str());
        }
        return region(n, threads, [&](std::size_t i, auto& inst, auto& prim) {
            scene_.overlap_sphere(cs[i], rs[i], inst, prim, mask);
        });
    }

private:
    // Runs query(i, instances, prims) for every region and packs the (sorted) rows into CSR, dropping
    // repeated (instance, prim) entries (a spatial split BLAS lists some triangles twice).
    template <class Query>
    nb::tuple region(std::size_t n, nb::handle threads, Query&& query) {
        const Lease lease(threads);
        std::vector<std::int64_t> offsets(n + 1, 0);
        std::vector<std::uint32_t> instance, prim;
        {
            nb::gil_scoped_release release;
            std::shared_lock lock(*mutex_);
            std::vector<std::vector<std::uint32_t>> inst_rows(n), prim_rows(n);
            parallel_for(lease.pool.get(), 0, n, 16, [&](std::size_t b, std::size_t e) {
                for (std::size_t i = b; i < e; ++i) {
                    query(i, inst_rows[i], prim_rows[i]);
                    std::size_t k = 0;
                    for (std::size_t j = 0; j < prim_rows[i].size(); ++j)
                        if (k == 0 || inst_rows[i][j] != inst_rows[i][k - 1] || prim_rows[i][j] != prim_rows[i][k - 1])
                            inst_rows[i][k] = inst_rows[i][j], prim_rows[i][k] = prim_rows[i][j], ++k;
                    inst_rows[i].resize(k), prim_rows[i].resize(k);
                }
            }, lease.options.threads);
            for (std::size_t i = 0; i < n; ++i) offsets[i + 1] = offsets[i] + std::int64_t(prim_rows[i].size());
            instance.reserve(std::size_t(offsets[n]));
            prim.reserve(std::size_t(offsets[n]));
            for (std::size_t i = 0; i < n; ++i) {
                instance.insert(instance.end(), inst_rows[i].begin(), inst_rows[i].end());
                prim.insert(prim.end(), prim_rows[i].begin(), prim_rows[i].end());
            }
        }
        const std::size_t m = prim.size();
        return nb::make_tuple(to_numpy(std::move(offsets), n + 1), ids_to_numpy(std::move(instance), m),
                              ids_to_numpy(std::move(prim), m));
    }

    Scene<T> scene_;
    std::unique_ptr<std::shared_mutex> mutex_ = std::make_unique<std::shared_mutex>();
};

template <class T>
void register_scene_of(nb::module_& m, const char* name) {
    using C = PyScene<T>;
    nb::class_<C>(m, name)
        .def(nb::init<>())
        .def("add", &C::add, "bvh"_a, "transform"_a.none(), "mask"_a)
        .def("set_transform", &C::set_transform, "id"_a, "transform"_a.none())
        .def("set_mask", &C::set_mask, "id"_a, "mask"_a)
        .def("remove", &C::remove, "id"_a)
        .def("commit", &C::commit, "threads"_a.none())
        .def("intersect", &C::intersect, "origins"_a, "directions"_a, "tmin"_a, "tmax"_a, "mask"_a, "threads"_a.none(),
             "ray_order"_a = "auto")
        .def("occluded", &C::occluded, "origins"_a, "directions"_a, "tmin"_a, "tmax"_a, "mask"_a, "threads"_a.none(),
             "ray_order"_a = "auto")
        .def("closest_point", &C::closest_point, "points"_a, "max_distance"_a, "mask"_a, "threads"_a.none())
        .def("overlap_box", &C::overlap_box, "lo"_a, "hi"_a, "mask"_a, "threads"_a.none())
        .def("overlap_sphere", &C::overlap_sphere, "centers"_a, "radii"_a, "mask"_a, "threads"_a.none())
        .def("__len__", &C::size);
}

}  // namespace

void register_scene(nb::module_& m) {
    register_scene_of<float>(m, "SceneF32");
    register_scene_of<double>(m, "SceneF64");
}

}  // namespace boxwood::python
