#pragma once
// A triangle mesh's BVH together with its triangles in leaf order: what ray kernels read.
#include <span>
#include <vector>

#include "boxwood/build/builder.hpp"
#include "boxwood/parallel/thread_pool.hpp"
#include "boxwood/primitive/triangle.hpp"

namespace boxwood {

template <class T>
struct MeshBvh {
    BinaryBvh<T> bvh;
    // triangles[i] is the caller's triangle bvh.prim_ids[i]. One per reference: a spatial split build
    // lists some triangles more than once, so there may be more of these than the caller's triangles.
    std::vector<Triangle<T>> triangles;

    [[nodiscard]] std::size_t bytes() const { return bvh.bytes() + triangles.size() * sizeof(Triangle<T>); }
};

// Boxes of triangles: the builders' input.
template <class T>
void triangle_bounds(std::span<const Triangle<T>> tris, std::span<Aabb<T>> boxes, ThreadPool* pool = nullptr) {
    parallel_for(pool, 0, tris.size(), 1 << 14, [&](std::size_t b, std::size_t e) {
        for (std::size_t i = b; i < e; ++i) boxes[i] = tris[i].bounds();
    });
}

// Builds over the triangles' boxes as the recipe says (by default: binned SAH; spatial_split over the
// triangles themselves), then stores the triangles in leaf order so a leaf's triangles are contiguous in
// memory.
template <class T>
[[nodiscard]] MeshBvh<T> build_mesh_bvh(std::span<const Triangle<T>> tris, const BuildRecipe<T>& recipe = {},
                                        ThreadPool* pool = nullptr) {
    MeshBvh<T> out;
    if (recipe.builder == BuilderKind::spatial_split) {
        out.bvh = detail::finish_recipe(SpatialSplitBuilder<T>::build(tris, recipe.spatial_split, pool), recipe, pool);
    } else {
        std::vector<Aabb<T>> boxes(tris.size());
        triangle_bounds<T>(tris, boxes, pool);
        out.bvh = build_bvh<T>(boxes, recipe, pool);
    }
    const std::size_t refs = out.bvh.prim_ids.size();
    out.triangles.resize(refs);
    parallel_for(pool, 0, refs, 1 << 14, [&](std::size_t b, std::size_t e) {
        for (std::size_t i = b; i < e; ++i) out.triangles[i] = tris[out.bvh.prim_ids[i]];
    });
    return out;
}

}  // namespace boxwood
