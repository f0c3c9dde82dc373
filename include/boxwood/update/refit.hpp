#pragma once
// Refit: new primitive boxes, same topology. Every node box is recomputed bottom-up as the exact union
// of what it holds, so a refitted tree is as tight as a fresh build's boxes (only its topology is old).
//
// The bottom-up order is detail::bottom_up's (build/relayout.hpp): the subtrees hanging at a fixed depth
// are post-order chunks for the pool, then the few nodes above them run on the caller. A node reads only
// its children's boxes, which are final before it is visited, and writes only its own, so the result does
// not depend on the number of threads. min/max are exact, so refitting an unchanged tree whose boxes are
// already such unions (the builders' are) rewrites the same bytes; the one exception is the sign of a zero
// coordinate where +0 and -0 meet in one box, which depends on the order the union is taken in.
//
// Wide nodes (node/wide.hpp) refit the same way: children(node) lists up to eight children and visit(node)
// writes, for each child, the union of that child's children or primitives into the parent's child slot.
#include <algorithm>
#include <atomic>
#include <cstddef>
#include <cstdint>
#include <span>
#include <stdexcept>
#include <string>
#include <type_traits>
#include <utility>
#include <vector>

#include "boxwood/bvh.hpp"
#include "boxwood/build/relayout.hpp"
#include "boxwood/input.hpp"
#include "boxwood/mesh_bvh.hpp"
#include "boxwood/parallel/thread_pool.hpp"
#include "boxwood/primitive/triangle.hpp"
#include "boxwood/simd/cpu.hpp"

namespace boxwood {

namespace detail {
// Node i's box from its primitives (leaf) or its children's boxes.
template <class T, class LeafBox>
[[gnu::always_inline]] inline void refit_node(BinaryNode<T>* nodes, std::uint32_t i, LeafBox& leaf_box) {
    BinaryNode<T>& n = nodes[i];
    if (n.is_leaf())
        n.set_bounds(leaf_box(n.index, n.index + n.prim_count));
    else
        n.set_bounds(merge(nodes[n.index].bounds(), nodes[n.index + 1].bounds()));
}

// refit_boxes for any layout: detail::bottom_up's walk (build/relayout.hpp).
template <class T, class LeafBox>
void refit_boxes_general(BinaryBvh<T>& bvh, LeafBox&& leaf_box, ThreadPool* pool) {
    BinaryNode<T>* nodes = bvh.nodes.data();
    auto children = [nodes](std::uint32_t i, std::uint32_t out[2]) {
        if (nodes[i].is_leaf()) return false;
        out[0] = nodes[i].index;
        out[1] = nodes[i].index + 1;
        return true;
    };
    auto visit = [nodes, &leaf_box](std::uint32_t i) { refit_node(nodes, i, leaf_box); };
    bottom_up(0, children, visit, pool);
}

// Recomputes every box of `bvh`; leaf_box(begin, end) gives the union over the leaf-order slots
// [begin, end).
//
// Fast path: the layout contract (build/layout.hpp: root at 0, children pairs adjacent, numbered depth first)
// puts every child after its parent, so a sweep from the last node to the first is a post-order that walks
// memory in order, with no stack. Under the contract the descendants of a node (not the node itself, which sits
// in its parent's pair) fill one contiguous range, from its children pair up to the pair of the next inner node
// in pre-order outside it; each range below relayout_split_depth is one task for the pool, the few nodes above
// run on the caller in reverse pre-order. A tree that breaks the contract (a child at or before its parent, or
// outside its range) is noticed during the sweep and refitted again by the general bottom_up, so the result
// never depends on the layout.
template <class T, class LeafBox>
void refit_boxes(BinaryBvh<T>& bvh, LeafBox&& leaf_box, ThreadPool* pool) {
    if (bvh.nodes.empty()) return;
    BinaryNode<T>* nodes = bvh.nodes.data();
    const auto count = std::uint32_t(bvh.nodes.size());
    auto visit = [nodes, &leaf_box](std::uint32_t i) { refit_node(nodes, i, leaf_box); };
    // The top in pre-order; a task is a node at the split depth (its descendants' range follows below).
    struct Top {
        std::uint32_t node;
        bool task;
    };
    std::vector<Top> top;
    std::vector<std::pair<std::uint32_t, std::size_t>> stack{{0, 0}};
    const std::size_t split_depth = pool ? relayout_split_depth : 0;
    while (!stack.empty()) {
        const auto [i, depth] = stack.back();
        stack.pop_back();
        const BinaryNode<T>& n = nodes[i];
        const bool task = !n.is_leaf() && depth == split_depth;
        top.push_back({i, task});
        if (!n.is_leaf() && !task) {
            if (n.index >= count - 1) return refit_boxes_general(bvh, leaf_box, pool);
            stack.push_back({n.index + 1, depth + 1});
            stack.push_back({n.index, depth + 1});
        }
    }
    struct Range {
        std::uint32_t node, begin, end;
    };
    std::vector<Range> tasks;
    for (std::size_t k = 0; k < top.size(); ++k) {
        if (!top[k].task) continue;
        std::uint32_t end = count;
        for (std::size_t m = k + 1; m < top.size(); ++m)
            if (!nodes[top[m].node].is_leaf()) {
                end = nodes[top[m].node].index;
                break;
            }
        const Range r{top[k].node, nodes[top[k].node].index, end};
        // The children pair inside the range, ranges disjoint and in order: otherwise not the contract's layout.
        if (r.begin <= r.node || r.begin + 1 >= r.end || r.end > count || (!tasks.empty() && r.begin < tasks.back().end))
            return refit_boxes_general(bvh, leaf_box, pool);
        tasks.push_back(r);
    }
    std::atomic<bool> broken{false};
    parallel_for(pool, 0, tasks.size(), 1, [&](std::size_t b, std::size_t e) {
        for (std::size_t t = b; t < e && !broken.load(std::memory_order_relaxed); ++t) {
            const Range r = tasks[t];
            for (std::uint32_t i = r.end; i-- > r.begin;) {
                const BinaryNode<T>& n = nodes[i];
                if (!n.is_leaf() && (n.index <= i || n.index + 1 >= r.end)) {
                    broken = true;
                    return;
                }
                visit(i);
            }
            visit(r.node);
        }
    });
    if (broken) return refit_boxes_general(bvh, leaf_box, pool);
    for (std::size_t k = top.size(); k-- > 0;)
        if (!top[k].task) visit(top[k].node);
}
}  // namespace detail

// Recomputes every node box of `bvh` from new primitive boxes, indexed by the caller's primitive id
// (prim_boxes[id] for id in bvh.prim_ids). Boxes must be valid (lo <= hi, finite). Throws
// std::invalid_argument when prim_boxes does not hold one box per primitive.
template <class T>
void refit(BinaryBvh<T>& bvh, std::span<const Aabb<T>> prim_boxes, ThreadPool* pool = nullptr) {
    if (prim_boxes.size() != bvh.prim_ids.size())
        throw std::invalid_argument("prim_boxes has " + std::to_string(prim_boxes.size()) + " boxes for " +
                                    std::to_string(bvh.prim_ids.size()) + " primitives");
    const std::uint32_t* ids = bvh.prim_ids.data();
    detail::refit_boxes(bvh, [ids, prim_boxes](std::uint32_t b, std::uint32_t e) {
        Aabb<T> box;
        for (std::uint32_t k = b; k < e; ++k) box.extend(prim_boxes[ids[k]]);
        return box;
    }, pool);
}

namespace detail {
template <class T>
void check_triangle_count(const MeshBvh<T>& mesh, std::size_t count) {
    if (count != mesh.triangles.size())
        throw InputError("triangles", InputError::npos,
                         "refit got " + std::to_string(count) + " triangles for a mesh of " +
                             std::to_string(mesh.triangles.size()));
}
template <class T>
void refit_checked(MeshBvh<T>& mesh, std::span<const Triangle<T>> tris, ThreadPool* pool);
template <class T>
[[nodiscard]] std::vector<std::uint32_t> wide_block_slots(const MeshBvh<T>& mesh);
}  // namespace detail

// Moves a mesh's triangles: `tris` are the new triangles in the caller's order (tris[id] replaces the
// caller's triangle id). Rewrites mesh.triangles (leaf order) and refits every box. Throws InputError
// ("triangles") for a wrong count or the first triangle with a non-finite vertex; nothing is changed then.
template <class T>
void refit(MeshBvh<T>& mesh, std::span<const Triangle<T>> tris, ThreadPool* pool = nullptr) {
    detail::check_triangle_count(mesh, tris.size());
    if (const std::size_t bad = detail::first_bad(tris.size(), [&](std::size_t i) {
            return !is_finite(tris[i].p0) || !is_finite(tris[i].p1) || !is_finite(tris[i].p2);
        }, pool);
        bad != InputError::npos)
        throw InputError("triangles", bad, "triangles[" + std::to_string(bad) + "] has a non-finite vertex");
    detail::refit_checked(mesh, tris, pool);
}

namespace detail {
// Every box of mesh.bvh from mesh.triangles (leaf order, already moved).
template <class T>
void refit_leaf_order_boxes(MeshBvh<T>& mesh, ThreadPool* pool) {
    const Triangle<T>* leaf_tris = mesh.triangles.data();
    refit_boxes(mesh.bvh, [leaf_tris](std::uint32_t b, std::uint32_t e) {
        if constexpr (std::is_same_v<T, float>) {
            TriangleBounds box;
            for (std::uint32_t k = b; k < e; ++k) box.add(leaf_tris[k]);
            return box.box();
        } else {
            Aabb<T> box;
            for (std::uint32_t k = b; k < e; ++k) box.extend(leaf_tris[k].bounds());
            return box;
        }
    }, pool);
}

// refit(mesh, tris) once tris are known to be finite (make_triangles' output is): the count is checked, the
// values are not.
template <class T>
void refit_checked(MeshBvh<T>& mesh, std::span<const Triangle<T>> tris, ThreadPool* pool) {
    check_triangle_count(mesh, tris.size());
    // The triangles into leaf order first, then the boxes from them: two passes, but each streams, and together
    // they take half the time of gathering inside the tree walk (0.9M-triangle dragon).
    const std::uint32_t* ids = mesh.bvh.prim_ids.data();
    Triangle<T>* leaf_tris = mesh.triangles.data();
    constexpr std::size_t ahead = 16;
    parallel_for(pool, 0, tris.size(), 1 << 14, [&](std::size_t b, std::size_t e) {
        for (std::size_t k = b; k < e; ++k) {
            if (k + ahead < e) detail::prefetch(&tris[ids[k + ahead]], sizeof(Triangle<T>));
            leaf_tris[k] = tris[ids[k]];
        }
    });
    refit_leaf_order_boxes(mesh, pool);
    // The wide form ray queries use keeps its topology too. Its blocks are filled from the leaf-order
    // triangles just written, read nearly in order, rather than by id from the caller's, scattered.
    if constexpr (std::is_same_v<T, float>) {
        if (mesh.wide.empty()) return;
        if (mesh.wide_slots.size() != mesh.wide.blocks.size()) mesh.wide_slots = wide_block_slots(mesh);
        refit_wide_with(mesh.wide,
                        LeafOrderLanes{leaf_tris, ids, mesh.bvh.prim_ids.size(), mesh.wide_slots.data(), tris.data()},
                        pool);
    }
}

// MeshBvh::wide_slots: where each block's lane 0 lies in mesh.triangles (any slot of its id).
template <class T>
[[nodiscard]] std::vector<std::uint32_t> wide_block_slots(const MeshBvh<T>& mesh) {
    std::uint32_t max_id = 0;
    for (const std::uint32_t id : mesh.bvh.prim_ids) max_id = std::max(max_id, id);
    std::vector<std::uint32_t> slot_of;
    resize_huge(slot_of, std::size_t(max_id) + 1);
    for (std::size_t k = 0; k < mesh.bvh.prim_ids.size(); ++k) slot_of[mesh.bvh.prim_ids[k]] = std::uint32_t(k);
    std::vector<std::uint32_t> out(mesh.wide.blocks.size());
    for (std::size_t k = 0; k < out.size(); ++k) {
        const std::uint32_t id = mesh.wide.blocks[k].prim[0];
        out[k] = id < slot_of.size() ? slot_of[id] : 0;  // 0: a hint that fails its check, never a bad read
    }
    return out;
}
}  // namespace detail

// The indexed-mesh adapter: new vertex positions for the same faces. vertex(i) and face(i) are the
// accessors of make_triangles (input.hpp), which checks them and canonicalises zero-area triangles as a
// build does; face_count must be the mesh's triangle count.
template <class T, class VertexAt, class FaceAt>
void refit_vertices(MeshBvh<T>& mesh, std::size_t vertex_count, VertexAt&& vertex, std::size_t face_count,
                    FaceAt&& face, ThreadPool* pool = nullptr) {
    if (face_count != mesh.triangles.size())
        throw InputError("faces", InputError::npos,
                         "refit got " + std::to_string(face_count) + " faces for a mesh of " +
                             std::to_string(mesh.triangles.size()));
    const std::vector<Triangle<T>> tris = make_triangles<T>(vertex_count, vertex, face_count, face, pool);
    detail::refit_checked<T>(mesh, tris, pool);
}

}  // namespace boxwood
