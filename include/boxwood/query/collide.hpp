#pragma once
// Which triangles of two meshes intersect (collide), and which triangles of one mesh intersect each other
// (self_collide): simultaneous traversal of two BVHs with a box-box cull and the exact triangle-triangle
// test (primitive/triangle_triangle.hpp) as the narrow phase.
//
// Traversal: pairs of nodes on an explicit stack; of a pair that survives the cull, the node with the larger
// box is opened (a leaf is never opened), the classic rule of S. Gottschalk, M. Lin, D. Manocha, "OBBTree: A
// Hierarchical Structure for Rapid Interference Detection", SIGGRAPH 1996 (and RAPID). Mesh b is placed in
// a's frame by `b_to_a`; its node boxes become oriented boxes (parallelepipeds for an affine map) there:
//  - BoxCull::aabb: the axis-aligned box around the transformed box (Arvo);
//  - BoxCull::oriented: that test first, then the separating axis test of the box against the
//    parallelepiped on the remaining 12 axes (its three face normals and the nine edge cross products).
// Both are conservative: separation is declared only with a relative margin of 32 ulps.
//
// Parallelism: the top of the traversal is expanded breadth-first into about task_pairs_per_thread x pool
// size surviving node pairs, run as independent depth-first tasks on the pool; the result is sorted (and a
// pair seen twice through a tree with spatial splits kept once), so it does not depend on the thread count.
#include <algorithm>
#include <array>
#include <atomic>
#include <cmath>
#include <compare>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <span>
#include <stdexcept>
#include <string>
#include <type_traits>
#include <utility>
#include <vector>

#include "boxwood/math/transform.hpp"
#include "boxwood/mesh_bvh.hpp"
#include "boxwood/overlap.hpp"  // detail::boxes_overlap
#include "boxwood/parallel/thread_pool.hpp"
#include "boxwood/primitive/triangle_triangle.hpp"
#include "boxwood/query/collide_config.hpp"
#include "boxwood/query/collide_wide.hpp"

namespace boxwood {

namespace detail {

// Mesh b as seen from mesh a's frame. Boxes and triangles are transformed when a traversal reaches them,
// not up front: transforming all of a 69k-triangle mesh cost as much as a whole query of two bunnies that
// do not touch (measured), while a traversal reaches only a fraction of it.
template <class T>
class PlacedMesh {
public:
    PlacedMesh(const MeshBvh<T>& b, const Transform<T>& b_to_a)
        : b_(b), m_(b_to_a), identity_(b_to_a.is_identity()),
          area_scale_(std::pow(std::abs(b_to_a.determinant()), T(2) / T(3))) {}

    [[nodiscard]] bool identity() const { return identity_; }
    [[nodiscard]] const Transform<T>& transform() const { return m_; }
    // The box around node j's transformed box (conservative, see Transform::apply_box).
    [[nodiscard]] Aabb<T> box(std::uint32_t node) const {
        return identity_ ? b_.bvh.nodes[node].bounds() : m_.apply_box(b_.bvh.nodes[node].bounds());
    }
    // A leaf's triangles in a's frame (leaf order), written to `scratch` unless no transform is needed.
    [[nodiscard]] std::span<const Triangle<T>> leaf_triangles(const BinaryNode<T>& leaf,
                                                              std::vector<Triangle<T>>& scratch) const {
        const std::span<const Triangle<T>> own(b_.triangles.data() + leaf.index, leaf.prim_count);
        if (identity_) return own;
        scratch.resize(own.size());
        for (std::size_t k = 0; k < own.size(); ++k)
            scratch[k] = {m_.apply_point(own[k].p0), m_.apply_point(own[k].p1), m_.apply_point(own[k].p2)};
        return scratch;
    }
    // Of a node pair (a's na, b's nb, not both leaves), whether to open na: the larger box, b's area scaled
    // by the transform (exact for similarities).
    [[nodiscard]] bool open_first(const BinaryNode<T>& na, const BinaryNode<T>& nb) const {
        return nb.is_leaf() || (!na.is_leaf() && na.bounds().half_area() >= nb.bounds().half_area() * area_scale_);
    }

private:
    const MeshBvh<T>& b_;
    Transform<T> m_;
    bool identity_;
    T area_scale_;
};

// The order in which to open node pairs whose boxes overlap, when what is sought is the first intersecting
// triangle pair (lower first): -overlap / size^1.25, overlap the half area of the boxes' common box and size
// the sum of their half areas (b's in a's frame). A pair whose boxes overlap over much of their extent, and
// smaller pairs among those, hold an intersecting triangle pair more often, so opening them first dives to
// a contact (mesh_distance's search where the meshes touch, and collide's first_contact). Points (size 0)
// first; NaN (infinite areas) orders as 0.
// The half area of the box two boxes have in common (0 where they do not overlap).
template <class T>
[[nodiscard]] T overlap_half_area(const Aabb<T>& a, const Aabb<T>& b) {
    const Vec3<T> e = max(min(a.hi, b.hi) - max(a.lo, b.lo), Vec3<T>(T(0)));
    return e.x * e.y + e.y * e.z + e.z * e.x;
}
template <class T>
[[nodiscard]] T contact_order(const Aabb<T>& a, const Aabb<T>& b, T size) {
    if (!(size > T(0))) return -std::numeric_limits<T>::infinity();
    const T order = -overlap_half_area(a, b) / (size * std::sqrt(std::sqrt(size)));
    return order == order ? order : T(0);
}

// The boundary check of a placement: finite and invertible.
template <class T>
void check_placement(const Transform<T>& b_to_a, const char* who) {
    const T det = b_to_a.determinant();
    if (!(std::isfinite(det) && det != T(0)) || !is_finite(b_to_a.translation))
        throw std::invalid_argument(std::string(who) + ": b_to_a must be finite and invertible");
}

template <class T>
class CollideTraversal {
public:
    using Pair = std::pair<std::uint32_t, std::uint32_t>;

    // `self`: a and b are the same mesh, identity transform, and each unordered pair is reported once.
    CollideTraversal(const MeshBvh<T>& a, const MeshBvh<T>& b, const Transform<T>& b_to_a, const CollideConfig& config,
                     bool self, std::span<const std::array<std::int64_t, 3>> faces)
        : a_(a), b_(b), m_(b_to_a), placed_(b, b_to_a), config_(config), self_(self), faces_(faces) {}

    // Whether the traversal has anything to open: both trees hold triangles and the roots may touch.
    [[nodiscard]] bool may_start() const { return !a_.bvh.empty() && !b_.bvh.empty() && may_touch(0, 0); }

    [[nodiscard]] std::vector<ContactPair> run(ThreadPool* pool) {
        std::vector<ContactPair> out;
        if (!may_start()) return out;
        std::vector<Pair> frontier{{0, 0}};
        const std::size_t target = pool ? pool->size() * config_.task_pairs_per_thread : 0;
        // Breadth-first expansion of the top; leaf-leaf pairs stay in the frontier as tasks.
        while (frontier.size() < target) {
            std::vector<Pair> next;
            bool opened = false;
            for (const Pair& p : frontier) {
                if (is_leaf_pair(p)) next.push_back(p);
                else opened = true, expand(p, [&](const Pair& c) { next.push_back(c); });
            }
            frontier = std::move(next);
            if (!opened) break;
        }
        std::vector<std::vector<ContactPair>> found(frontier.size());
        parallel_for(pool, 0, frontier.size(), 1, [&](std::size_t s, std::size_t e) {
            for (std::size_t i = s; i < e; ++i) depth_first(frontier[i], found[i]);
        });
        for (const auto& f : found) out.insert(out.end(), f.begin(), f.end());
        if (config_.stop == CollideStop::first_contact) {
            if (out.size() > 1) out.resize(1);
        } else {
            // A tree with spatial splits lists a triangle once per reference: report each pair once.
            std::sort(out.begin(), out.end());
            out.erase(std::unique(out.begin(), out.end()), out.end());
        }
        return out;
    }

private:
    [[nodiscard]] bool is_leaf_pair(const Pair& p) const {
        return a_.bvh.nodes[p.first].is_leaf() && b_.bvh.nodes[p.second].is_leaf();
    }

    // Box-box cull of a's node i against b's node j (in a's frame).
    [[nodiscard]] bool may_touch(std::uint32_t i, std::uint32_t j) const {
        return may_touch(i, j, a_.bvh.nodes[i].bounds(), placed_.box(j));
    }
    // The same with a's box of i and b's placed box of j given.
    [[nodiscard]] bool may_touch(std::uint32_t i, std::uint32_t j, const Aabb<T>& ab, const Aabb<T>& placed_b) const {
        if (self_ && i == j) return true;
        if (!boxes_overlap(ab, placed_b)) return false;
        if (placed_.identity() || config_.cull == BoxCull::aabb) return true;
        // Separating axes between the box (centre ca, half extents ha) and the parallelepiped
        // cb + sum_k s_k u_k, |s_k| <= 1; the box's own axes were settled by the test above.
        const Aabb<T> bb = b_.bvh.nodes[j].bounds();
        const Vec3<T> ca = ab.center(), ha = ab.extent() * T(0.5);
        const Vec3<T> cb = m_.apply_point(bb.center()), hb = bb.extent() * T(0.5);
        const Vec3<T> u[3] = {m_.column(0) * hb.x, m_.column(1) * hb.y, m_.column(2) * hb.z};
        const Vec3<T> d = cb - ca;
        constexpr T margin = T(32) * std::numeric_limits<T>::epsilon();
        auto separates = [&](const Vec3<T>& l) {
            const T ra = ha.x * std::abs(l.x) + ha.y * std::abs(l.y) + ha.z * std::abs(l.z);
            const T rb = std::abs(dot(l, u[0])) + std::abs(dot(l, u[1])) + std::abs(dot(l, u[2]));
            const T dist = std::abs(dot(l, d));
            return dist - (ra + rb) > margin * (dist + ra + rb + std::abs(dot(l, ca)));
        };
        for (int k = 0; k < 3; ++k)
            if (separates(cross(u[(k + 1) % 3], u[(k + 2) % 3]))) return false;
        for (int k = 0; k < 3; ++k) {
            // e_x x u = (0, -u.z, u.y), e_y x u = (u.z, 0, -u.x), e_z x u = (-u.y, u.x, 0)
            const Vec3<T>& v = u[k];
            if (separates({T(0), -v.z, v.y}) || separates({v.z, T(0), -v.x}) || separates({-v.y, v.x, T(0)}))
                return false;
        }
        return true;
    }

    // Pushes the surviving child pairs of a pair that is not two leaves.
    template <class Push>
    void expand(const Pair& p, Push&& push) const {
        const auto [i, j] = p;
        const BinaryNode<T>& na = a_.bvh.nodes[i];
        const BinaryNode<T>& nb = b_.bvh.nodes[j];
        if (self_ && i == j) {
            // Each unordered pair of the subtree once: both children with themselves, and with each other.
            for (const Pair& c : {Pair{na.index, na.index}, Pair{na.index + 1, na.index + 1}, Pair{na.index, na.index + 1}})
                if (may_touch(c.first, c.second)) push(c);
            return;
        }
        const bool open_a = placed_.open_first(na, nb);
        // The side not opened is boxed once for both children (b's: a transform of its box).
        const Aabb<T> kept = open_a ? placed_.box(j) : na.bounds();
        Pair kids[2];
        Aabb<T> box_a[2], box_b[2];
        int n = 0;
        for (std::uint32_t k = 0; k < 2; ++k) {
            const Pair c = open_a ? Pair{na.index + k, j} : Pair{i, nb.index + k};
            box_a[n] = open_a ? a_.bvh.nodes[c.first].bounds() : kept;
            box_b[n] = open_a ? kept : placed_.box(c.second);
            if (may_touch(c.first, c.second, box_a[n], box_b[n])) kids[n++] = c;
        }
        // first_contact: the child pair more likely to hold a contact pushed last, so opened first: the larger
        // overlap of its boxes (overlap_half_area) against their size (half areas summed), compared without a
        // division. On 81 touching placements of seven shared meshes against a rotated copy (as in
        // mesh_distance's contact_order, whose exponent 1.25 is slower here), 1 thread: 6.5 -> 3.5 us geometric
        // mean, most 3.0 -> 0.15 ms; where the boxes overlap and nothing touches, 2.1 -> 2.5 us.
        if (n == 2 && config_.stop == CollideStop::first_contact) {
            const T size0 = box_a[0].half_area() + box_b[0].half_area(), size1 = box_a[1].half_area() + box_b[1].half_area();
            if (overlap_half_area(box_a[0], box_b[0]) * size1 > overlap_half_area(box_a[1], box_b[1]) * size0)
                std::swap(kids[0], kids[1]);
        }
        for (int k = 0; k < n; ++k) push(kids[k]);
    }

    // Whether two slots' triangles share a vertex. (Two references to one triangle, which a tree with spatial
    // splits has, are excluded before this.)
    [[nodiscard]] bool adjacent(std::uint32_t slot_a, std::uint32_t slot_b) const {
        if (!faces_.empty()) {
            const auto& fa = faces_[a_.bvh.prim_ids[slot_a]];
            const auto& fb = faces_[b_.bvh.prim_ids[slot_b]];
            for (std::int64_t x : fa)
                if (x == fb[0] || x == fb[1] || x == fb[2]) return true;
            return false;
        }
        const Triangle<T>&ta = a_.triangles[slot_a], &tb = b_.triangles[slot_b];
        for (const Vec3<T>& x : {ta.p0, ta.p1, ta.p2})
            if (x == tb.p0 || x == tb.p1 || x == tb.p2) return true;
        return false;
    }

    // Returns true to stop (first contact found).
    bool leaf_pair(const Pair& p, std::vector<ContactPair>& out, std::vector<Triangle<T>>& scratch) const {
        const BinaryNode<T>& na = a_.bvh.nodes[p.first];
        const BinaryNode<T>& nb = b_.bvh.nodes[p.second];
        const bool same_leaf = self_ && p.first == p.second;
        const std::span<const Triangle<T>> tbs = placed_.leaf_triangles(nb, scratch);
        for (std::uint32_t i = na.index; i < na.index + na.prim_count; ++i) {
            const Triangle<T>& ta = a_.triangles[i];
            const Aabb<T> box_a = ta.bounds();
            for (std::uint32_t j = same_leaf ? i + 1 : nb.index; j < nb.index + nb.prim_count; ++j) {
                const Triangle<T>& tb = tbs[j - nb.index];
                if (!boxes_overlap(box_a, tb.bounds())) continue;
                if (self_ && (a_.bvh.prim_ids[i] == b_.bvh.prim_ids[j] || adjacent(i, j))) continue;
                // A self pair is tested with the smaller id's triangle first, whichever node it came from (the
                // brute force's order: near touching, rounding may decide differently with the two swapped).
                const bool swapped = self_ && b_.bvh.prim_ids[j] < a_.bvh.prim_ids[i];
                if (separated(ta, tb) || !(swapped ? triangles_intersect(tb, ta) : triangles_intersect(ta, tb))) continue;
                std::uint32_t ida = a_.bvh.prim_ids[i], idb = b_.bvh.prim_ids[j];
                if (self_ && idb < ida) std::swap(ida, idb);
                out.push_back({ida, idb});
                if (config_.stop == CollideStop::first_contact) {
                    stop_.store(true, std::memory_order_relaxed);
                    return true;
                }
            }
        }
        return false;
    }

    void depth_first(const Pair& start, std::vector<ContactPair>& out) const {
        std::vector<Pair> stack{start};
        std::vector<Triangle<T>> scratch;
        const bool first_only = config_.stop == CollideStop::first_contact;
        while (!stack.empty()) {
            if (first_only && stop_.load(std::memory_order_relaxed)) return;
            const Pair p = stack.back();
            stack.pop_back();
            if (is_leaf_pair(p)) {
                if (leaf_pair(p, out, scratch)) return;
            } else {
                expand(p, [&](const Pair& c) { stack.push_back(c); });
            }
        }
    }

    const MeshBvh<T>& a_;
    const MeshBvh<T>& b_;
    Transform<T> m_;
    PlacedMesh<T> placed_;
    CollideConfig config_;
    bool self_;
    std::span<const std::array<std::int64_t, 3>> faces_;
    mutable std::atomic<bool> stop_{false};
};

}  // namespace detail

// All pairs (triangle of a, triangle of b) that intersect once b is placed in a's frame by `b_to_a`
// (any invertible affine map; throws std::invalid_argument for a singular or non-finite one), sorted;
// or, with CollideStop::first_contact, at most one such pair. Touching counts as intersecting.
template <class T>
[[nodiscard]] std::vector<ContactPair> collide(const MeshBvh<T>& a, const MeshBvh<T>& b,
                                               const Transform<T>& b_to_a = Transform<T>::identity(),
                                               const CollideConfig& config = {}, ThreadPool* pool = nullptr) {
    detail::check_placement(b_to_a, "collide");
    if constexpr (std::is_same_v<T, float>)
        if (config.wide && config.cull == BoxCull::aabb && !a.wide.empty() && !b.wide.empty())
            return detail::collide_wide(a.wide, b.wide, a.bvh.nodes[0].bounds(), b.bvh.nodes[0].bounds(), b_to_a, config, pool);
    return detail::CollideTraversal<T>(a, b, b_to_a, config, false, {}).run(pool);
}

// Whether collide(a, b, b_to_a, config) can find any pair: both meshes hold triangles and their roots' boxes
// overlap once b is placed (the test its traversal starts with; false means the answer is empty). For callers
// whose own set-up around a call (a thread pool, buffers) costs more than meshes apart do. The transform is
// checked as collide checks it.
template <class T>
[[nodiscard]] bool may_collide(const MeshBvh<T>& a, const MeshBvh<T>& b,
                               const Transform<T>& b_to_a = Transform<T>::identity(), const CollideConfig& config = {}) {
    detail::check_placement(b_to_a, "collide");
    return detail::CollideTraversal<T>(a, b, b_to_a, config, false, {}).may_start();
}

// Pairs of distinct triangles of one mesh that intersect, each once as (a, b) with a < b, sorted, skipping
// adjacent triangles. Adjacent: sharing a vertex index in `faces` when it is given (the index buffer the
// mesh was made from, faces[i] the caller's triangle i, faces.size() == triangle count), else sharing an
// exactly equal vertex position. (Degenerate triangles are stored as (a, a, b) by make_triangles, so
// without `faces` their dropped middle vertex does not count.) Adjacent triangles that also cross
// elsewhere (a fold through a shared vertex) are skipped too.
template <class T>
[[nodiscard]] std::vector<ContactPair> self_collide(const MeshBvh<T>& mesh,
                                                    std::span<const std::array<std::int64_t, 3>> faces = {},
                                                    const CollideConfig& config = {}, ThreadPool* pool = nullptr) {
    if (!faces.empty() && faces.size() != mesh.triangles.size())
        throw std::invalid_argument("self_collide: faces must be empty or hold one entry per triangle");
    if constexpr (std::is_same_v<T, float>)
        if (config.wide && config.cull == BoxCull::aabb && !mesh.wide.empty()) {
            const Aabb<float> root = mesh.bvh.nodes[0].bounds();
            return detail::collide_wide(mesh.wide, mesh.wide, root, root, Transform<float>::identity(), config, pool, true, faces);
        }
    return detail::CollideTraversal<T>(mesh, mesh, Transform<T>::identity(), config, true, faces).run(pool);
}

}  // namespace boxwood
