#pragma once
// Triangles in blocks of four, structure of arrays, intersected together with the watertight test of
// primitive/triangle.hpp.
//
// Same test, same results: the SIMD kernel performs the scalar test's operations in the same order and
// precision (shear in float, edge functions in double from exact float products, det = (U + V) + W,
// t = (U az + V bz + W cz) / det in double), so hit/miss, (u, v) and t agree with intersect_triangle bit
// for bit. The one thing the scalar code leaves to the compiler is whether the float shear a[kx] - sx a[kz]
// is fused into one fma: GCC and Clang fuse it whenever FMA instructions are enabled (-mfma, -march=...),
// so the kernel fuses it exactly when __FMA__ is defined for the including translation unit and otherwise
// keeps the product rounded (an empty asm stops the compiler from fusing inside the FMA-enabled kernel).
// Under -ffp-contract=off with -mfma the two may then differ in the last bit of the shear (a rounding-level
// difference on rays that graze an edge; still watertight, since each vertex is sheared one way only).
// The same holds for the double sum that gives t (see t_numerator), which matters where cancellation is
// strong (rays starting on the surface).
//
// Padding lanes (a leaf whose size is not a multiple of four) hold copies of a point, (p, p, p), whose edge
// functions are all exactly zero, so det == 0 and the lane never hits; their prim is invalid_id.
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <span>

#include "boxwood/math/ray.hpp"
#include "boxwood/primitive/triangle.hpp"
#include "boxwood/simd/cpu.hpp"

#if BOXWOOD_X86
#include <immintrin.h>
#endif

namespace boxwood {

struct alignas(16) TriangleBlock {
    static constexpr std::size_t lanes = 4;
    float p[3][3][lanes];  // p[vertex][axis][lane]
    std::uint32_t prim[lanes];  // the caller's triangle index, or invalid_id for a padding lane

    [[nodiscard]] Triangle<float> triangle(std::size_t lane) const {
        auto vertex = [&](std::size_t k) { return Vec3<float>{p[k][0][lane], p[k][1][lane], p[k][2][lane]}; };
        return {vertex(0), vertex(1), vertex(2)};
    }
    void set(std::size_t lane, const Triangle<float>& tri, std::uint32_t id) {
        set_points(lane, tri);
        prim[lane] = id;
    }
    // The lane's vertices only (a refit: the ids stay, and other threads may be reading them).
    void set_points(std::size_t lane, const Triangle<float>& tri) {
        const Vec3<float>* v[3] = {&tri.p0, &tri.p1, &tri.p2};
        for (std::size_t k = 0; k < 3; ++k)
            for (std::size_t a = 0; a < 3; ++a) p[k][a][lane] = (*v[k])[a];
    }
    // Bit l set where lane l holds a triangle (not padding).
    [[nodiscard]] unsigned lane_mask() const {
        unsigned m = 0;
        for (unsigned l = 0; l < lanes; ++l) m |= unsigned(prim[l] != invalid_id) << l;
        return m;
    }
    [[nodiscard]] std::uint32_t count() const {
        std::uint32_t n = 0;
        for (std::uint32_t id : prim) n += id != invalid_id;
        return n;
    }
};

static_assert(sizeof(TriangleBlock) == 160, "a block of four triangles is 160 bytes");

// Packs tris into blocks: ceil(size / 4) of them, padding lanes repeating tris[0].p0 as a point.
inline void pack_triangle_blocks(std::span<const Triangle<float>> tris, std::span<const std::uint32_t> ids,
                                 TriangleBlock* out) {
    const std::size_t n = tris.size();
    for (std::size_t b = 0; b * TriangleBlock::lanes < n; ++b)
        for (std::size_t l = 0; l < TriangleBlock::lanes; ++l) {
            const std::size_t i = b * TriangleBlock::lanes + l;
            if (i < n) out[b].set(l, tris[i], ids[i]);
            else out[b].set(l, {tris[0].p0, tris[0].p0, tris[0].p0}, invalid_id);
        }
}

namespace detail {
// The lane of `mask` (not 0) with the least t, the lowest lane among equal t (so ties go to the earlier
// triangle, as in the scalar leaf loop).
[[nodiscard]] inline unsigned nearest_lane(unsigned mask, const float* t) {
    unsigned best = unsigned(__builtin_ctz(mask));
    for (unsigned m = mask & (mask - 1); m; m &= m - 1) {
        const unsigned l = unsigned(__builtin_ctz(m));
        if (t[l] < t[best]) best = l;
    }
    return best;
}
}  // namespace detail

// The lanes of a block that the ray hits within (tmin, tmax): bit l of the result for lane l, with t, u, v.
struct BlockHits {
    unsigned mask = 0;
    float t[TriangleBlock::lanes], u[TriangleBlock::lanes], v[TriangleBlock::lanes];

    // The nearest hit lane (detail::nearest_lane). Requires mask != 0.
    [[nodiscard]] unsigned nearest() const { return detail::nearest_lane(mask, t); }
};

// The hits of two consecutive blocks of a leaf tested at once: lanes 0-3 the first block's, 4-7 the second's.
// nearest() takes the lowest lane among equal t, so ties go to the earlier triangle, as testing the two blocks
// one after the other does (the second's hits must then be strictly nearer than the first's).
struct BlockPairHits {
    unsigned mask = 0;
    float t[2 * TriangleBlock::lanes], u[2 * TriangleBlock::lanes], v[2 * TriangleBlock::lanes];
    [[nodiscard]] unsigned nearest() const { return detail::nearest_lane(mask, t); }
};

// Reference kernel: the scalar test lane by lane.
[[nodiscard]] inline BlockHits intersect_block_scalar(const WatertightRay<float>& r, const TriangleBlock& block,
                                                      float tmin, float tmax) {
    BlockHits h;
    for (unsigned l = 0; l < TriangleBlock::lanes; ++l) {
        TriangleHit<float> th;
        if (intersect_triangle(r, block.triangle(l), tmin, tmax, th)) {
            h.mask |= 1u << l;
            h.t[l] = th.t;
            h.u[l] = th.u;
            h.v[l] = th.v;
        }
    }
    return h;
}

#if BOXWOOD_X86
namespace detail {
// a - s * b in float, fused or not as the scalar test is (see the header comment), on four lanes (__m128)
// or eight (__m256: a pair of blocks).
template <class V>
BOXWOOD_TARGET_AVX2 inline V shear(V a, V s, V b) {
    static_assert(sizeof(V) == 16 || sizeof(V) == 32);
#ifdef __FMA__
    if constexpr (sizeof(V) == 16) return _mm_fnmadd_ps(s, b, a);
    else return _mm256_fnmadd_ps(s, b, a);
#else
    V p = s * b;  // GCC's vector operators: a plain multiply, kept apart from the subtraction below
    asm("" : "+x"(p));
    return a - p;
#endif
}

// U az + V bz + W cz as the scalar test computes it: with FMA enabled, GCC fuses that expression into
// fma(W, cz, fma(U, az, V bz)) (checked on 4 * 10^5 hits starting on the surface, where cancellation makes
// every rounding show); without, three rounded products summed left to right.
BOXWOOD_TARGET_AVX2 inline __m256d t_numerator(__m256d U, __m256d V, __m256d W, __m256d az, __m256d bz, __m256d cz) {
#ifdef __FMA__
    return _mm256_fmadd_pd(W, cz, _mm256_fmadd_pd(U, az, _mm256_mul_pd(V, bz)));
#else
    __m256d p = _mm256_mul_pd(U, az), q = _mm256_mul_pd(V, bz), r = _mm256_mul_pd(W, cz);
    asm("" : "+x"(p), "+x"(q), "+x"(r));
    return _mm256_add_pd(_mm256_add_pd(p, q), r);
#endif
}

// Per-ray broadcasts for the block kernel, made once per ray.
struct BlockRay {
    int kx, ky, kz;
    float ox, oy, oz, sx, sy, sz;
    BlockRay() = default;
    explicit BlockRay(const WatertightRay<float>& r)
        : kx(r.kx), ky(r.ky), kz(r.kz), ox(r.org[std::size_t(r.kx)]), oy(r.org[std::size_t(r.ky)]),
          oz(r.org[std::size_t(r.kz)]), sx(r.sx), sy(r.sy), sz(r.sz) {}
    // BlockRay(WatertightRay<float>(ray)), the same values, straight from the ray: the axes chosen by the same
    // comparisons, then the components read by index from local copies. WatertightRay's integer selects (about
    // 90 instructions, branch-free for the scalar kernels) are most of a diffuse ray's set-up, and the single-ray
    // kernels need none of them: their first use of the frame is at a leaf, many nodes after the set-up.
    [[gnu::always_inline]] explicit BlockRay(const Ray<float>& ray) {
        const float d[3] = {ray.dir.x, ray.dir.y, ray.dir.z}, o[3] = {ray.org.x, ray.org.y, ray.org.z};
        const float ax = std::fabs(d[0]), ay = std::fabs(d[1]), az = std::fabs(d[2]);
        kz = FrameAxes::largest(ax >= ay, ax >= az, ay >= az);
        const float dz = d[kz];
        const FrameAxes f = FrameAxes::of(kz, dz < 0.0f);
        kx = f.kx, ky = f.ky;
        ox = o[kx], oy = o[ky], oz = o[kz];
        sx = d[kx] / dz;
        sy = d[ky] / dz;
        sz = 1.0f / dz;
    }
};
}  // namespace detail

// The four lanes at once: float shear in SSE, edge functions and t in AVX double.
[[gnu::always_inline]] BOXWOOD_TARGET_AVX2 inline unsigned intersect_block_avx2(const detail::BlockRay& r, const TriangleBlock& block,
                                                         float tmin, float tmax, __m128& t_out, __m128& u_out,
                                                         __m128& v_out) {
    const __m128 ox = _mm_set1_ps(r.ox), oy = _mm_set1_ps(r.oy), oz = _mm_set1_ps(r.oz);
    const __m128 sx = _mm_set1_ps(r.sx), sy = _mm_set1_ps(r.sy);
    __m256d X[3], Y[3], Z[3];
    for (int k = 0; k < 3; ++k) {
        const __m128 dx = _mm_sub_ps(_mm_load_ps(block.p[k][r.kx]), ox);
        const __m128 dy = _mm_sub_ps(_mm_load_ps(block.p[k][r.ky]), oy);
        const __m128 dz = _mm_sub_ps(_mm_load_ps(block.p[k][r.kz]), oz);
        X[k] = _mm256_cvtps_pd(detail::shear(dx, sx, dz));
        Y[k] = _mm256_cvtps_pd(detail::shear(dy, sy, dz));
        Z[k] = _mm256_cvtps_pd(dz);
    }
    // Products of floats are exact in double, so a plain difference is the correctly rounded edge function.
    const __m256d U = _mm256_sub_pd(_mm256_mul_pd(X[2], Y[1]), _mm256_mul_pd(Y[2], X[1]));
    const __m256d V = _mm256_sub_pd(_mm256_mul_pd(X[0], Y[2]), _mm256_mul_pd(Y[0], X[2]));
    const __m256d W = _mm256_sub_pd(_mm256_mul_pd(X[1], Y[0]), _mm256_mul_pd(Y[1], X[0]));
    const __m256d zero = _mm256_setzero_pd();
    const __m256d any_neg = _mm256_or_pd(_mm256_or_pd(_mm256_cmp_pd(U, zero, _CMP_LT_OQ), _mm256_cmp_pd(V, zero, _CMP_LT_OQ)),
                                         _mm256_cmp_pd(W, zero, _CMP_LT_OQ));
    const __m256d any_pos = _mm256_or_pd(_mm256_or_pd(_mm256_cmp_pd(U, zero, _CMP_GT_OQ), _mm256_cmp_pd(V, zero, _CMP_GT_OQ)),
                                         _mm256_cmp_pd(W, zero, _CMP_GT_OQ));
    const __m256d det = _mm256_add_pd(_mm256_add_pd(U, V), W);
    const unsigned inside = unsigned(_mm256_movemask_pd(_mm256_and_pd(any_neg, any_pos))) ^ 0xFu;
    const unsigned nonzero = unsigned(_mm256_movemask_pd(_mm256_cmp_pd(det, zero, _CMP_NEQ_UQ)));
    unsigned mask = inside & nonzero;
    if (!mask) return 0;
    const __m256d szd = _mm256_set1_pd(double(r.sz));
    const __m256d az = _mm256_mul_pd(szd, Z[0]), bz = _mm256_mul_pd(szd, Z[1]), cz = _mm256_mul_pd(szd, Z[2]);
    const __m256d inv_det = _mm256_div_pd(_mm256_set1_pd(1.0), det);
    const __m256d num = detail::t_numerator(U, V, W, az, bz, cz);
    const __m128 t = _mm256_cvtpd_ps(_mm256_mul_pd(num, inv_det));
    const __m128 in_range = _mm_and_ps(_mm_cmp_ps(t, _mm_set1_ps(tmin), _CMP_GT_OQ), _mm_cmp_ps(t, _mm_set1_ps(tmax), _CMP_LT_OQ));
    mask &= unsigned(_mm_movemask_ps(in_range));
    t_out = t;
    u_out = _mm256_cvtpd_ps(_mm256_mul_pd(V, inv_det));
    v_out = _mm256_cvtpd_ps(_mm256_mul_pd(W, inv_det));
    return mask;
}

namespace detail {
// Row (vertex k, axis) of two blocks in one ymm register: lanes 0-3 from a, 4-7 from b (the pair kernels' load:
// rays here, closest points in traverse/nearest_wide.hpp, winding numbers in query/winding.hpp).
[[gnu::always_inline]] BOXWOOD_TARGET_AVX512 inline __m256 block_pair_row(const TriangleBlock& a, const TriangleBlock& b,
                                                                         int k, int axis) {
    return _mm256_insertf128_ps(_mm256_castps128_ps256(_mm_load_ps(a.p[k][axis])), _mm_load_ps(b.p[k][axis]), 1);
}
}  // namespace detail

// Two blocks at once, eight lanes (a's in 0-3, b's in 4-7): intersect_block_avx2's operations lane for lane on
// twice the width (float shear in ymm, edge functions and t in zmm doubles), so each lane's mask bit, t, u and
// v are that test's bits. (The conversions are the zero-masked forms with every lane kept: GCC 12's unmasked
// ones start from an undefined register and warn under -Wall.)
[[gnu::always_inline]] BOXWOOD_TARGET_AVX512 inline unsigned intersect_block_pair_avx512(
    const detail::BlockRay& r, const TriangleBlock& a, const TriangleBlock& b, float tmin, float tmax, __m256& t_out,
    __m256& u_out, __m256& v_out) {
    const __m256 ox = _mm256_set1_ps(r.ox), oy = _mm256_set1_ps(r.oy), oz = _mm256_set1_ps(r.oz);
    const __m256 sx = _mm256_set1_ps(r.sx), sy = _mm256_set1_ps(r.sy);
    auto both = [&](int k, int axis) BOXWOOD_TARGET_AVX512 { return detail::block_pair_row(a, b, k, axis); };
    __m512d X[3], Y[3], Z[3];
    for (int k = 0; k < 3; ++k) {
        const __m256 dx = _mm256_sub_ps(both(k, r.kx), ox);
        const __m256 dy = _mm256_sub_ps(both(k, r.ky), oy);
        const __m256 dz = _mm256_sub_ps(both(k, r.kz), oz);
        X[k] = _mm512_maskz_cvtps_pd(0xFF, detail::shear(dx, sx, dz));
        Y[k] = _mm512_maskz_cvtps_pd(0xFF, detail::shear(dy, sy, dz));
        Z[k] = _mm512_maskz_cvtps_pd(0xFF, dz);
    }
    const __m512d U = _mm512_sub_pd(_mm512_mul_pd(X[2], Y[1]), _mm512_mul_pd(Y[2], X[1]));
    const __m512d V = _mm512_sub_pd(_mm512_mul_pd(X[0], Y[2]), _mm512_mul_pd(Y[0], X[2]));
    const __m512d W = _mm512_sub_pd(_mm512_mul_pd(X[1], Y[0]), _mm512_mul_pd(Y[1], X[0]));
    const __m512d zero = _mm512_setzero_pd();
    const unsigned any_neg = unsigned(_mm512_cmp_pd_mask(U, zero, _CMP_LT_OQ) | _mm512_cmp_pd_mask(V, zero, _CMP_LT_OQ) |
                                      _mm512_cmp_pd_mask(W, zero, _CMP_LT_OQ));
    const unsigned any_pos = unsigned(_mm512_cmp_pd_mask(U, zero, _CMP_GT_OQ) | _mm512_cmp_pd_mask(V, zero, _CMP_GT_OQ) |
                                      _mm512_cmp_pd_mask(W, zero, _CMP_GT_OQ));
    const __m512d det = _mm512_add_pd(_mm512_add_pd(U, V), W);
    const unsigned inside = (any_neg & any_pos) ^ 0xFFu;
    const unsigned nonzero = unsigned(_mm512_cmp_pd_mask(det, zero, _CMP_NEQ_UQ));
    unsigned mask = inside & nonzero;
    if (!mask) return 0;
    const __m512d szd = _mm512_set1_pd(double(r.sz));
    const __m512d az = _mm512_mul_pd(szd, Z[0]), bz = _mm512_mul_pd(szd, Z[1]), cz = _mm512_mul_pd(szd, Z[2]);
    const __m512d inv_det = _mm512_div_pd(_mm512_set1_pd(1.0), det);
#ifdef __FMA__
    const __m512d num = _mm512_fmadd_pd(W, cz, _mm512_fmadd_pd(U, az, _mm512_mul_pd(V, bz)));
#else
    __m512d p = _mm512_mul_pd(U, az), q = _mm512_mul_pd(V, bz), rr = _mm512_mul_pd(W, cz);
    asm("" : "+v"(p), "+v"(q), "+v"(rr));
    const __m512d num = _mm512_add_pd(_mm512_add_pd(p, q), rr);
#endif
    const __m256 t = _mm512_maskz_cvtpd_ps(0xFF, _mm512_mul_pd(num, inv_det));
    mask &= unsigned(_mm256_cmp_ps_mask(t, _mm256_set1_ps(tmin), _CMP_GT_OQ) & _mm256_cmp_ps_mask(t, _mm256_set1_ps(tmax), _CMP_LT_OQ));
    t_out = t;
    u_out = _mm512_maskz_cvtpd_ps(0xFF, _mm512_mul_pd(V, inv_det));
    v_out = _mm512_maskz_cvtpd_ps(0xFF, _mm512_mul_pd(W, inv_det));
    return mask;
}
#endif

}  // namespace boxwood
