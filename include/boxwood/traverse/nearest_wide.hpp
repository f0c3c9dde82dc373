#pragma once
// The shrinking-radius nearest traversal of query/closest_point.hpp over the 8-wide form of a float mesh
// (WideNode<8> over 4-triangle blocks): the distance from the point to all eight child boxes in one pass,
// the nearest child taken next and the others pushed farthest first, a popped entry dropped when it lies
// beyond the radius as it is by then.
//
// Leaf blocks are filtered before any exact test: for the four triangles of a block at once, the distance
// from the point to each triangle's own bounding box, a lower bound of the distance to the triangle, so only
// triangles that might lie within the radius reach the exact (and comparatively costly) point-triangle test.
// Both box distances are the same expression as box_distance_squared (4 roundings) and are compared against
// the radius widened by 2 gamma(4), as the binary traversal does, so nothing the binary traversal would test
// is pruned here.
//
// Kernels: AVX-512 (the AVX2 kernel's node steps, eight floats per node in one ymm register, with a leaf's
// blocks in pairs), AVX2 and portable scalar, chosen at run time like the ray kernels of traverse/wide.hpp.
#include <algorithm>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <type_traits>

#include "boxwood/build/config.hpp"
#include "boxwood/math/ray_box.hpp"
#include "boxwood/node/wide.hpp"
#include "boxwood/primitive/triangle_block.hpp"
#include "boxwood/simd/cpu.hpp"

#if BOXWOOD_X86
#include <immintrin.h>
#endif

namespace boxwood {

namespace detail {

inline constexpr float nearest_widen = 1.0f + 2.0f * gamma_bound<float>(4);

struct NearestEntry {
    std::uint32_t word;
    float d2;
};
// Each inner node pushes at most 7 entries and the path holds at most max_tree_depth + 1 nodes.
inline constexpr std::size_t nearest_stack_size = 7 * (max_tree_depth + 1);

// The lanes of `mask` (bit l: child l within reach, at least two): the nearest child is returned, the
// others are pushed in lane order. Not sorted further: the batches start each search from a bound close
// to the answer, and then every box within reach is visited whatever the order (sorting them was an
// eighth of the query time).
// The children in mask: lane `best` (each ISA's nearest_child) returned to be visited next, the others pushed.
inline std::uint32_t push_children(const WideNode<8>& node, unsigned mask, unsigned best, const float* d2,
                                   NearestEntry* stack, std::size_t& size) {
    for (unsigned m = mask & ~(1u << best); m; m &= m - 1) {
        const unsigned l = unsigned(__builtin_ctz(m));
        stack[size++] = NearestEntry{node.child[l], d2[l]};
    }
    return node.child[best];
}

// Whether a triangle whose exact squared distance is estimated at `estimate` (within `slack`, see
// block_estimates) may lie within radius2: the exact test's distance (in double, before it is rounded to float)
// is at least the estimate less its slack, and a float within the radius rounds from below r2 (1 + 2^-23).
inline bool may_beat_one(double estimate, double slack, float radius2) {
    const double r2 = double(radius2) * (1.0 + 0x1p-23);
    return estimate <= r2 || estimate <= r2 + slack * (2.0 * std::sqrt(r2) + slack);
}

// Lanes of a node holding a child.
inline unsigned valid_children(const WideNode<8>& node) {
    unsigned m = 0;
    for (unsigned l = 0; l < 8; ++l) m |= unsigned(node.child[l] != wide::empty_child) << l;
    return m;
}

// Squared distances from p to the boxes of a block's four triangles, portable form.
inline void block_box_distances_scalar(const TriangleBlock& b, const float p[3], float out[4]) {
    for (std::size_t l = 0; l < 4; ++l) {
        float d2 = 0.0f;
        for (std::size_t a = 0; a < 3; ++a) {
            const float lo = std::min(b.p[0][a][l], std::min(b.p[1][a][l], b.p[2][a][l]));
            const float hi = std::max(b.p[0][a][l], std::max(b.p[1][a][l], b.p[2][a][l]));
            const float below = lo - p[a], above = p[a] - hi;
            const float d = below > 0.0f ? below : above > 0.0f ? above : 0.0f;
            d2 += d * d;
        }
        out[l] = d2;
    }
}

// ------------------------------------------------------------------------------------ portable scalar
namespace nearest_scalar {
#define BOXWOOD_NEAREST_TARGET
struct Point {
    float p[3];
    explicit Point(const float q[3]) : p{q[0], q[1], q[2]} {}
};
inline unsigned child_distances(const WideNode<8>& node, const Point& q, float* d2, float limit) {
    unsigned m = 0;
    for (unsigned l = 0; l < 8; ++l) {
        float s = 0.0f;
        for (std::size_t a = 0; a < 3; ++a) {
            const float below = node.bounds[a][l] - q.p[a], above = q.p[a] - node.bounds[a + 3][l];
            const float d = below > 0.0f ? below : above > 0.0f ? above : 0.0f;
            s += d * d;
        }
        d2[l] = s;
        m |= unsigned(s <= limit) << l;
    }
    return m & valid_children(node);
}
inline unsigned block_candidates(const TriangleBlock& b, const Point& q, float limit) {
    float d4[4];
    block_box_distances_scalar(b, q.p, d4);
    unsigned m = 0;
    for (unsigned l = 0; l < 4; ++l) m |= unsigned(d4[l] <= limit) << l;
    return m & b.lane_mask();
}
// The nearest of the children in mask (the lowest lane among equal distances).
inline unsigned nearest_child(unsigned mask, const float* d2) {
    unsigned best = unsigned(__builtin_ctz(mask));
    for (unsigned m = mask & (mask - 1); m; m &= m - 1) {
        const unsigned l = unsigned(__builtin_ctz(m));
        best = d2[l] < d2[best] ? l : best;
    }
    return best;
}
inline unsigned may_beat(const double* estimate, const double* slack, float radius2) {
    unsigned m = 0;
    for (unsigned l = 0; l < 4; ++l) m |= unsigned(may_beat_one(estimate[l], slack[l], radius2)) << l;
    return m;
}
// No estimate of the exact distance here: every lane within the box bound gets the exact test.
inline void block_estimates(const TriangleBlock&, const Point&, double* d2, double* slack) {
    for (int l = 0; l < 4; ++l) d2[l] = slack[l] = 0.0;
}
#include "boxwood/traverse/nearest_wide_kernel.inl"
#undef BOXWOOD_NEAREST_TARGET
}  // namespace nearest_scalar

#if BOXWOOD_X86
// ------------------------------------------------------------------------------------------------- AVX2
// max(lo - p, p - hi, 0) is the per-axis distance of box_distance_squared: with lo <= hi at most one of the
// differences is positive, and an empty lane (lo = +inf, hi = -inf) gives +inf, never NaN.
namespace nearest_avx2 {
#define BOXWOOD_NEAREST_TARGET BOXWOOD_TARGET_AVX2
struct Point {
    __m256 x8, y8, z8;
    __m128 x4, y4, z4;
    __m256d d[3];       // the point in double, for block_estimates
    __m256d magnitude;  // max |p[a]|
    BOXWOOD_TARGET_AVX2 explicit Point(const float q[3])
        : x8(_mm256_set1_ps(q[0])), y8(_mm256_set1_ps(q[1])), z8(_mm256_set1_ps(q[2])),
          x4(_mm_set1_ps(q[0])), y4(_mm_set1_ps(q[1])), z4(_mm_set1_ps(q[2])),
          d{_mm256_set1_pd(q[0]), _mm256_set1_pd(q[1]), _mm256_set1_pd(q[2])},
          magnitude(_mm256_set1_pd(std::max(std::fabs(double(q[0])), std::max(std::fabs(double(q[1])), std::fabs(double(q[2])))))) {}
};
BOXWOOD_TARGET_AVX2 inline __m256 axis_distance(const float* lo, const float* hi, __m256 p) {
    const __m256 below = _mm256_sub_ps(_mm256_load_ps(lo), p), above = _mm256_sub_ps(p, _mm256_load_ps(hi));
    return _mm256_max_ps(_mm256_max_ps(below, above), _mm256_setzero_ps());
}
BOXWOOD_TARGET_AVX2 inline unsigned child_distances(const WideNode<8>& node, const Point& q, float* d2, float limit) {
    const __m256 dx = axis_distance(node.bounds[0], node.bounds[3], q.x8);
    const __m256 dy = axis_distance(node.bounds[1], node.bounds[4], q.y8);
    const __m256 dz = axis_distance(node.bounds[2], node.bounds[5], q.z8);
    // (dx^2 + dy^2) + dz^2, each product rounded, as the scalar sum.
    const __m256 s = _mm256_add_ps(_mm256_add_ps(_mm256_mul_ps(dx, dx), _mm256_mul_ps(dy, dy)), _mm256_mul_ps(dz, dz));
    _mm256_store_ps(d2, s);
    const unsigned within = unsigned(_mm256_movemask_ps(_mm256_cmp_ps(s, _mm256_set1_ps(limit), _CMP_LE_OQ)));
    const __m256i child = _mm256_load_si256(reinterpret_cast<const __m256i*>(node.child));
    const __m256i empty = _mm256_set1_epi32(int(wide::empty_child));
    return within & ~unsigned(_mm256_movemask_ps(_mm256_castsi256_ps(_mm256_cmpeq_epi32(child, empty))));
}
BOXWOOD_TARGET_AVX2 inline __m128 block_axis_distance(const TriangleBlock& b, int a, __m128 p) {
    const __m128 v0 = _mm_load_ps(b.p[0][a]), v1 = _mm_load_ps(b.p[1][a]), v2 = _mm_load_ps(b.p[2][a]);
    const __m128 lo = _mm_min_ps(v0, _mm_min_ps(v1, v2)), hi = _mm_max_ps(v0, _mm_max_ps(v1, v2));
    return _mm_max_ps(_mm_max_ps(_mm_sub_ps(lo, p), _mm_sub_ps(p, hi)), _mm_setzero_ps());
}
// The scalar forms' masks, four lanes at once (the same operations on each lane, so the same bits): a scalar loop
// over the lanes, with a square root per lane, was a tenth of a query.
BOXWOOD_TARGET_AVX2 inline unsigned block_candidates(const TriangleBlock& b, const Point& q, float limit) {
    const __m128 dx = block_axis_distance(b, 0, q.x4), dy = block_axis_distance(b, 1, q.y4),
                 dz = block_axis_distance(b, 2, q.z4);
    const __m128 d4 = _mm_add_ps(_mm_add_ps(_mm_mul_ps(dx, dx), _mm_mul_ps(dy, dy)), _mm_mul_ps(dz, dz));
    const __m128i padding = _mm_cmpeq_epi32(_mm_load_si128(reinterpret_cast<const __m128i*>(b.prim)), _mm_set1_epi32(int(invalid_id)));
    return unsigned(_mm_movemask_ps(_mm_cmp_ps(d4, _mm_set1_ps(limit), _CMP_LE_OQ))) &
           ~unsigned(_mm_movemask_ps(_mm_castsi128_ps(padding)));
}
// The portable nearest_child's choice without its loop of data-dependent compares: the lanes outside mask set to +inf,
// the minimum by three shuffles, the lowest lane equal to it (d2 holds no NaN: squared distances to boxes).
BOXWOOD_TARGET_AVX2 inline unsigned nearest_child(unsigned mask, const float* d2) {
    const __m256i bit = _mm256_setr_epi32(1, 2, 4, 8, 16, 32, 64, 128);
    const __m256 in = _mm256_castsi256_ps(_mm256_cmpeq_epi32(_mm256_and_si256(_mm256_set1_epi32(int(mask)), bit), bit));
    const __m256 v = _mm256_blendv_ps(_mm256_set1_ps(std::numeric_limits<float>::infinity()), _mm256_load_ps(d2), in);
    __m256 m = _mm256_min_ps(v, _mm256_permute_ps(v, 0xB1));      // pairs
    m = _mm256_min_ps(m, _mm256_permute_ps(m, 0x4E));             // quads
    m = _mm256_min_ps(m, _mm256_permute2f128_ps(m, m, 0x01));     // halves
    return unsigned(__builtin_ctz(unsigned(_mm256_movemask_ps(_mm256_cmp_ps(v, m, _CMP_EQ_OQ))) & mask));
}
BOXWOOD_TARGET_AVX2 inline unsigned may_beat(const double* estimate, const double* slack, float radius2) {
    const double r2 = double(radius2) * (1.0 + 0x1p-23);
    const __m256d e = _mm256_load_pd(estimate), s = _mm256_load_pd(slack), R = _mm256_set1_pd(r2);
    const __m256d reach = _mm256_add_pd(R, _mm256_mul_pd(s, _mm256_add_pd(_mm256_set1_pd(2.0 * std::sqrt(r2)), s)));
    return unsigned(_mm256_movemask_pd(_mm256_or_pd(_mm256_cmp_pd(e, R, _CMP_LE_OQ), _mm256_cmp_pd(e, reach, _CMP_LE_OQ))));
}
// The lanes of doubles that nearest_estimates.inl is written in: four in a ymm register, masks as vectors.
struct Doubles {
    using vd = __m256d;
    using vm = __m256d;
    BOXWOOD_TARGET_AVX2 static vd set1(double x) { return _mm256_set1_pd(x); }
    BOXWOOD_TARGET_AVX2 static vd add(vd a, vd b) { return _mm256_add_pd(a, b); }
    BOXWOOD_TARGET_AVX2 static vd sub(vd a, vd b) { return _mm256_sub_pd(a, b); }
    BOXWOOD_TARGET_AVX2 static vd mul(vd a, vd b) { return _mm256_mul_pd(a, b); }
    BOXWOOD_TARGET_AVX2 static vd div(vd a, vd b) { return _mm256_div_pd(a, b); }
    BOXWOOD_TARGET_AVX2 static vd max(vd a, vd b) { return _mm256_max_pd(a, b); }
    BOXWOOD_TARGET_AVX2 static vd sqrt(vd a) { return _mm256_sqrt_pd(a); }
    BOXWOOD_TARGET_AVX2 static vd abs(vd a) { return _mm256_and_pd(a, _mm256_castsi256_pd(_mm256_set1_epi64x(0x7FFFFFFFFFFFFFFF))); }
    BOXWOOD_TARGET_AVX2 static vm le(vd a, vd b) { return _mm256_cmp_pd(a, b, _CMP_LE_OQ); }
    BOXWOOD_TARGET_AVX2 static vm gt(vd a, vd b) { return _mm256_cmp_pd(a, b, _CMP_GT_OQ); }
    BOXWOOD_TARGET_AVX2 static vm ordered(vd a) { return _mm256_cmp_pd(a, a, _CMP_ORD_Q); }
    BOXWOOD_TARGET_AVX2 static vm both(vm a, vm b) { return _mm256_and_pd(a, b); }
    BOXWOOD_TARGET_AVX2 static vm either(vm a, vm b) { return _mm256_or_pd(a, b); }
    BOXWOOD_TARGET_AVX2 static vd blend(vm m, vd a, vd b) { return _mm256_blendv_pd(a, b, m); }  // b where m
    BOXWOOD_TARGET_AVX2 static void store(double* p, vd a) { _mm256_storeu_pd(p, a); }
};
#include "boxwood/traverse/nearest_estimates.inl"
// The estimates of a block's four triangles (nearest_estimates.inl).
BOXWOOD_TARGET_AVX2 inline void block_estimates(const TriangleBlock& b, const Point& q, double* d2, double* slack) {
    triangle_estimates([&](int k, int a) BOXWOOD_TARGET_AVX2 { return _mm256_cvtps_pd(_mm_load_ps(b.p[k][a])); }, q.d,
                       q.magnitude, d2, slack);
}
#include "boxwood/traverse/nearest_wide_kernel.inl"
#undef BOXWOOD_NEAREST_TARGET
}  // namespace nearest_avx2

// ---------------------------------------------------------------------------------------------- AVX-512
// The AVX2 kernel's node steps, with a leaf's blocks taken two at a time: the triangle boxes of both blocks
// in one ymm pass and the estimates of all eight triangles in zmm registers of doubles, block_candidates' and
// block_estimates' operations lane for lane (the same masks; the estimates within the same slack, which
// covers fused or unfused rounding). The radius is the one before the pair's first exact test for both
// blocks' box filter, and each exact test is still preceded by may_beat_one against the radius as it is then,
// so the same triangles decide the answer.
namespace nearest_avx512 {
#define BOXWOOD_NEAREST_TARGET BOXWOOD_TARGET_AVX512
#define BOXWOOD_NEAREST_PAIRS 1
struct Point : nearest_avx2::Point {
    __m512d d8[3];       // the point in double, eight lanes
    __m512d magnitude8;  // max |p[a]|
    BOXWOOD_TARGET_AVX512 explicit Point(const float q[3])
        : nearest_avx2::Point(q), d8{_mm512_set1_pd(q[0]), _mm512_set1_pd(q[1]), _mm512_set1_pd(q[2])},
          magnitude8(_mm512_set1_pd(std::max(std::fabs(double(q[0])), std::max(std::fabs(double(q[1])), std::fabs(double(q[2])))))) {}
};
using nearest_avx2::block_candidates;
using nearest_avx2::block_estimates;
using nearest_avx2::child_distances;
using nearest_avx2::may_beat;
using nearest_avx2::nearest_child;

using detail::block_pair_row;
BOXWOOD_TARGET_AVX512 inline __m256 pair_axis_distance(const TriangleBlock& a, const TriangleBlock& b, int axis, __m256 p) {
    const __m256 v0 = block_pair_row(a, b, 0, axis), v1 = block_pair_row(a, b, 1, axis), v2 = block_pair_row(a, b, 2, axis);
    const __m256 lo = _mm256_min_ps(v0, _mm256_min_ps(v1, v2)), hi = _mm256_max_ps(v0, _mm256_max_ps(v1, v2));
    return _mm256_max_ps(_mm256_max_ps(_mm256_sub_ps(lo, p), _mm256_sub_ps(p, hi)), _mm256_setzero_ps());
}
// block_candidates of a (bits 0-3) and of b (bits 4-7).
BOXWOOD_TARGET_AVX512 inline unsigned pair_candidates(const TriangleBlock& a, const TriangleBlock& b, const Point& q, float limit) {
    const __m256 dx = pair_axis_distance(a, b, 0, q.x8), dy = pair_axis_distance(a, b, 1, q.y8), dz = pair_axis_distance(a, b, 2, q.z8);
    const __m256 d8 = _mm256_add_ps(_mm256_add_ps(_mm256_mul_ps(dx, dx), _mm256_mul_ps(dy, dy)), _mm256_mul_ps(dz, dz));
    const __m256i ids = _mm256_inserti128_si256(_mm256_castsi128_si256(_mm_load_si128(reinterpret_cast<const __m128i*>(a.prim))),
                                                _mm_load_si128(reinterpret_cast<const __m128i*>(b.prim)), 1);
    const unsigned padding = _mm256_cmpeq_epi32_mask(ids, _mm256_set1_epi32(int(invalid_id)));
    return unsigned(_mm256_cmp_ps_mask(d8, _mm256_set1_ps(limit), _CMP_LE_OQ)) & ~padding & 0xFFu;
}
// may_beat over eight lanes.
BOXWOOD_TARGET_AVX512 inline unsigned pair_may_beat(const double* estimate, const double* slack, float radius2) {
    const double r2 = double(radius2) * (1.0 + 0x1p-23);
    const __m512d e = _mm512_load_pd(estimate), s = _mm512_load_pd(slack), R = _mm512_set1_pd(r2);
    const __m512d reach = _mm512_add_pd(R, _mm512_mul_pd(s, _mm512_add_pd(_mm512_set1_pd(2.0 * std::sqrt(r2)), s)));
    return unsigned(_mm512_cmp_pd_mask(e, R, _CMP_LE_OQ) | _mm512_cmp_pd_mask(e, reach, _CMP_LE_OQ));
}
// nearest_estimates.inl's lanes: eight doubles in a zmm register, masks in mask registers. (Conversions, maxima
// and square roots in their zero-masked forms with every lane kept: GCC 12's unmasked ones start from an
// undefined register and warn under -Wall.)
struct Doubles {
    using vd = __m512d;
    using vm = __mmask8;
    BOXWOOD_TARGET_AVX512 static vd set1(double x) { return _mm512_set1_pd(x); }
    BOXWOOD_TARGET_AVX512 static vd add(vd a, vd b) { return _mm512_add_pd(a, b); }
    BOXWOOD_TARGET_AVX512 static vd sub(vd a, vd b) { return _mm512_sub_pd(a, b); }
    BOXWOOD_TARGET_AVX512 static vd mul(vd a, vd b) { return _mm512_mul_pd(a, b); }
    BOXWOOD_TARGET_AVX512 static vd div(vd a, vd b) { return _mm512_div_pd(a, b); }
    BOXWOOD_TARGET_AVX512 static vd max(vd a, vd b) { return _mm512_maskz_max_pd(0xFF, a, b); }
    BOXWOOD_TARGET_AVX512 static vd sqrt(vd a) { return _mm512_maskz_sqrt_pd(0xFF, a); }
    BOXWOOD_TARGET_AVX512 static vd abs(vd a) { return _mm512_abs_pd(a); }
    BOXWOOD_TARGET_AVX512 static vm le(vd a, vd b) { return _mm512_cmp_pd_mask(a, b, _CMP_LE_OQ); }
    BOXWOOD_TARGET_AVX512 static vm gt(vd a, vd b) { return _mm512_cmp_pd_mask(a, b, _CMP_GT_OQ); }
    BOXWOOD_TARGET_AVX512 static vm ordered(vd a) { return _mm512_cmp_pd_mask(a, a, _CMP_ORD_Q); }
    static vm both(vm a, vm b) { return vm(a & b); }
    static vm either(vm a, vm b) { return vm(a | b); }
    BOXWOOD_TARGET_AVX512 static vd blend(vm m, vd a, vd b) { return _mm512_mask_blend_pd(m, a, b); }  // b where m
    BOXWOOD_TARGET_AVX512 static void store(double* p, vd a) { _mm512_storeu_pd(p, a); }
};
#include "boxwood/traverse/nearest_estimates.inl"
// block_estimates over the eight triangles of a (lanes 0-3) and b (4-7).
BOXWOOD_TARGET_AVX512 inline void pair_estimates(const TriangleBlock& ta, const TriangleBlock& tb, const Point& q, double* d2, double* slack) {
    triangle_estimates([&](int k, int a) BOXWOOD_TARGET_AVX512 { return _mm512_maskz_cvtps_pd(0xFF, block_pair_row(ta, tb, k, a)); },
                       q.d8, q.magnitude8, d2, slack);
}
#include "boxwood/traverse/nearest_wide_kernel.inl"
#undef BOXWOOD_NEAREST_PAIRS
#undef BOXWOOD_NEAREST_TARGET
}  // namespace nearest_avx512
#endif

}  // namespace detail

// Visits, nearest boxes first, the triangles of a wide mesh tree whose own boxes lie within sqrt(radius2)
// of p: leaf(block, lane) for each, which may lower radius2. `isa` forces a kernel (tests, benchmarks).
template <class Node, class Leaf>
void traverse_nearest_wide(const Node* nodes, const TriangleBlock* blocks, const Vec3<float>& p, float& radius2,
                           Leaf&& leaf, Isa isa = Isa::best) {
    static_assert(std::is_same_v<Node, WideNode<8>>, "the nearest traversal reads WideNode<8>");
    const float q[3] = {p.x, p.y, p.z};
#if BOXWOOD_X86
    switch (resolve(isa)) {
        case Isa::avx512: return detail::nearest_avx512::nearest_wide(nodes, blocks, q, radius2, leaf);
        case Isa::avx2: return detail::nearest_avx2::nearest_wide(nodes, blocks, q, radius2, leaf);
        default: break;
    }
#endif
    detail::nearest_scalar::nearest_wide(nodes, blocks, q, radius2, leaf);
}

}  // namespace boxwood
