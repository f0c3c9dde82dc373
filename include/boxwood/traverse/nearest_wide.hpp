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

// Lanes of a block holding a triangle (not padding).
inline unsigned block_lanes(const TriangleBlock& b) {
    unsigned m = 0;
    for (unsigned l = 0; l < 4; ++l) m |= unsigned(b.prim[l] != invalid_id) << l;
    return m;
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
    return m & block_lanes(b);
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
// Estimates of the four triangles' exact squared distances (the region logic of
// primitive/point_triangle.hpp in double, four lanes at once, without its error-free refinements) and a
// slack per lane bounding how far the exact test's answer can lie below the estimate; lanes whose estimate
// cannot be trusted (thin triangles, where the exact test switches to its boundary form, or NaN) get 0, so
// they are always tested. The exact test decides every result: the estimate only skips triangles that
// provably cannot beat the current radius.
//
// Error: the estimate and the exact test evaluate the same expressions on the same doubles (the float
// vertices and their differences are exact in double), differing only in rounding (fused or not, the
// exact test's recovered product errors, and here the barycentrics through a rounded reciprocal), so they
// differ by a few ulps of the terms involved. The largest
// terms are the dot products, |ab| |ap|, which divided by denom = |ab x ac|^2 give the barycentrics: with
// L the longest edge, the closest point moves by at most about 2^-50 (|p| + |a| + L + L kappa), kappa =
// |ap|^2 L^2 / denom; the slack is 2^-40 times that, a margin of 2^10.
BOXWOOD_TARGET_AVX2 inline void block_estimates(const TriangleBlock& b, const Point& q, double* d2, double* slack) {
    auto load = [&](int k, int a) BOXWOOD_TARGET_AVX2 { return _mm256_cvtps_pd(_mm_load_ps(b.p[k][a])); };
    // The helper lambdas capture by reference (nothing they use) so that they have no conversion to a plain
    // function pointer, which would lack the target attribute (-Wpsabi without -mavx).
    auto dot3 = [&](const __m256d* x, const __m256d* y) BOXWOOD_TARGET_AVX2 {
        return _mm256_add_pd(_mm256_add_pd(_mm256_mul_pd(x[0], y[0]), _mm256_mul_pd(x[1], y[1])), _mm256_mul_pd(x[2], y[2]));
    };
    const __m256d zero = _mm256_setzero_pd(), one = _mm256_set1_pd(1.0);
    __m256d A[3], ab[3], ac[3], ap[3], bp[3], cp[3], bc[3];
    for (int a = 0; a < 3; ++a) {
        A[a] = load(0, a);
        const __m256d B = load(1, a), C = load(2, a);
        ab[a] = _mm256_sub_pd(B, A[a]);
        ac[a] = _mm256_sub_pd(C, A[a]);
        bc[a] = _mm256_sub_pd(C, B);
        ap[a] = _mm256_sub_pd(q.d[a], A[a]);
        bp[a] = _mm256_sub_pd(q.d[a], B);
        cp[a] = _mm256_sub_pd(q.d[a], C);
    }
    const __m256d d1 = dot3(ab, ap), d2_ = dot3(ac, ap), d3 = dot3(ab, bp), d4 = dot3(ac, bp), d5 = dot3(ab, cp),
                  d6 = dot3(ac, cp);
    const __m256d vc = _mm256_sub_pd(_mm256_mul_pd(d1, d4), _mm256_mul_pd(d3, d2_));
    const __m256d vb = _mm256_sub_pd(_mm256_mul_pd(d5, d2_), _mm256_mul_pd(d1, d6));
    const __m256d va = _mm256_sub_pd(_mm256_mul_pd(d3, d6), _mm256_mul_pd(d5, d4));
    auto le = [&](__m256d x, __m256d y) BOXWOOD_TARGET_AVX2 { return _mm256_cmp_pd(x, y, _CMP_LE_OQ); };
    auto gt = [&](__m256d x, __m256d y) BOXWOOD_TARGET_AVX2 { return _mm256_cmp_pd(x, y, _CMP_GT_OQ); };
    auto both = [&](__m256d x, __m256d y) BOXWOOD_TARGET_AVX2 { return _mm256_and_pd(x, y); };
    // Regions in the exact test's order of priority: A, B, AB, C, AC, BC, then the face.
    const __m256d in_a = both(le(d1, zero), le(d2_, zero));
    const __m256d in_b = both(le(zero, d3), le(d4, d3));
    const __m256d ab_len = _mm256_sub_pd(d1, d3);
    const __m256d in_ab = both(both(le(vc, zero), le(zero, d1)), both(le(d3, zero), gt(ab_len, zero)));
    const __m256d in_c = both(le(zero, d6), le(d5, d6));
    const __m256d ac_len = _mm256_sub_pd(d2_, d6);
    const __m256d in_ac = both(both(le(vb, zero), le(zero, d2_)), both(le(d6, zero), gt(ac_len, zero)));
    const __m256d e1 = _mm256_sub_pd(d4, d3), e2 = _mm256_sub_pd(d5, d6), bc_len = _mm256_add_pd(e1, e2);
    const __m256d in_bc = both(both(le(va, zero), le(zero, e1)), both(le(zero, e2), gt(bc_len, zero)));
    const __m256d denom = _mm256_add_pd(_mm256_add_pd(va, vb), vc);
    // Two divisions per lane, not six: the face's barycentrics through one reciprocal, and one edge
    // parameter with its numerator and length picked by region (AB over AC over BC, the order below).
    const __m256d inv = _mm256_div_pd(one, denom);
    __m256d u = _mm256_mul_pd(vb, inv), v = _mm256_mul_pd(vc, inv);
    const __m256d edge_num = _mm256_blendv_pd(_mm256_blendv_pd(e1, d2_, in_ac), d1, in_ab);
    const __m256d edge_len = _mm256_blendv_pd(_mm256_blendv_pd(bc_len, ac_len, in_ac), ab_len, in_ab);
    const __m256d s_edge = _mm256_div_pd(edge_num, edge_len);
    u = _mm256_blendv_pd(u, _mm256_sub_pd(one, s_edge), in_bc);
    v = _mm256_blendv_pd(v, s_edge, in_bc);
    u = _mm256_blendv_pd(u, zero, in_ac);
    v = _mm256_blendv_pd(v, s_edge, in_ac);
    u = _mm256_blendv_pd(u, zero, in_c);
    v = _mm256_blendv_pd(v, one, in_c);
    u = _mm256_blendv_pd(u, s_edge, in_ab);
    v = _mm256_blendv_pd(v, zero, in_ab);
    u = _mm256_blendv_pd(u, one, in_b);
    v = _mm256_blendv_pd(v, zero, in_b);
    u = _mm256_blendv_pd(u, zero, in_a);
    v = _mm256_blendv_pd(v, zero, in_a);
    __m256d diff[3];
    for (int a = 0; a < 3; ++a)
        diff[a] = _mm256_sub_pd(q.d[a], _mm256_add_pd(_mm256_add_pd(A[a], _mm256_mul_pd(ab[a], u)), _mm256_mul_pd(ac[a], v)));
    __m256d est = dot3(diff, diff);
    // Thin triangles in the face region (where the exact test may take its boundary form) and NaN: test.
    const __m256d l2 = _mm256_max_pd(dot3(ab, ab), _mm256_max_pd(dot3(ac, ac), dot3(bc, bc)));
    const __m256d not_face = _mm256_or_pd(_mm256_or_pd(_mm256_or_pd(in_a, in_b), _mm256_or_pd(in_ab, in_c)),
                                          _mm256_or_pd(in_ac, in_bc));
    const __m256d thick = gt(denom, _mm256_mul_pd(_mm256_set1_pd(0x1p-30), _mm256_mul_pd(l2, l2)));
    const __m256d trusted = _mm256_and_pd(_mm256_or_pd(not_face, thick), _mm256_cmp_pd(est, est, _CMP_ORD_Q));
    est = _mm256_blendv_pd(zero, est, trusted);
    // The slack (see above); kappa only where denom > 0 (elsewhere the lane is tested anyway).
    const __m256d abs_mask = _mm256_castsi256_pd(_mm256_set1_epi64x(0x7FFFFFFFFFFFFFFF));
    auto amax = [&](const __m256d* x) BOXWOOD_TARGET_AVX2 {
        return _mm256_max_pd(_mm256_and_pd(x[0], abs_mask), _mm256_max_pd(_mm256_and_pd(x[1], abs_mask), _mm256_and_pd(x[2], abs_mask)));
    };
    const __m256d L = _mm256_sqrt_pd(l2);
    const __m256d kappa = _mm256_blendv_pd(zero, _mm256_mul_pd(_mm256_mul_pd(dot3(ap, ap), l2), inv), thick);
    const __m256d scale = _mm256_add_pd(_mm256_add_pd(q.magnitude, amax(A)), _mm256_mul_pd(L, _mm256_add_pd(one, kappa)));
    _mm256_storeu_pd(d2, est);
    _mm256_storeu_pd(slack, _mm256_mul_pd(_mm256_set1_pd(0x1p-40), scale));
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

// Row (vertex k, axis a) of two blocks: lanes 0-3 from `a`, 4-7 from `b`.
BOXWOOD_TARGET_AVX512 inline __m256 pair_row(const TriangleBlock& a, const TriangleBlock& b, int k, int axis) {
    return _mm256_insertf128_ps(_mm256_castps128_ps256(_mm_load_ps(a.p[k][axis])), _mm_load_ps(b.p[k][axis]), 1);
}
BOXWOOD_TARGET_AVX512 inline __m256 pair_axis_distance(const TriangleBlock& a, const TriangleBlock& b, int axis, __m256 p) {
    const __m256 v0 = pair_row(a, b, 0, axis), v1 = pair_row(a, b, 1, axis), v2 = pair_row(a, b, 2, axis);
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
// block_estimates (see there: the expressions, the regions' order, the trusted lanes and the slack) over the
// eight triangles of a and b.
BOXWOOD_TARGET_AVX512 inline void pair_estimates(const TriangleBlock& ta, const TriangleBlock& tb, const Point& q, double* d2, double* slack) {
    // (Conversions, maxima and square roots in their zero-masked forms with every lane kept: GCC 12's unmasked
    // ones start from an undefined register and warn under -Wall.)
    auto load = [&](int k, int a) BOXWOOD_TARGET_AVX512 { return _mm512_maskz_cvtps_pd(0xFF, pair_row(ta, tb, k, a)); };
    auto dot3 = [&](const __m512d* x, const __m512d* y) BOXWOOD_TARGET_AVX512 {
        return _mm512_add_pd(_mm512_add_pd(_mm512_mul_pd(x[0], y[0]), _mm512_mul_pd(x[1], y[1])), _mm512_mul_pd(x[2], y[2]));
    };
    const __m512d zero = _mm512_setzero_pd(), one = _mm512_set1_pd(1.0);
    __m512d A[3], ab[3], ac[3], ap[3], bp[3], cp[3], bc[3];
    for (int a = 0; a < 3; ++a) {
        A[a] = load(0, a);
        const __m512d B = load(1, a), C = load(2, a);
        ab[a] = _mm512_sub_pd(B, A[a]);
        ac[a] = _mm512_sub_pd(C, A[a]);
        bc[a] = _mm512_sub_pd(C, B);
        ap[a] = _mm512_sub_pd(q.d8[a], A[a]);
        bp[a] = _mm512_sub_pd(q.d8[a], B);
        cp[a] = _mm512_sub_pd(q.d8[a], C);
    }
    const __m512d d1 = dot3(ab, ap), d2_ = dot3(ac, ap), d3 = dot3(ab, bp), d4 = dot3(ac, bp), d5 = dot3(ab, cp),
                  d6 = dot3(ac, cp);
    const __m512d vc = _mm512_sub_pd(_mm512_mul_pd(d1, d4), _mm512_mul_pd(d3, d2_));
    const __m512d vb = _mm512_sub_pd(_mm512_mul_pd(d5, d2_), _mm512_mul_pd(d1, d6));
    const __m512d va = _mm512_sub_pd(_mm512_mul_pd(d3, d6), _mm512_mul_pd(d5, d4));
    auto le = [&](__m512d x, __m512d y) BOXWOOD_TARGET_AVX512 { return _mm512_cmp_pd_mask(x, y, _CMP_LE_OQ); };
    auto gt = [&](__m512d x, __m512d y) BOXWOOD_TARGET_AVX512 { return _mm512_cmp_pd_mask(x, y, _CMP_GT_OQ); };
    // Regions in the exact test's order of priority: A, B, AB, C, AC, BC, then the face.
    const __mmask8 in_a = le(d1, zero) & le(d2_, zero);
    const __mmask8 in_b = le(zero, d3) & le(d4, d3);
    const __m512d ab_len = _mm512_sub_pd(d1, d3);
    const __mmask8 in_ab = le(vc, zero) & le(zero, d1) & le(d3, zero) & gt(ab_len, zero);
    const __mmask8 in_c = le(zero, d6) & le(d5, d6);
    const __m512d ac_len = _mm512_sub_pd(d2_, d6);
    const __mmask8 in_ac = le(vb, zero) & le(zero, d2_) & le(d6, zero) & gt(ac_len, zero);
    const __m512d e1 = _mm512_sub_pd(d4, d3), e2 = _mm512_sub_pd(d5, d6), bc_len = _mm512_add_pd(e1, e2);
    const __mmask8 in_bc = le(va, zero) & le(zero, e1) & le(zero, e2) & gt(bc_len, zero);
    const __m512d denom = _mm512_add_pd(_mm512_add_pd(va, vb), vc);
    const __m512d inv = _mm512_div_pd(one, denom);
    __m512d u = _mm512_mul_pd(vb, inv), v = _mm512_mul_pd(vc, inv);
    const __m512d edge_num = _mm512_mask_blend_pd(in_ab, _mm512_mask_blend_pd(in_ac, e1, d2_), d1);
    const __m512d edge_len = _mm512_mask_blend_pd(in_ab, _mm512_mask_blend_pd(in_ac, bc_len, ac_len), ab_len);
    const __m512d s_edge = _mm512_div_pd(edge_num, edge_len);
    u = _mm512_mask_blend_pd(in_bc, u, _mm512_sub_pd(one, s_edge));
    v = _mm512_mask_blend_pd(in_bc, v, s_edge);
    u = _mm512_mask_blend_pd(in_ac, u, zero);
    v = _mm512_mask_blend_pd(in_ac, v, s_edge);
    u = _mm512_mask_blend_pd(in_c, u, zero);
    v = _mm512_mask_blend_pd(in_c, v, one);
    u = _mm512_mask_blend_pd(in_ab, u, s_edge);
    v = _mm512_mask_blend_pd(in_ab, v, zero);
    u = _mm512_mask_blend_pd(in_b, u, one);
    v = _mm512_mask_blend_pd(in_b, v, zero);
    u = _mm512_mask_blend_pd(in_a, u, zero);
    v = _mm512_mask_blend_pd(in_a, v, zero);
    __m512d diff[3];
    for (int a = 0; a < 3; ++a)
        diff[a] = _mm512_sub_pd(q.d8[a], _mm512_add_pd(_mm512_add_pd(A[a], _mm512_mul_pd(ab[a], u)), _mm512_mul_pd(ac[a], v)));
    __m512d est = dot3(diff, diff);
    // Thin triangles in the face region (where the exact test may take its boundary form) and NaN: test.
    const __m512d l2 = _mm512_maskz_max_pd(0xFF, dot3(ab, ab), _mm512_maskz_max_pd(0xFF, dot3(ac, ac), dot3(bc, bc)));
    const __mmask8 not_face = in_a | in_b | in_ab | in_c | in_ac | in_bc;
    const __mmask8 thick = gt(denom, _mm512_mul_pd(_mm512_set1_pd(0x1p-30), _mm512_mul_pd(l2, l2)));
    const __mmask8 trusted = (not_face | thick) & _mm512_cmp_pd_mask(est, est, _CMP_ORD_Q);
    est = _mm512_mask_blend_pd(trusted, zero, est);
    auto amax = [&](const __m512d* x) BOXWOOD_TARGET_AVX512 {
        return _mm512_maskz_max_pd(0xFF, _mm512_abs_pd(x[0]), _mm512_maskz_max_pd(0xFF, _mm512_abs_pd(x[1]), _mm512_abs_pd(x[2])));
    };
    const __m512d L = _mm512_maskz_sqrt_pd(0xFF, l2);
    const __m512d kappa = _mm512_mask_blend_pd(thick, zero, _mm512_mul_pd(_mm512_mul_pd(dot3(ap, ap), l2), inv));
    const __m512d scale = _mm512_add_pd(_mm512_add_pd(q.magnitude8, amax(A)), _mm512_mul_pd(L, _mm512_add_pd(one, kappa)));
    _mm512_store_pd(d2, est);
    _mm512_store_pd(slack, _mm512_mul_pd(_mm512_set1_pd(0x1p-40), scale));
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
