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
#include <cstddef>
#include <cstdint>
#include <span>
#include <stdexcept>
#include <string>
#include <type_traits>

#include "boxwood/bvh.hpp"
#include "boxwood/build/relayout.hpp"
#include "boxwood/input.hpp"
#include "boxwood/mesh_bvh.hpp"
#include "boxwood/parallel/thread_pool.hpp"
#include "boxwood/primitive/triangle.hpp"

namespace boxwood {

namespace detail {
// Recomputes every box of `bvh`; leaf_box(begin, end) gives the union over the leaf-order slots
// [begin, end).
template <class T, class LeafBox>
void refit_boxes(BinaryBvh<T>& bvh, LeafBox&& leaf_box, ThreadPool* pool) {
    if (bvh.nodes.empty()) return;
    BinaryNode<T>* nodes = bvh.nodes.data();
    auto children = [nodes](std::uint32_t i, std::uint32_t out[2]) {
        if (nodes[i].is_leaf()) return false;
        out[0] = nodes[i].index;
        out[1] = nodes[i].index + 1;
        return true;
    };
    auto visit = [nodes, &leaf_box](std::uint32_t i) {
        BinaryNode<T>& n = nodes[i];
        if (n.is_leaf())
            n.set_bounds(leaf_box(n.index, n.index + n.prim_count));
        else
            n.set_bounds(merge(nodes[n.index].bounds(), nodes[n.index + 1].bounds()));
    };
    bottom_up(0, children, visit, pool);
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

// Moves a mesh's triangles: `tris` are the new triangles in the caller's order (tris[id] replaces the
// caller's triangle id). Rewrites mesh.triangles (leaf order) and refits every box. Throws InputError
// ("triangles") for a wrong count or the first triangle with a non-finite vertex; nothing is changed then.
template <class T>
void refit(MeshBvh<T>& mesh, std::span<const Triangle<T>> tris, ThreadPool* pool = nullptr) {
    if (tris.size() != mesh.triangles.size())
        throw InputError("triangles", InputError::npos,
                         "refit got " + std::to_string(tris.size()) + " triangles for a mesh of " +
                             std::to_string(mesh.triangles.size()));
    if (const std::size_t bad = detail::first_bad(tris.size(), [&](std::size_t i) {
            return !is_finite(tris[i].p0) || !is_finite(tris[i].p1) || !is_finite(tris[i].p2);
        }, pool);
        bad != InputError::npos)
        throw InputError("triangles", bad, "triangles[" + std::to_string(bad) + "] has a non-finite vertex");
    // Each leaf gathers its own triangles into leaf order as it is visited: one pass over the triangles.
    const std::uint32_t* ids = mesh.bvh.prim_ids.data();
    Triangle<T>* leaf_tris = mesh.triangles.data();
    detail::refit_boxes(mesh.bvh, [leaf_tris, ids, tris](std::uint32_t b, std::uint32_t e) {
        Aabb<T> box;
        for (std::uint32_t k = b; k < e; ++k) {
            leaf_tris[k] = tris[ids[k]];
            box.extend(leaf_tris[k].bounds());
        }
        return box;
    }, pool);
    // The wide form ray queries use keeps its topology too.
    if constexpr (std::is_same_v<T, float>) refit_wide(mesh.wide, tris, pool);
}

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
    refit<T>(mesh, tris, pool);
}

}  // namespace boxwood
