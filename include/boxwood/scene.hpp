#pragma once
// Two-level scenes: instances of shared mesh BVHs (bottom level, BLAS) placed by affine transforms, under a
// top-level BVH (TLAS) built over the instances' world boxes with the same builders as meshes.
//
// Rays are carried into an instance's object space by its inverse transform without renormalising the
// direction, so the ray parameter t means the same point in both spaces and hits from different instances
// compare directly. Moving an instance changes only its transform and the TLAS: the BLAS, shared by every
// instance of that mesh, is untouched. This is the split of Embree's instancing and of the DXR/OptiX
// acceleration-structure model.
#include <algorithm>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <memory>
#include <span>
#include <stdexcept>
#include <string>
#include <type_traits>
#include <vector>

#include "boxwood/build/builder.hpp"
#include "boxwood/build/wide_collapse.hpp"
#include "boxwood/input.hpp"
#include "boxwood/math/transform.hpp"
#include "boxwood/mesh_bvh.hpp"
#include "boxwood/overlap.hpp"
#include "boxwood/primitive/point_triangle.hpp"
#include "boxwood/primitive/triangle_box.hpp"
#include "boxwood/query/closest_point.hpp"
#include "boxwood/query/overlap.hpp"
#include "boxwood/traverse/batch.hpp"
#include "boxwood/traverse/ray_single.hpp"
#include "boxwood/traverse/region.hpp"
#include "boxwood/traverse/wide.hpp"

namespace boxwood {

// A ray hit in a scene: the instance and the caller's triangle index within that instance's mesh.
template <class T>
struct SceneHit {
    T t = std::numeric_limits<T>::infinity();
    std::uint32_t instance = invalid_id;
    std::uint32_t prim = invalid_id;
    T u = T(0), v = T(0);

    [[nodiscard]] constexpr bool found() const { return prim != invalid_id; }
};

// The closest point of a scene: world-space distance and point, the instance and its triangle.
template <class T>
struct SceneClosestPoint {
    T distance = std::numeric_limits<T>::infinity();
    std::uint32_t instance = invalid_id;
    std::uint32_t prim = invalid_id;
    Vec3<T> point{};
    T u = T(0), v = T(0);

    [[nodiscard]] constexpr bool found() const { return prim != invalid_id; }
};

// Region queries over a scene, in CSR form: query q owns entries [offsets[q], offsets[q + 1]) of
// (instance, prim), sorted by instance then prim.
struct SceneOverlap {
    std::vector<std::int64_t> offsets;
    std::vector<std::uint32_t> instance;
    std::vector<std::uint32_t> prim;
};

template <class T>
class Scene {
public:
    using Mesh = MeshBvh<T>;
    static constexpr std::uint32_t all_masks = 0xffffffffu;

    struct Instance {
        std::shared_ptr<const Mesh> mesh;
        Transform<T> to_world, to_object;
        std::uint32_t mask = all_masks;
        // Uniform scale s when to_world is a similarity (s times a rotation, maybe a reflection): what
        // distances scale by. 0 for any other affine map (closest-point queries refuse those instances).
        T scale = T(0);
        bool alive = false;
    };

    // Adds an instance of `mesh` placed by `to_world` and returns its id (ids are stable: a removed instance's id
    // is not reused). The mesh is shared, not copied. Takes effect at the next commit().
    std::uint32_t add(std::shared_ptr<const Mesh> mesh, const Transform<T>& to_world = {},
                      std::uint32_t mask = all_masks) {
        if (!mesh) throw std::invalid_argument("Scene::add: the mesh is null");
        if (instances_.size() >= std::size_t(invalid_id) - 1) throw std::length_error("Scene::add: too many instances");
        Instance inst;
        inst.mesh = std::move(mesh);
        inst.mask = mask;
        inst.alive = true;
        place(inst, to_world, instances_.size());
        instances_.push_back(std::move(inst));
        dirty_ = true;
        return std::uint32_t(instances_.size() - 1);
    }

    void set_transform(std::uint32_t id, const Transform<T>& to_world) {
        Instance& inst = live(id, "set_transform");
        place(inst, to_world, id);
        dirty_ = true;
    }
    void set_mask(std::uint32_t id, std::uint32_t mask) {
        live(id, "set_mask").mask = mask;  // read at query time: no commit needed
    }
    void remove(std::uint32_t id) {
        Instance& inst = live(id, "remove");
        inst.alive = false;
        inst.mesh.reset();
        dirty_ = true;
    }

    // Rebuilds the TLAS over the live instances' world boxes. Queries see the scene as of the last commit; a
    // query before the first commit, or after changes without one, throws.
    void commit(const BuildRecipe<T>& recipe = {}, ThreadPool* pool = nullptr) {
        std::vector<Aabb<T>> boxes;
        std::vector<std::uint32_t> ids;
        for (std::size_t i = 0; i < instances_.size(); ++i) {
            const Instance& inst = instances_[i];
            if (!inst.alive || inst.mesh->bvh.empty()) continue;
            boxes.push_back(world_box(inst));
            ids.push_back(std::uint32_t(i));
        }
        tlas_ = build_bvh<T>(boxes, recipe, pool);
        // TLAS leaves refer to instance ids directly: prim_ids[slot] is a position in `ids`.
        for (std::uint32_t& p : tlas_.prim_ids) p = ids[p];
        world_boxes_.assign(instances_.size(), Aabb<T>{});
        for (std::size_t k = 0; k < ids.size(); ++k) world_boxes_[ids[k]] = boxes[k];
        // Float scenes also get the TLAS's 8-wide form (leaves of up to four instances, each still tested
        // by its own box): the binary walk's scalar box tests were most of a scene ray's time outside its BLAS.
        if constexpr (std::is_same_v<T, float>)
            wide_tlas_ = tlas_.empty() ? WideBvh<8>{} : WideCollapse<8>::collapse(tlas_, {.max_leaf_size = 4});
        // What a ray may read (the TLAS and each distinct mesh once), for the batches' choice of order.
        tree_bytes_ = tlas_.nodes.size() * sizeof(BinaryNode<T>) + wide_tlas_.nodes.size() * sizeof(WideNode<8>);
        std::vector<const Mesh*> meshes;
        for (const std::uint32_t id : ids) meshes.push_back(instances_[id].mesh.get());
        std::sort(meshes.begin(), meshes.end());
        meshes.erase(std::unique(meshes.begin(), meshes.end()), meshes.end());
        for (const Mesh* m : meshes)
            tree_bytes_ += m->wide.empty() ? detail::tree_bytes(m->bvh, std::span<const Triangle<T>>(m->triangles)) : m->wide.bytes();
        dirty_ = false;
        committed_ = true;
    }

    [[nodiscard]] std::size_t size() const { return instances_.size(); }
    [[nodiscard]] const Instance& instance(std::uint32_t id) const {
        if (id >= instances_.size()) throw std::out_of_range("Scene: no instance " + std::to_string(id));
        return instances_[id];
    }
    [[nodiscard]] const BinaryBvh<T>& tlas() const { return tlas_; }

    // Closest hit over instances whose mask shares a bit with `mask`.
    [[nodiscard]] SceneHit<T> intersect(Ray<T> ray, std::uint32_t mask = all_masks,
                                        TraversalCounters* counters = nullptr) const {
        check_committed();
        SceneHit<T> best;
        const RayBoxPrecomputed<T> rb(ray);
        walk_tlas(ray, counters, [&](const std::uint32_t* ids, std::uint32_t begin, std::uint32_t end) {
            for (std::uint32_t s = begin; s < end; ++s) {
                const std::uint32_t id = ids[s];
                const Instance& inst = instances_[id];
                if (!(inst.mask & mask) || !enters(rb, ray, id)) continue;
                const Hit<T> h = boxwood::intersect(*inst.mesh, object_ray(inst, ray), counters);
                if (h.found() && h.t < ray.tmax) {
                    ray.tmax = h.t;
                    best = {h.t, id, h.prim, h.u, h.v};
                }
            }
            return false;
        });
        return best;
    }

    [[nodiscard]] bool occluded(Ray<T> ray, std::uint32_t mask = all_masks, TraversalCounters* counters = nullptr) const {
        check_committed();
        bool found = false;
        const RayBoxPrecomputed<T> rb(ray);
        walk_tlas(ray, counters, [&](const std::uint32_t* ids, std::uint32_t begin, std::uint32_t end) {
            for (std::uint32_t s = begin; s < end; ++s) {
                const Instance& inst = instances_[ids[s]];
                if (!(inst.mask & mask) || !enters(rb, ray, ids[s])) continue;
                if (boxwood::occluded(*inst.mesh, object_ray(inst, ray), counters))
                    return found = true;
            }
            return false;
        });
        return found;
    }

    // The world-space closest point within max_distance. Every instance within reach must be placed by a
    // similarity (rotation, reflection, uniform scale, translation): under shear or non-uniform scale the
    // nearest point in object space is not the nearest in the world, and such an instance raises InputError.
    [[nodiscard]] SceneClosestPoint<T> closest_point(const Vec3<T>& p, T max_distance = std::numeric_limits<T>::infinity(),
                                                     std::uint32_t mask = all_masks) const {
        check_committed();
        detail::check_max_distance(max_distance);
        SceneClosestPoint<T> best;
        T radius2 = max_distance * max_distance;
        traverse_nearest(tlas_, p, radius2, [&](std::uint32_t begin, std::uint32_t end) {
            for (std::uint32_t s = begin; s < end; ++s) {
                const std::uint32_t id = tlas_.prim_ids[s];
                const Instance& inst = instances_[id];
                if (!(inst.mask & mask)) continue;
                if (inst.scale == T(0))
                    throw InputError("instances", id, "instance " + std::to_string(id) +
                                     ": closest_point needs a similarity transform (no shear or non-uniform scale)");
                // The object-space search radius is the world radius over the scale, widened by a few ulps so
                // that rounding in the transform cannot drop a candidate at exactly the radius.
                const T reach = std::sqrt(radius2) / inst.scale * (T(1) + T(16) * std::numeric_limits<T>::epsilon());
                const ClosestPoint<T> c = boxwood::closest_point(*inst.mesh, inst.to_object.apply_point(p), reach);
                if (!c.found()) continue;
                const Vec3<T> q = inst.to_world.apply_point(c.point);
                const T d2 = dot(q - p, q - p);
                if (d2 < radius2 || (!best.found() && d2 <= radius2)) {
                    radius2 = d2;
                    best = {std::sqrt(d2), id, c.prim, q, c.u, c.v};
                }
            }
        });
        return best;
    }

    // Every (instance, triangle) whose world-space triangle intersects the box, sorted. The exact test runs on
    // the triangle carried into the world, so it is exact under any affine placement.
    void overlap_box(const Aabb<T>& box, std::vector<std::uint32_t>& instance_out, std::vector<std::uint32_t>& prim_out,
                     std::uint32_t mask = all_masks) const {
        collect(box, mask, [&](const Triangle<T>& world) {
            const Aabb<T> tb = world.bounds();
            return box.contains(tb) || (detail::boxes_overlap(tb, box) && triangle_box_overlap(world, box));
        }, [&](const Aabb<T>& world_node) { return box.contains(world_node); }, instance_out, prim_out);
    }

    // Every (instance, triangle) whose world-space triangle comes within `radius` of `centre`, sorted.
    void overlap_sphere(const Vec3<T>& centre, T radius, std::vector<std::uint32_t>& instance_out,
                        std::vector<std::uint32_t>& prim_out, std::uint32_t mask = all_masks) const {
        const T r2 = radius * radius;
        const Aabb<T> box{centre - Vec3<T>(radius), centre + Vec3<T>(radius)};
        collect(box, mask, [&](const Triangle<T>& world) {
            return closest_point_on_triangle(centre, world).distance_squared <= r2;
        }, [&](const Aabb<T>& world_node) { return detail::box_point_farthest_squared(world_node, centre) <= r2; },
                instance_out, prim_out);
    }

    // Batched forms, spread over the pool. Rays batches follow options.order (traverse/ray_order.hpp) as a mesh's
    // do, the tree's size being the TLAS and its distinct meshes.
    void intersect_batch(std::span<const Ray<T>> rays, std::span<SceneHit<T>> hits, ThreadPool* pool,
                         const BatchOptions& options = {}, std::uint32_t mask = all_masks,
                         std::span<TraversalCounters> counters = {}) const {
        check_batch(rays.size(), hits.size(), counters.size(), "intersect_batch");
        if (committed_ && !tlas_.empty() &&
            detail::batch_in_ray_order<T>(rays, hits, counters, tlas_.nodes[0].bounds(), tree_bytes_, pool, options,
                                          [&](auto r, auto h, auto c, const BatchOptions& o) {
                                              intersect_batch(r, h, pool, o, mask, c);
                                          }))
            return;
        parallel_for(pool, 0, rays.size(), options.chunk_for(rays.size()), [&](std::size_t b, std::size_t e) {
            for (std::size_t i = b; i < e; ++i) {
                if (!counters.empty()) counters[i] = {};
                hits[i] = intersect(rays[i], mask, counters.empty() ? nullptr : &counters[i]);
            }
        }, options.threads);
    }
    void occluded_batch(std::span<const Ray<T>> rays, std::span<bool> result, ThreadPool* pool,
                        const BatchOptions& options = {}, std::uint32_t mask = all_masks) const {
        check_batch(rays.size(), result.size(), 0, "occluded_batch");
        if (committed_ && !tlas_.empty() &&
            detail::batch_in_ray_order<T>(rays, result, std::span<TraversalCounters>{}, tlas_.nodes[0].bounds(), tree_bytes_,
                                          pool, options, [&](auto r, auto o_, auto, const BatchOptions& o) {
                                              occluded_batch(r, o_, pool, o, mask);
                                          }))
            return;
        parallel_for(pool, 0, rays.size(), options.chunk_for(rays.size()), [&](std::size_t b, std::size_t e) {
            for (std::size_t i = b; i < e; ++i) result[i] = occluded(rays[i], mask);
        }, options.threads);
    }
    void closest_point_batch(std::span<const Vec3<T>> points, std::span<SceneClosestPoint<T>> out, ThreadPool* pool,
                             const BatchOptions& options = {}, T max_distance = std::numeric_limits<T>::infinity(),
                             std::uint32_t mask = all_masks) const {
        check_batch(points.size(), out.size(), 0, "closest_point_batch");
        check_committed();
        parallel_for(pool, 0, points.size(), options.chunk_for(points.size()), [&](std::size_t b, std::size_t e) {
            for (std::size_t i = b; i < e; ++i) out[i] = closest_point(points[i], max_distance, mask);
        }, options.threads);
    }

private:
    // Validates and stores a placement. A transform must be finite and invertible.
    static void place(Instance& inst, const Transform<T>& to_world, std::size_t id) {
        bool finite = is_finite(to_world.translation);
        for (const Vec3<T>& r : to_world.rows) finite = finite && is_finite(r);
        if (!finite) throw InputError("transform", id, "instance " + std::to_string(id) + ": transform is not finite");
        Transform<T> inverse;
        try {
            inverse = to_world.inverse();
        } catch (const std::invalid_argument&) {
            throw InputError("transform", id, "instance " + std::to_string(id) + ": transform is singular");
        }
        inst.to_world = to_world;
        inst.to_object = inverse;
        inst.scale = similarity_scale(to_world);
    }

    // s when the rows of M are orthogonal with one common length s (to a relative 1e-5: transforms typed
    // in or composed in float are not exactly orthogonal), else 0.
    static T similarity_scale(const Transform<T>& m) {
        const T n0 = length(m.rows[0]), n1 = length(m.rows[1]), n2 = length(m.rows[2]);
        const T s = (n0 + n1 + n2) / T(3), tol = T(1e-5) * s;
        if (!(s > T(0))) return T(0);
        const bool same = std::abs(n0 - s) <= tol && std::abs(n1 - s) <= tol && std::abs(n2 - s) <= tol;
        const T s2 = s * s, tol2 = T(1e-5) * s2;
        const bool orthogonal = std::abs(dot(m.rows[0], m.rows[1])) <= tol2 &&
                                std::abs(dot(m.rows[0], m.rows[2])) <= tol2 && std::abs(dot(m.rows[1], m.rows[2])) <= tol2;
        return same && orthogonal ? s : T(0);
    }

    // The world box of an instance: the union of its mesh's boxes at depth 3 (up to 8), each carried into the
    // world, which is much tighter than the transformed root box when the instance is rotated.
    static Aabb<T> world_box(const Instance& inst) {
        const BinaryBvh<T>& bvh = inst.mesh->bvh;
        Aabb<T> out = Aabb<T>::empty();
        std::uint32_t level[8] = {0}, next[8];
        std::size_t count = 1;
        for (int depth = 0; depth < 3; ++depth) {
            std::size_t n = 0;
            for (std::size_t i = 0; i < count; ++i) {
                const BinaryNode<T>& node = bvh.nodes[level[i]];
                if (node.is_leaf()) {
                    out.extend(inst.to_world.apply_box(node.bounds()));
                } else {
                    next[n++] = node.index;
                    next[n++] = node.index + 1;
                }
            }
            std::copy(next, next + n, level);
            count = n;
        }
        for (std::size_t i = 0; i < count; ++i) out.extend(inst.to_world.apply_box(bvh.nodes[level[i]].bounds()));
        return out;
    }

    // Walks the TLAS along the ray, nearest boxes first, calling leaf(ids, begin, end) for the instances
    // ids[begin, end) of each leaf entered (leaf may lower ray.tmax; true stops): over the 8-wide form of a
    // float scene's TLAS (SIMD box tests), else, and whenever counters are asked for (they count binary
    // nodes), over the binary TLAS.
    template <class Leaf>
    void walk_tlas(Ray<T>& ray, TraversalCounters* counters, Leaf&& leaf) const {
        if constexpr (std::is_same_v<T, float>) {
            if (!counters && !wide_tlas_.nodes.empty()) {
                const std::uint32_t* ids = wide_tlas_.prim_ids.data();
                traverse_wide(wide_tlas_.nodes.data(), ray,
                              [&](std::uint32_t first, std::uint32_t count) { return leaf(ids, first, first + count); });
                return;
            }
        }
        const std::uint32_t* ids = tlas_.prim_ids.data();
        traverse(tlas_, ray, [&](std::uint32_t begin, std::uint32_t end) { return leaf(ids, begin, end); }, counters);
    }

    // Whether the ray's interval meets instance id's world box, as the TLAS traversal tests its nodes (tmax
    // widened by 2 gamma(3), see traverse/ray_single.hpp): a TLAS leaf holds several instances, and carrying
    // the ray into each one's frame and setting up its BLAS traversal costs far more than this test.
    bool enters(const RayBoxPrecomputed<T>& rb, const Ray<T>& ray, std::uint32_t id) const {
        constexpr T widen = T(2) * gamma_bound<T>(3);
        const T tmax = ray.tmax * (ray.tmax < T(0) ? T(1) - widen : T(1) + widen);
        return intersect_box(rb, world_boxes_[id], ray.tmin, tmax) != std::numeric_limits<T>::infinity();
    }

    static Ray<T> object_ray(const Instance& inst, const Ray<T>& ray) {
        Ray<T> r = ray;
        r.org = inst.to_object.apply_point(ray.org);
        r.dir = inst.to_object.apply_direction(ray.dir);
        return r;
    }

    // Region query driver: the TLAS and each BLAS are culled by boxes (a BLAS node by its box carried into the
    // world, which contains every world triangle below it); whole subtrees whose world box passes `inside` are
    // taken without tests; the rest pass `exact` on world-space triangles.
    template <class Exact, class Inside>
    void collect(const Aabb<T>& region, std::uint32_t mask, Exact&& exact, Inside&& inside,
                 std::vector<std::uint32_t>& instance_out, std::vector<std::uint32_t>& prim_out) const {
        check_committed();
        using detail::NoState;
        std::vector<std::uint32_t> hit_instances;
        traverse_region(tlas_, NoState{}, [&](const BinaryNode<T>& node, NoState&) {
            return detail::boxes_overlap(node.bounds(), region) ? Containment::crossing : Containment::outside;
        }, [&](std::uint32_t begin, std::uint32_t end, const NoState&, bool) {
            for (std::uint32_t s = begin; s < end; ++s) hit_instances.push_back(tlas_.prim_ids[s]);
        });
        std::sort(hit_instances.begin(), hit_instances.end());
        std::vector<std::uint32_t> prims;
        for (const std::uint32_t id : hit_instances) {
            const Instance& inst = instances_[id];
            if (!(inst.mask & mask)) continue;
            const Mesh& mesh = *inst.mesh;
            prims.clear();
            traverse_region(mesh.bvh, NoState{}, [&](const BinaryNode<T>& node, NoState&) {
                const Aabb<T> w = inst.to_world.apply_box(node.bounds());
                return !detail::boxes_overlap(w, region) ? Containment::outside
                       : inside(w)               ? Containment::inside
                                                 : Containment::crossing;
            }, [&](std::uint32_t begin, std::uint32_t end, const NoState&, bool whole) {
                for (std::uint32_t i = begin; i < end; ++i) {
                    const Triangle<T>& t = mesh.triangles[i];
                    const Triangle<T> world{inst.to_world.apply_point(t.p0), inst.to_world.apply_point(t.p1),
                                            inst.to_world.apply_point(t.p2)};
                    if (whole || exact(world)) prims.push_back(mesh.bvh.prim_ids[i]);
                }
            });
            std::sort(prims.begin(), prims.end());
            for (const std::uint32_t p : prims) {
                instance_out.push_back(id);
                prim_out.push_back(p);
            }
        }
    }

    Instance& live(std::uint32_t id, const char* what) {
        if (id >= instances_.size() || !instances_[id].alive)
            throw std::invalid_argument(std::string("Scene::") + what + ": no live instance " + std::to_string(id));
        return instances_[id];
    }
    void check_committed() const {
        if (!committed_ || dirty_)
            throw std::logic_error("Scene: call commit() after adding, moving or removing instances, before querying");
    }
    static void check_batch(std::size_t n, std::size_t out, std::size_t counters, const char* what) {
        if (out != n || (counters != 0 && counters != n))
            throw std::invalid_argument(std::string("Scene::") + what + ": output spans must match the query count");
    }

    std::vector<Instance> instances_;
    BinaryBvh<T> tlas_;
    std::vector<Aabb<T>> world_boxes_;  // per instance id, as of the last commit (empty boxes for the dead)
    WideBvh<8> wide_tlas_;              // float scenes: tlas_ collapsed to 8-wide nodes (empty for double)
    std::size_t tree_bytes_ = 0;        // the TLAS and each distinct mesh's traversal bytes (ray_order.hpp)
    bool dirty_ = false, committed_ = false;
};

}  // namespace boxwood
