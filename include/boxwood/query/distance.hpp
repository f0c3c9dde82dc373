#pragma once
// The minimum distance between two meshes, with the closest points and the triangles they lie on.
//
// Branch and bound over node pairs (E. Larsen, S. Gottschalk, M. Lin, D. Manocha, "Fast Proximity Queries
// with Swept Sphere Volumes", 1999, as in PQP): a priority queue of node pairs keyed by the distance
// between their boxes, a lower bound of any triangle pair below them; the nearest pair is opened first
// (the larger box, as in collide), leaf pairs are settled with the exact triangle_distance, and a pair
// whose bound exceeds the best distance so far is dropped with everything after it in the queue.
// Mesh b is placed in a's frame by `b_to_a`; its boxes are the boxes around its transformed node boxes
// (conservative, so the bound stays a bound).
//
// Parallelism: the top of the traversal is expanded into about `task_pairs_per_thread` pairs per thread,
// run nearest first as independent branch-and-bound searches that share the best distance found so far.
// The distance is the same whatever the threads; among pairs at exactly the same distance the smallest
// (prim_a, prim_b) is reported, except when the meshes intersect (distance 0), where the search stops at
// the first intersecting pair found.
#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <mutex>
#include <queue>
#include <utility>
#include <vector>

#include "boxwood/query/collide.hpp"

namespace boxwood {

// point_a lies on a's triangle prim_a, point_b on b's triangle prim_b, both in a's frame;
// distance = |point_a - point_b|. Empty meshes: distance = +inf and invalid ids.
template <class T>
struct MeshDistance {
    T distance = std::numeric_limits<T>::infinity();
    Vec3<T> point_a, point_b;
    std::uint32_t prim_a = invalid_id, prim_b = invalid_id;
};

struct MeshDistanceConfig {
    // Node pairs the top of the search is split into for the pool, per pool thread (default 16; unit:
    // pairs). Ignored without a pool.
    std::size_t task_pairs_per_thread = 16;
};

namespace detail {

template <class T>
[[nodiscard]] inline T box_box_distance_squared(const Aabb<T>& a, const Aabb<T>& b) {
    const Vec3<T> d = max(max(a.lo - b.hi, b.lo - a.hi), Vec3<T>(T(0)));
    return dot(d, d);
}

template <class T>
class DistanceSearch {
public:
    DistanceSearch(const MeshBvh<T>& a, const MeshBvh<T>& b, const Transform<T>& b_to_a)
        : a_(a), b_(b), placed_(b, b_to_a) {}

    [[nodiscard]] MeshDistance<T> run(const MeshDistanceConfig& config, ThreadPool* pool) {
        if (a_.bvh.empty() || b_.bvh.empty()) return {};
        std::vector<Entry> frontier{entry(0, 0)};
        const std::size_t target = pool ? pool->size() * config.task_pairs_per_thread : 0;
        while (frontier.size() < target) {
            std::vector<Entry> next;
            bool opened = false;
            for (const Entry& e : frontier) {
                if (is_leaf_pair(e)) next.push_back(e);
                else opened = true, expand(e, [&](const Entry& c) { next.push_back(c); });
            }
            frontier = std::move(next);
            if (!opened) break;
        }
        std::sort(frontier.begin(), frontier.end(), [](const Entry& x, const Entry& y) { return x.bound < y.bound; });
        parallel_for(pool, 0, frontier.size(), 1, [&](std::size_t s, std::size_t e) {
            for (std::size_t i = s; i < e; ++i) search(frontier[i]);
        });
        MeshDistance<T> out = best_;
        out.distance = std::sqrt(best_d2_.load());
        return out;
    }

private:
    struct Entry {
        T bound;  // squared distance between the boxes: no triangle pair below is nearer
        std::uint32_t i, j;
    };
    struct Farther {
        bool operator()(const Entry& x, const Entry& y) const { return x.bound > y.bound; }
    };

    [[nodiscard]] Entry entry(std::uint32_t i, std::uint32_t j) const {
        // Shrunk by a few ulps so that rounding never lifts a bound above the distance it bounds.
        constexpr T shrink = T(1) - T(8) * std::numeric_limits<T>::epsilon();
        return {box_box_distance_squared(a_.bvh.nodes[i].bounds(), placed_.box(j)) * shrink, i, j};
    }
    [[nodiscard]] bool is_leaf_pair(const Entry& e) const {
        return a_.bvh.nodes[e.i].is_leaf() && b_.bvh.nodes[e.j].is_leaf();
    }
    // Ties with the best are kept (for the deterministic choice among equal distances) unless it is 0.
    [[nodiscard]] bool prune(T bound) const {
        const T best = best_d2_.load(std::memory_order_relaxed);
        return bound > best || (best == T(0) && bound >= best);
    }

    template <class Push>
    void expand(const Entry& e, Push&& push) const {
        const BinaryNode<T>& na = a_.bvh.nodes[e.i];
        const BinaryNode<T>& nb = b_.bvh.nodes[e.j];
        const bool open_a = placed_.open_first(na, nb);
        for (std::uint32_t k = 0; k < 2; ++k) {
            const Entry c = open_a ? entry(na.index + k, e.j) : entry(e.i, nb.index + k);
            if (!prune(c.bound)) push(c);
        }
    }

    void leaf_pair(const Entry& e, std::vector<Triangle<T>>& scratch) {
        const BinaryNode<T>& na = a_.bvh.nodes[e.i];
        const BinaryNode<T>& nb = b_.bvh.nodes[e.j];
        const std::span<const Triangle<T>> tbs = placed_.leaf_triangles(nb, scratch);
        for (std::uint32_t i = na.index; i < na.index + na.prim_count; ++i) {
            const Triangle<T>& ta = a_.triangles[i];
            const Aabb<T> box_a = ta.bounds();
            for (std::uint32_t j = nb.index; j < nb.index + nb.prim_count; ++j) {
                const Triangle<T>& tb = tbs[j - nb.index];
                if (prune(box_box_distance_squared(box_a, tb.bounds()) * (T(1) - T(8) * std::numeric_limits<T>::epsilon())))
                    continue;
                const TriangleDistance<T> d = triangle_distance(ta, tb);
                offer(d, a_.bvh.prim_ids[i], b_.bvh.prim_ids[j]);
            }
        }
    }

    // Keeps the nearer of the best and (d, ida, idb); equal distances go to the smaller id pair.
    void offer(const TriangleDistance<T>& d, std::uint32_t ida, std::uint32_t idb) {
        if (d.distance_squared > best_d2_.load(std::memory_order_relaxed)) return;
        std::lock_guard lock(mutex_);
        const T best = best_d2_.load(std::memory_order_relaxed);
        if (d.distance_squared < best || (d.distance_squared == best && std::pair{ida, idb} < std::pair{best_.prim_a, best_.prim_b})) {
            best_.point_a = d.point_a;
            best_.point_b = d.point_b;
            best_.prim_a = ida;
            best_.prim_b = idb;
            best_d2_.store(d.distance_squared, std::memory_order_relaxed);
        }
    }

    void search(const Entry& start) {
        if (prune(start.bound)) return;
        std::priority_queue<Entry, std::vector<Entry>, Farther> queue;
        queue.push(start);
        std::vector<Triangle<T>> scratch;
        while (!queue.empty()) {
            const Entry e = queue.top();
            queue.pop();
            if (prune(e.bound)) return;  // the queue is ordered: nothing after it is nearer
            if (is_leaf_pair(e)) leaf_pair(e, scratch);
            else expand(e, [&](const Entry& c) { queue.push(c); });
        }
    }

    const MeshBvh<T>& a_;
    const MeshBvh<T>& b_;
    PlacedMesh<T> placed_;
    std::atomic<T> best_d2_{std::numeric_limits<T>::infinity()};
    MeshDistance<T> best_;  // guarded by mutex_
    std::mutex mutex_;
};

}  // namespace detail

// Minimum distance between mesh a and mesh b placed in a's frame by `b_to_a` (any invertible affine map;
// throws std::invalid_argument for a singular or non-finite one). 0 with a common point when they
// intersect. Closest points are reported in a's frame.
template <class T>
[[nodiscard]] MeshDistance<T> mesh_distance(const MeshBvh<T>& a, const MeshBvh<T>& b,
                                            const Transform<T>& b_to_a = Transform<T>::identity(),
                                            const MeshDistanceConfig& config = {}, ThreadPool* pool = nullptr) {
    detail::check_placement(b_to_a, "mesh_distance");
    return detail::DistanceSearch<T>(a, b, b_to_a).run(config, pool);
}

}  // namespace boxwood
