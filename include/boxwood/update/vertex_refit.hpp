#pragma once
// Refit from vertex positions alone, for a float mesh that moves through an unchanged index buffer (the
// usual animated or simulated mesh).
//
// refit(mesh, tris) (update/refit.hpp) rewrites both forms of a float MeshBvh from triangles in the caller's
// order: it gathers them into leaf order (a scattered read, 31 MB for the 0.9M-triangle dragon), recomputes
// the binary boxes from them, then fills the wide form's blocks from them again. The wide form is what ray
// and closest-point queries read, and it can be refitted on its own with far less traffic: a VertexRefitMap,
// made once per tree, lists each block lane's three vertex offsets in block order, so refit_wide_vertices
// reads the map in order and the vertices (12 bytes each, shared by about six triangles of a closed mesh, so
// mostly from cache), and writes each block once. For the dragon on two cores that is about a third of the
// time of the full refit.
//
// The binary tree and the leaf-order triangles are then left as they were: refit_binary_from_wide rewrites
// them from the blocks (which hold the same float vertices, canonicalised as make_triangles does), for the
// queries that read the binary form (overlap, collision, distance, frustum, all hits, k nearest, winding
// numbers, serialisation...). The Python binding runs it on the first such query after a refit.
//
// Results are those of refit(mesh, make_triangles(vertices, faces)) bit for bit, but for the sign of a zero
// box coordinate where +0 and -0 meet (the union is taken in another order; update/refit.hpp).
#include <algorithm>
#include <array>
#include <atomic>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <span>
#include <stdexcept>
#include <string>
#include <vector>

#include "boxwood/input.hpp"
#include "boxwood/mesh_bvh.hpp"
#include "boxwood/parallel/thread_pool.hpp"
#include "boxwood/primitive/triangle.hpp"
#include "boxwood/primitive/triangle_block.hpp"
#include "boxwood/simd/cpu.hpp"
#include "boxwood/update/policy.hpp"
#include "boxwood/update/refit.hpp"
#include "boxwood/wide_mesh_bvh.hpp"

#if BOXWOOD_X86
#include <immintrin.h>
#endif

namespace boxwood {

// What a vertex refit needs of a tree and its faces, in the wide form's block order.
struct VertexRefitMap {
    // Block k's lane l: where its face's vertices start in the float array (3 i for vertex i), at
    // corners[4k + l]; a padding lane repeats lane 0's first vertex three times.
    std::vector<std::array<std::uint32_t, 3>> corners;
    // Block k's real (not padding) lanes, bit l for lane l.
    std::vector<std::uint8_t> lanes;
    // Block k's lane l: the binary slot (index into MeshBvh::triangles) holding the same triangle, or
    // invalid_id for a padding lane. Every slot appears exactly once.
    std::vector<std::uint32_t> slots;
    // The largest vertex index any face uses: a refit needs more vertices than this.
    std::uint32_t max_vertex = 0;
    // The wide tree's node count, and its nodes as the refit's tasks: each subtree hanging at a fixed depth,
    // whose descendants fill the contiguous range [begin, end) of the node array (the collapse allocates a
    // node's children together, after it, then their subtrees), is refitted by one thread, its leaf slots
    // forwards and then its inner slots backwards (children before parents); then `top`, the nodes above
    // them, children before parents. Empty subtrees and top: the layout is another, and the refit fills the
    // leaves and then sweeps the inner slots.
    struct Subtree {
        std::uint32_t node, begin, end;
    };
    std::size_t node_count = 0;
    std::vector<Subtree> subtrees;
    std::vector<std::uint32_t> top;

    [[nodiscard]] bool empty() const { return corners.empty(); }
    [[nodiscard]] std::size_t bytes() const {
        return corners.size() * sizeof(corners[0]) + lanes.size() + slots.size() * sizeof(std::uint32_t);
    }
};

namespace detail {
// VertexRefitMap's subtrees and top for `wide`, or neither when some subtree's descendants are not one
// contiguous range after it.
inline void plan_wide_refit(const WideMeshBvh<WideNode<8>>& wide, VertexRefitMap& map) {
    const std::size_t n = wide.nodes.size();
    map.node_count = n;
    map.subtrees.clear();
    map.top.clear();
    auto inner_children = [&](std::uint32_t i, auto&& f) {
        for (const std::uint32_t w : wide.nodes[i].child)
            if (w != wide::empty_child && !wide::is_leaf(w)) f(w);
    };
    // Descendant counts and index ranges, children first (every child after its parent, or no plan).
    std::vector<std::uint32_t> count(n, 0), lo(n, std::numeric_limits<std::uint32_t>::max()), hi(n, 0);
    for (std::size_t i = n; i-- > 0;) {
        bool ordered = true;
        inner_children(std::uint32_t(i), [&](std::uint32_t w) {
            if (w <= i || w >= n) ordered = false;
            else {
                count[i] += count[w] + 1;
                lo[i] = std::min({lo[i], w, lo[w]});
                hi[i] = std::max({hi[i], w, count[w] ? hi[w] : w});
            }
        });
        if (!ordered) return;
    }
    // Pre-order down to the split depth: the nodes at it (with descendants) are tasks, those above are top.
    constexpr std::size_t split_depth = 3;
    std::vector<std::uint32_t> top;
    std::vector<std::pair<std::uint32_t, std::size_t>> stack{{0, 0}};
    std::vector<VertexRefitMap::Subtree> subtrees;
    while (!stack.empty()) {
        const auto [i, depth] = stack.back();
        stack.pop_back();
        if (depth == split_depth && count[i] > 0) {
            if (hi[i] - lo[i] + 1 != count[i]) return;  // not one range: no plan
            subtrees.push_back({i, lo[i], hi[i] + 1});
            continue;
        }
        top.push_back(i);
        inner_children(i, [&](std::uint32_t w) { stack.push_back({w, depth + 1}); });
    }
    map.subtrees = std::move(subtrees);
    map.top.assign(top.rbegin(), top.rend());  // reverse pre-order: children before parents
}
}  // namespace detail

// The map for `mesh` (float, its wide form built) and the faces it was built from: face(id) returns face id
// as three signed 64-bit indices into vertex_count vertices (make_triangles' accessor; called from the pool's
// threads, once per face). Throws InputError ("faces") for a face count other than the mesh's triangle count
// or the first face (by id) with an index outside [0, vertex_count); std::invalid_argument when the mesh has
// no wide form or lists a triangle more than once (a spatial split build: refit from triangles instead),
// std::logic_error when the wide form's blocks do not hold the binary slots one each (a tree changed without
// refresh_wide). Made again after every rebuild, so in parallel: the faces are read once, in order, into
// their vertex offsets, which the lanes then gather by id (10 MB for the dragon, against faces scattered over
// 21 MB of int64).
template <class FaceAt>
[[nodiscard]] VertexRefitMap make_vertex_refit_map(const MeshBvh<float>& mesh, std::size_t vertex_count,
                                                   std::size_t face_count, FaceAt&& face, ThreadPool* pool = nullptr) {
    using Corners = std::array<std::uint32_t, 3>;
    if (mesh.wide.empty()) throw std::invalid_argument("a vertex refit needs the mesh's wide form (refresh_wide)");
    if (face_count != mesh.triangles.size())
        throw InputError("faces", InputError::npos,
                         "refit got " + std::to_string(face_count) + " faces for a mesh of " +
                             std::to_string(mesh.triangles.size()));
    if (vertex_count > std::size_t{invalid_id} / 3)
        throw InputError("vertices", InputError::npos, "too many vertices for a vertex refit (limit (2^32 - 1) / 3)");
    const std::size_t slot_count = mesh.bvh.prim_ids.size();
    std::vector<std::uint32_t> slot_of(face_count, invalid_id);
    for (std::size_t s = 0; s < slot_count; ++s) {
        const std::uint32_t id = mesh.bvh.prim_ids[s];
        if (id >= face_count || slot_of[id] != invalid_id)
            throw std::invalid_argument("the tree lists triangle " + std::to_string(id) +
                                        " more than once (a spatial split build); refit from triangles instead");
        slot_of[id] = std::uint32_t(s);
    }
    // Each face's vertex offsets, read once in face order; checked in that order, so the error names the first
    // bad face whatever the tree.
    std::vector<Corners> corners_of(face_count);
    const auto n = static_cast<std::int64_t>(vertex_count);
    if (const std::size_t bad = detail::first_bad(face_count, [&](std::size_t id) {
            const std::array<std::int64_t, 3> f = face(id);
            if (f[0] < 0 || f[1] < 0 || f[2] < 0 || f[0] >= n || f[1] >= n || f[2] >= n) return true;
            corners_of[id] = {3 * std::uint32_t(f[0]), 3 * std::uint32_t(f[1]), 3 * std::uint32_t(f[2])};
            return false;
        }, pool);
        bad != InputError::npos)
        detail::throw_bad_face(bad, face(bad), vertex_count);
    VertexRefitMap map;
    const std::size_t block_count = mesh.wide.blocks.size();
    map.corners.resize(block_count * TriangleBlock::lanes);
    map.lanes.assign(block_count, 0);
    map.slots.resize(block_count * TriangleBlock::lanes);
    // The lanes, by blocks in parallel, with per chunk the real lanes and the largest vertex offset; a block
    // that breaks the rules (an id out of range, no triangle in lane 0) is noted and reported after.
    constexpr std::size_t block_grain = 1 << 12;
    struct Tally {
        std::size_t real = 0;
        std::uint32_t top = 0;
    };
    std::vector<Tally> tallies((block_count + block_grain - 1) / block_grain);
    std::atomic<bool> broken{false};
    parallel_for(pool, 0, block_count, block_grain, [&](std::size_t b, std::size_t e) {
        Tally tally;
        for (std::size_t k = b; k < e; ++k) {
            const TriangleBlock& block = mesh.wide.blocks[k];
            for (std::size_t l = 0; l < TriangleBlock::lanes; ++l) {
                const std::uint32_t id = block.prim[l];
                const std::size_t at = k * TriangleBlock::lanes + l;
                if (id == invalid_id) {
                    if (l == 0) broken.store(true, std::memory_order_relaxed);
                    const std::uint32_t v = l == 0 ? 0 : map.corners[at - l][0];
                    map.corners[at] = {v, v, v};
                    map.slots[at] = invalid_id;
                    continue;
                }
                if (id >= face_count) {
                    broken.store(true, std::memory_order_relaxed);
                    map.slots[at] = invalid_id;
                    continue;
                }
                const Corners& c = corners_of[id];
                map.corners[at] = c;
                map.lanes[k] = std::uint8_t(map.lanes[k] | (1u << l));
                map.slots[at] = slot_of[id];
                tally.top = std::max({tally.top, c[0], c[1], c[2]});
                ++tally.real;
            }
        }
        tallies[b / block_grain] = tally;
    });
    if (broken.load()) throw std::logic_error("a wide block without a triangle in lane 0, or with an id outside the mesh (call refresh_wide)");
    // Every slot exactly once: as many real lanes as slots, none seen twice. The lanes then hold every face
    // (slot_of is one to one), so their largest offset is that of the faces.
    std::size_t covered = 0;
    for (const Tally& t : tallies) {
        covered += t.real;
        map.max_vertex = std::max(map.max_vertex, t.top / 3);
    }
    if (covered != slot_count)
        throw std::logic_error("the wide form does not hold every triangle of the binary tree (call refresh_wide)");
    std::vector<std::uint8_t> seen(slot_count, 0);
    for (const std::uint32_t s : map.slots) {
        if (s == invalid_id) continue;
        if (seen[s]) throw std::logic_error("the wide form does not hold the binary tree's triangles once each (call refresh_wide)");
        seen[s] = 1;
    }
    detail::plan_wide_refit(mesh.wide, map);
    return map;
}

namespace detail {
// The first vertex (of `count`, three floats each at v) with a coordinate that is NaN or infinite, or
// InputError::npos: chunks in parallel, each scanned four floats at a time without a branch per value.
inline std::size_t first_non_finite_vertex(const float* v, std::size_t count, ThreadPool* pool) {
    constexpr std::size_t grain = 1 << 15;  // vertices
    std::vector<std::size_t> first((count + grain - 1) / grain, InputError::npos);
    auto bad_vertex = [v](std::size_t i) {
        return !(std::fabs(v[3 * i]) <= std::numeric_limits<float>::max() &&
                 std::fabs(v[3 * i + 1]) <= std::numeric_limits<float>::max() &&
                 std::fabs(v[3 * i + 2]) <= std::numeric_limits<float>::max());
    };
    parallel_for(pool, 0, count, grain, [&](std::size_t b, std::size_t e) {
        std::size_t i = b;
#if BOXWOOD_X86
        const __m128 sign = _mm_set1_ps(-0.0f), max = _mm_set1_ps(std::numeric_limits<float>::max());
        __m128 any = _mm_setzero_ps();
        for (; i + 4 <= e; i += 4)  // four vertices: three loads; NaN compares "not <=" too
            for (std::size_t k = 0; k < 3; ++k)
                any = _mm_or_ps(any, _mm_cmpnle_ps(_mm_andnot_ps(sign, _mm_loadu_ps(v + 3 * i + 4 * k)), max));
        if (_mm_movemask_ps(any) != 0) i = b;  // something in this chunk: find it one by one
#endif
        for (; i < e; ++i)
            if (bad_vertex(i)) {
                first[b / grain] = i;
                return;
            }
    });
    for (const std::size_t f : first)
        if (f != InputError::npos) return f;
    return InputError::npos;
}

// Throws unless `map` fits the wide tree and `xyz` holds vertex_count = xyz.size() / 3 vertices, all of them
// finite, enough for every face.
inline void check_vertex_refit(const WideMeshBvh<WideNode<8>>& wide, const VertexRefitMap& map,
                               std::span<const float> xyz, ThreadPool* pool) {
    if (map.corners.size() != wide.blocks.size() * TriangleBlock::lanes || map.slots.size() != map.corners.size() ||
        map.lanes.size() != wide.blocks.size() || map.node_count != wide.nodes.size())
        throw std::invalid_argument("the vertex refit map was made for another tree");
    if (xyz.size() % 3 != 0) throw InputError("vertices", InputError::npos, "vertices must hold 3 floats each");
    const std::size_t count = xyz.size() / 3;
    if (map.empty() || std::size_t(map.max_vertex) >= count)
        throw InputError("vertices", InputError::npos,
                         "the faces use vertex " + std::to_string(map.max_vertex) + " of " + std::to_string(count));
    const float* v = xyz.data();
    if (const std::size_t bad = first_non_finite_vertex(v, count, pool); bad != InputError::npos) {
        throw InputError("vertices", bad,
                         "vertices[" + std::to_string(bad) + "] is not finite in float32: (" +
                             std::to_string(v[3 * bad]) + ", " + std::to_string(v[3 * bad + 1]) + ", " +
                             std::to_string(v[3 * bad + 2]) + ")");
    }
}

// Lanes of `mask` whose triangle is zero-area get make_triangles' canonical form, and when lane 0 changes,
// the padding lanes its first point (pack_triangle_blocks' padding).
inline void canonicalise_lanes(TriangleBlock& block, unsigned mask) {
    bool first_changed = false;
    for (unsigned l = 0; l < TriangleBlock::lanes; ++l) {
        if (!(mask >> l & 1u)) continue;
        const Triangle<float> t = block.triangle(l);
        if (!is_degenerate(t)) continue;
        block.set_points(l, canonical_degenerate(t));
        first_changed |= l == 0;
    }
    if (!first_changed) return;
    const Vec3<float> p = block.triangle(0).p0;
    for (unsigned l = 1; l < TriangleBlock::lanes; ++l)
        if (block.prim[l] == invalid_id) block.set_points(l, {p, p, p});
}

// One block from the vertices, lane by lane (the portable form); `box` grows by its real lanes.
[[gnu::always_inline]] inline void fill_block_scalar(TriangleBlock& block, const std::array<std::uint32_t, 3>* corners,
                                                     unsigned real, const float* v, Aabb<float>& box) {
    auto vertex = [v](std::uint32_t at) { return Vec3<float>{v[at], v[at + 1], v[at + 2]}; };
    Triangle<float> first{};
    for (std::size_t l = 0; l < TriangleBlock::lanes; ++l) {
        if (!(real >> l & 1u)) {
            block.set_points(l, {first.p0, first.p0, first.p0});
            continue;
        }
        Triangle<float> t{vertex(corners[l][0]), vertex(corners[l][1]), vertex(corners[l][2])};
        if (is_degenerate(t)) t = canonical_degenerate(t);
        if (l == 0) first = t;
        block.set_points(l, t);
        box.extend(t.bounds());
    }
}

#if BOXWOOD_X86
// The SSE form: each vertex row of the block is four unaligned vertex loads and a transpose. A load takes 16
// bytes, so the last vertex is read from a padded copy (`last`) rather than past the caller's array.
struct VertexRows {
    const float* v;
    std::uint32_t tail;  // where the last vertex starts (3 (count - 1))
    const float* last;   // its three floats and a fourth
    [[gnu::always_inline]] __m128 load(std::uint32_t at) const { return _mm_loadu_ps(at < tail ? v + at : last); }
};

// The lanes whose triangle is certainly not zero-area, as a mask. A lane is kept out (left to the exact test)
// unless some component c = p - q of its cross product, computed in float as t = p' - q', satisfies
// |t| > max(2^-18 |p' + q'|, 2^-100). The float edges and products are within 2^-24 relative of the exact
// ones, but for an absolute 2^-149 where a product is subnormal, so the exact c differs from t by less than
// 2^-21 (|p'| + |q'|) + 2^-147. Where p' and q' have one sign, |p'| + |q'| = |p' + q'| and the bound is below
// |t|; where they have opposite signs, |p'| + |q'| is |t| itself (up to a rounding), so again c != 0. Nor then
// is the double computation of is_degenerate, which is closer still. Overflow and NaN fail the comparison:
// kept out.
[[gnu::always_inline]] inline unsigned surely_proper(const __m128 p[3][3]) {
    const __m128 ax = _mm_sub_ps(p[1][0], p[0][0]), ay = _mm_sub_ps(p[1][1], p[0][1]), az = _mm_sub_ps(p[1][2], p[0][2]);
    const __m128 bx = _mm_sub_ps(p[2][0], p[0][0]), by = _mm_sub_ps(p[2][1], p[0][1]), bz = _mm_sub_ps(p[2][2], p[0][2]);
    const __m128 sign = _mm_set1_ps(-0.0f), margin = _mm_set1_ps(0x1p-18f), tiny = _mm_set1_ps(0x1p-100f);
    auto sure = [&](__m128 a, __m128 b, __m128 c, __m128 d) {
        const __m128 pv = _mm_mul_ps(a, b), qv = _mm_mul_ps(c, d);
        const __m128 t = _mm_andnot_ps(sign, _mm_sub_ps(pv, qv)), u = _mm_andnot_ps(sign, _mm_add_ps(pv, qv));
        return _mm_cmpgt_ps(t, _mm_max_ps(_mm_mul_ps(margin, u), tiny));
    };
    const __m128 any = _mm_or_ps(_mm_or_ps(sure(ay, bz, az, by), sure(az, bx, ax, bz)), sure(ax, by, ay, bx));
    return unsigned(_mm_movemask_ps(any));
}

// One block from the vertices; lo/hi grow by its lanes (padding lanes repeat a point of lane 0).
[[gnu::always_inline]] inline void fill_block_sse(TriangleBlock& block, const std::array<std::uint32_t, 3>* corners,
                                                  unsigned real, const VertexRows& rows, __m128& lo, __m128& hi) {
    __m128 p[3][3];
    for (std::size_t k = 0; k < 3; ++k) {
        __m128 a = rows.load(corners[0][k]), b = rows.load(corners[1][k]), c = rows.load(corners[2][k]),
               d = rows.load(corners[3][k]);
        lo = _mm_min_ps(lo, _mm_min_ps(_mm_min_ps(a, b), _mm_min_ps(c, d)));
        hi = _mm_max_ps(hi, _mm_max_ps(_mm_max_ps(a, b), _mm_max_ps(c, d)));
        _MM_TRANSPOSE4_PS(a, b, c, d);  // a, b, c: the x, y, z rows of vertex k
        p[k][0] = a, p[k][1] = b, p[k][2] = c;
        _mm_store_ps(block.p[k][0], a);
        _mm_store_ps(block.p[k][1], b);
        _mm_store_ps(block.p[k][2], c);
    }
    if (const unsigned unsure = real & ~surely_proper(p)) canonicalise_lanes(block, unsure);
}
#endif

// refit_wide_vertices once check_vertex_refit has passed.
inline void refit_wide_vertices_checked(WideMeshBvh<WideNode<8>>& wide, const VertexRefitMap& map,
                                        std::span<const float> xyz, ThreadPool* pool) {
    WideNode<8>* nodes = wide.nodes.data();
    TriangleBlock* blocks = wide.blocks.data();
    const std::array<std::uint32_t, 3>* corners = map.corners.data();
    const std::uint8_t* real = map.lanes.data();
#if BOXWOOD_X86
    const std::size_t count = xyz.size() / 3;
    alignas(16) const float last[4] = {xyz[3 * count - 3], xyz[3 * count - 2], xyz[3 * count - 1], 0.0f};
    const VertexRows rows{xyz.data(), std::uint32_t(3 * (count - 1)), last};
#endif
    // Node i's inner slots from its children's slots.
    auto inner_slots = [nodes](std::size_t i) {
        WideNode<8>& node = nodes[i];
        for (std::size_t l = 0; l < 8; ++l) {
            const std::uint32_t w = node.child[l];
            if (w != wide::empty_child && !wide::is_leaf(w)) node.set_box(l, slot_union(nodes[w]));
        }
    };
    // Node i's leaf slots from the vertices.
    auto leaf_slots = [&](std::size_t i) {
        WideNode<8>& node = nodes[i];
        for (std::size_t l = 0; l < 8; ++l) {
            const std::uint32_t w = node.child[l];
            if (w == wide::empty_child || !wide::is_leaf(w)) continue;
            const std::uint32_t first = wide::leaf_first(w), end = first + wide::leaf_count(w);
#if BOXWOOD_X86
            __m128 lo = _mm_set1_ps(std::numeric_limits<float>::infinity()), hi = _mm_sub_ps(_mm_setzero_ps(), lo);
            for (std::uint32_t k = first; k < end; ++k)
                fill_block_sse(blocks[k], corners + std::size_t(k) * TriangleBlock::lanes, real[k], rows, lo, hi);
            alignas(16) float lo4[4], hi4[4];
            _mm_store_ps(lo4, lo);
            _mm_store_ps(hi4, hi);
            node.set_box(l, {{lo4[0], lo4[1], lo4[2]}, {hi4[0], hi4[1], hi4[2]}});
#else
            Aabb<float> box;
            for (std::uint32_t k = first; k < end; ++k)
                fill_block_scalar(blocks[k], corners + std::size_t(k) * TriangleBlock::lanes, real[k], xyz.data(), box);
            node.set_box(l, box);
#endif
        }
    };
    if (!map.top.empty()) {
        // Each subtree by one thread: its leaf slots forwards (the blocks and the map in memory order), then
        // its inner slots backwards while its nodes are in cache. Then the few nodes above the subtrees.
        parallel_for(pool, 0, map.subtrees.size(), 1, [&](std::size_t b, std::size_t e) {
            for (std::size_t t = b; t < e; ++t) {
                const VertexRefitMap::Subtree& r = map.subtrees[t];
                leaf_slots(r.node);
                for (std::uint32_t i = r.begin; i < r.end; ++i) leaf_slots(i);
                for (std::uint32_t i = r.end; i-- > r.begin;) inner_slots(i);
                inner_slots(r.node);
            }
        });
        for (const std::uint32_t i : map.top) {
            leaf_slots(i);
            inner_slots(i);
        }
        return;
    }
    std::atomic<bool> ordered{true};
    parallel_for(pool, 0, wide.nodes.size(), 1 << 8, [&](std::size_t b, std::size_t e) {
        for (std::size_t i = b; i < e; ++i) {
            for (const std::uint32_t w : nodes[i].child)
                if (w != wide::empty_child && !wide::is_leaf(w) && w <= i) ordered.store(false, std::memory_order_relaxed);
            leaf_slots(i);
        }
    });
    refit_wide_inner(wide, ordered);
}
}  // namespace detail

// Refits `wide` (the wide form of the mesh `map` was made for) to new vertex positions: xyz holds vertex i at
// xyz[3i], xyz[3i + 1], xyz[3i + 2]. Every block is rewritten from the vertices and every child box
// recomputed, the binary form untouched (refit_binary_from_wide). Throws InputError ("vertices") naming the
// first non-finite vertex, or when there are too few for the faces; std::invalid_argument when the map was
// made for another tree. Nothing is changed when it throws.
inline void refit_wide_vertices(WideMeshBvh<WideNode<8>>& wide, const VertexRefitMap& map, std::span<const float> xyz,
                                ThreadPool* pool = nullptr) {
    detail::check_vertex_refit(wide, map, xyz, pool);
    detail::refit_wide_vertices_checked(wide, map, xyz, pool);
}

// Brings mesh.triangles and mesh.bvh's boxes up to date with mesh.wide after refit_wide_vertices: each slot's
// triangle copied from its block lane, then every binary box recomputed. After it, mesh is what
// refit(mesh, make_triangles(vertices, faces)) makes.
inline void refit_binary_from_wide(MeshBvh<float>& mesh, const VertexRefitMap& map, ThreadPool* pool = nullptr) {
    if (map.slots.size() != mesh.wide.blocks.size() * TriangleBlock::lanes)
        throw std::invalid_argument("the vertex refit map was made for another tree");
    const TriangleBlock* blocks = mesh.wide.blocks.data();
    Triangle<float>* tris = mesh.triangles.data();
    const std::uint32_t* slots = map.slots.data();
    const std::size_t slot_count = mesh.triangles.size();
    parallel_for(pool, 0, mesh.wide.blocks.size(), 1 << 12, [&](std::size_t b, std::size_t e) {
        for (std::size_t k = b; k < e; ++k)
            for (std::size_t l = 0; l < TriangleBlock::lanes; ++l)
                if (const std::uint32_t s = slots[k * TriangleBlock::lanes + l]; s < slot_count)
                    tris[s] = blocks[k].triangle(l);
    });
    detail::refit_leaf_order_boxes(mesh, pool);
}

// Both forms of `mesh` from new vertex positions: refit_wide_vertices, then refit_binary_from_wide.
inline void refit_vertices(MeshBvh<float>& mesh, const VertexRefitMap& map, std::span<const float> xyz,
                           ThreadPool* pool = nullptr) {
    refit_wide_vertices(mesh.wide, map, xyz, pool);
    refit_binary_from_wide(mesh, map, pool);
}

// update(mesh, make_triangles(vertices, faces), policy) with the refit done from the vertices (both forms, as
// refit_vertices): the triangles are made only when the policy rebuilds. face(i) as make_vertex_refit_map
// takes it, the faces the map was made from. After a partial or full rebuild (report.action) the tree has a
// new topology: make a new map before the next vertex refit. Throws as refit_vertices, before changing
// anything.
namespace detail {

// update_vertices for vertices that check_vertex_refit has already passed.
template <class FaceAt>
UpdateReport update_vertices_checked(MeshBvh<float>& mesh, const VertexRefitMap& map, std::span<const float> xyz,
                                     std::size_t face_count, FaceAt&& face, UpdatePolicy<float>& policy,
                                     ThreadPool* pool) {
    std::vector<Triangle<float>> tris;
    return update_with(
        mesh,
        [&] {
            refit_wide_vertices_checked(mesh.wide, map, xyz, pool);
            refit_binary_from_wide(mesh, map, pool);
        },
        [&] {
            tris = make_triangles<float>(
                xyz.size() / 3, [&](std::size_t i) { return std::array<float, 3>{xyz[3 * i], xyz[3 * i + 1], xyz[3 * i + 2]}; },
                face_count, face, pool);
            return std::span<const Triangle<float>>(tris);
        },
        policy, pool);
}

}  // namespace detail

template <class FaceAt>
UpdateReport update_vertices(MeshBvh<float>& mesh, const VertexRefitMap& map, std::span<const float> xyz,
                             std::size_t face_count, FaceAt&& face, UpdatePolicy<float>& policy, ThreadPool* pool = nullptr) {
    detail::check_vertex_refit(mesh.wide, map, xyz, pool);
    return detail::update_vertices_checked(mesh, map, xyz, face_count, face, policy, pool);
}

}  // namespace boxwood
