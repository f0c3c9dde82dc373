#pragma once
// Compiles boxwood's heaviest templates once per program instead of once per translation unit.
//
// boxwood is header-only: every translation unit that builds a mesh BVH instantiates every builder the
// recipe can name (build_mesh_bvh chooses at run time), the wide collapse, and each ISA's ray kernel, for
// float and for double: tens of seconds of compile time per file. A program of many files can pay that once:
//
//   - include this header wherever those functions are used: it declares the instances below
//     `extern template`, so the file calls them without compiling them;
//   - in exactly one file of the program, define BOXWOOD_INSTANTIATE_TEMPLATES before including it: that
//     file compiles them (explicit instantiation definitions) for the rest to link against.
//
// A program that never includes it is unchanged. Every instance keeps its inline, header-only semantics:
// the definitions are the same ones the headers hold; only where they are compiled moves.
#include "boxwood/mesh_bvh.hpp"
#include "boxwood/query/closest_point.hpp"

#ifdef BOXWOOD_INSTANTIATE_TEMPLATES
#define BOXWOOD_INSTANCE_ template
#else
#define BOXWOOD_INSTANCE_ extern template
#endif

namespace boxwood {

#define BOXWOOD_INSTANCES_FOR_(T)                                                                                   \
    BOXWOOD_INSTANCE_ BinaryBvh<T> build_bvh<T>(std::span<const Aabb<T>>, const BuildRecipe<T>&, ThreadPool*);     \
    BOXWOOD_INSTANCE_ MeshBvh<T> build_mesh_bvh<T>(std::span<const Triangle<T>>, const BuildRecipe<T>&, ThreadPool*); \
    BOXWOOD_INSTANCE_ void refresh_wide<T>(MeshBvh<T>&, ThreadPool*, bool, bool);                                  \
    BOXWOOD_INSTANCE_ Hit<T> intersect<T>(const BinaryBvh<T>&, std::span<const Triangle<T>>, Ray<T>,               \
                                          TraversalCounters*);                                                     \
    BOXWOOD_INSTANCE_ bool occluded<T>(const BinaryBvh<T>&, std::span<const Triangle<T>>, Ray<T>, TraversalCounters*); \
    BOXWOOD_INSTANCE_ Hit<T> intersect<T>(const MeshBvh<T>&, const Ray<T>&, TraversalCounters*);                   \
    BOXWOOD_INSTANCE_ bool occluded<T>(const MeshBvh<T>&, const Ray<T>&, TraversalCounters*);                      \
    BOXWOOD_INSTANCE_ void intersect_batch<T>(const MeshBvh<T>&, std::span<const Ray<T>>, std::span<Hit<T>>,       \
                                              ThreadPool*, const BatchOptions&, std::span<TraversalCounters>);     \
    BOXWOOD_INSTANCE_ void occluded_batch<T>(const MeshBvh<T>&, std::span<const Ray<T>>, std::span<bool>,          \
                                             ThreadPool*, const BatchOptions&, std::span<TraversalCounters>);      \
    BOXWOOD_INSTANCE_ ClosestPoint<T> closest_point<T>(const MeshBvh<T>&, const Vec3<T>&, T);                      \
    BOXWOOD_INSTANCE_ void closest_point_batch<T>(const MeshBvh<T>&, std::span<const Vec3<T>>,                     \
                                                  std::span<ClosestPoint<T>>, ThreadPool*, const BatchOptions&, T);

BOXWOOD_INSTANCES_FOR_(float)
BOXWOOD_INSTANCES_FOR_(double)
#undef BOXWOOD_INSTANCES_FOR_

#define BOXWOOD_WIDE_INSTANCES_FOR_(Node)                                                                           \
    BOXWOOD_INSTANCE_ WideMeshBvh<Node> build_wide_mesh_bvh<Node>(const BinaryBvh<float>&,                         \
                                                                  std::span<const Triangle<float>>,                \
                                                                  const WideCollapseConfig<Node>&, ThreadPool*);   \
    BOXWOOD_INSTANCE_ WideKernel<Node> wide_kernel<Node, false>(Isa);                                              \
    BOXWOOD_INSTANCE_ WideKernel<Node> wide_kernel<Node, true>(Isa);

BOXWOOD_WIDE_INSTANCES_FOR_(WideNode<8>)
BOXWOOD_WIDE_INSTANCES_FOR_(WideNode<4>)
BOXWOOD_WIDE_INSTANCES_FOR_(CompressedWideNode)
#undef BOXWOOD_WIDE_INSTANCES_FOR_

}  // namespace boxwood

#undef BOXWOOD_INSTANCE_
