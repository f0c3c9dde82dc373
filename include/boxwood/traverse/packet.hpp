#pragma once
// Packets of eight coherent rays through the 8-wide BVH (WideNode<8> over triangle blocks): one interval
// test of the whole packet against all eight children of a node, so a node is fetched and tested once for
// eight rays instead of eight times.
//
// The test is interval arithmetic over the packet, after Wald, Boulos and Shirley, "Ray Tracing Deformable
// Scenes Using Dynamic Bounding Volume Hierarchies" (ACM TOG 26(1), 2007) and Reshetov, Soupikov and Hurley,
// "Multi-Level Ray Tracing Algorithm" (SIGGRAPH 2005): with every ray in the same octant, the slab distance
// t = fl(fl(b - o) * inv) is monotone in o and in inv (rounding is monotone), so the smallest entry distance
// of any ray is bounded below by the corner products at the packet's extreme origin and its reciprocal
// directions' range, and the largest exit distance above. A child is entered when that lower bound is at most
// the upper bound (widened as traverse/ray_single.hpp widens it, against the largest tmax still live): it is
// entered whenever any ray of the packet would enter it alone, so no ray misses a triangle it would hit.
// At a leaf each ray is first tested against the leaf's box exactly as the single-ray kernel tests it, and
// the rays that enter run the single-ray block test (primitive/triangle_block.hpp) on the leaf's blocks, so
// every ray's t, (u, v) and hit/miss are the single-ray kernel's, bit for bit (its prim too, except between
// exact ties of t, where the order of visits picks one).
//
// A packet pays off only while its rays stay together: make_packet accepts eight rays only when they share
// an octant, no direction has a zero component, the directions lie within packet_max_spread of each other
// (normalised, per component) and the origins within a caller-given distance (the batch entry points use a
// 64th of the scene's extent). Anything else (diffuse bounces, random rays) goes down the single-ray path.
// AVX2 only; the batch entry points (mesh_bvh.hpp, wide_mesh_bvh.hpp) fall back to single rays elsewhere.
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <type_traits>

#include "boxwood/build/config.hpp"
#include "boxwood/math/ray.hpp"
#include "boxwood/math/ray_box.hpp"
#include "boxwood/node/wide.hpp"
#include "boxwood/primitive/triangle_block.hpp"
#include "boxwood/simd/cpu.hpp"
#include "boxwood/traverse/wide.hpp"

#if BOXWOOD_X86
#include <immintrin.h>
#endif

namespace boxwood {

inline constexpr std::size_t packet_width = 8;
// The largest difference, per component, between two rays' normalised directions in one packet: about 1.7
// degrees. Camera rays of neighbouring pixels differ by a small fraction of that.
inline constexpr float packet_max_spread = 0.03f;

// What a hybrid walk did: the inner nodes it visited together, the rays active at them in all (rays / nodes:
// how many rays shared each node fetch), and the node visits of the rays it handed to the single-ray kernel.
struct HybridStats {
    std::size_t nodes = 0, rays = 0;
    std::size_t alone = 0;  // the nodes (and leaves) the rays handed over visited alone
    // Whether at least `part` of all node visits were shared ones (rays against rays + alone).
    [[nodiscard]] bool shared_at_least(double part) const { return double(rays) >= part * double(rays + alone); }
};

// Eight rays as the packet kernels read them: per-ray slab and watertight data in lanes (lane k = ray k), and
// the packet's intervals.
struct RayPacket {
    alignas(32) float org[3][packet_width];  // origin and reciprocal direction per axis (RayBoxPrecomputed's)
    alignas(32) float inv[3][packet_width];
    alignas(32) float tmin[packet_width];
    alignas(32) float tmax[packet_width];
    // WatertightRay's per ray: the axis permutation, the origin in that order, the shear.
    int kx[packet_width], ky[packet_width], kz[packet_width];
    alignas(32) float sx[packet_width];
    alignas(32) float sy[packet_width];
    alignas(32) float sz[packet_width];
    // The packet's interval data, per axis: the origin component bounding the near planes from below
    // (largest origin for a positive direction, smallest for a negative one), the one bounding the far planes
    // from above, and the range of the reciprocal directions (one sign throughout).
    float org_near[3], org_far[3], inv_lo[3], inv_hi[3];
    int near_row[3], far_row[3];
    float tmin_lo;
};

static_assert(sizeof(Ray<float>) == 8 * sizeof(float), "a ray is eight floats: org, tmin, dir, tmax");

#if BOXWOOD_X86
namespace detail {
BOXWOOD_TARGET_AVX2 inline float hmin(__m256 v) {
    __m128 m = _mm_min_ps(_mm256_castps256_ps128(v), _mm256_extractf128_ps(v, 1));
    m = _mm_min_ps(m, _mm_movehl_ps(m, m));
    return _mm_cvtss_f32(_mm_min_ss(m, _mm_movehdup_ps(m)));
}
BOXWOOD_TARGET_AVX2 inline float hmax(__m256 v) {
    __m128 m = _mm_max_ps(_mm256_castps256_ps128(v), _mm256_extractf128_ps(v, 1));
    m = _mm_max_ps(m, _mm_movehl_ps(m, m));
    return _mm_cvtss_f32(_mm_max_ss(m, _mm_movehdup_ps(m)));
}

// rays[0..8) as eight vectors of their fields: r[0..2] origin, r[3] tmin, r[4..6] direction, r[7] tmax.
BOXWOOD_TARGET_AVX2 inline void transpose_rays(const Ray<float>* rays, __m256 r[8]) {
    const float* f = &rays[0].org.x;
    __m256 a[8], b[8];
    for (int k = 0; k < 8; ++k) a[k] = _mm256_loadu_ps(f + 8 * k);
    for (int k = 0; k < 8; k += 2) {
        b[k] = _mm256_unpacklo_ps(a[k], a[k + 1]);
        b[k + 1] = _mm256_unpackhi_ps(a[k], a[k + 1]);
    }
    for (int k = 0; k < 8; k += 4) {
        a[k] = _mm256_shuffle_ps(b[k], b[k + 2], 0x44);
        a[k + 1] = _mm256_shuffle_ps(b[k], b[k + 2], 0xEE);
        a[k + 2] = _mm256_shuffle_ps(b[k + 1], b[k + 3], 0x44);
        a[k + 3] = _mm256_shuffle_ps(b[k + 1], b[k + 3], 0xEE);
    }
    for (int k = 0; k < 4; ++k) {
        r[k] = _mm256_permute2f128_ps(a[k], a[k + 4], 0x20);
        r[k + 4] = _mm256_permute2f128_ps(a[k], a[k + 4], 0x31);
    }
}

// Lane by lane: if0 where z0 (kz = 0), else if1 where z1 (kz = 1), else if2.
BOXWOOD_TARGET_AVX2 inline __m256 pick_axis(__m256 z0, __m256 z1, __m256 if2, __m256 if1, __m256 if0) {
    return _mm256_blendv_ps(_mm256_blendv_ps(if2, if1, z1), if0, z0);
}

// The reciprocal directions of eight rays given as vectors of their fields (transpose_rays' r: the same
// divisions as RayBoxPrecomputed and WideRay), and whether all eight rays are ones the lane kernels take:
// finite origins and directions (x - x is 0 only for finite x), no zero (or subnormal-small) direction
// component (its reciprocal is infinite), tmin and tmax not NaN.
[[gnu::always_inline]] BOXWOOD_TARGET_AVX2 inline bool lane_rays_ok(const __m256* r, __m256 inv[3]) {
    const __m256 zero = _mm256_setzero_ps(), one = _mm256_set1_ps(1.0f);
    __m256 ok = _mm256_and_ps(_mm256_cmp_ps(r[3], r[3], _CMP_ORD_Q), _mm256_cmp_ps(r[7], r[7], _CMP_ORD_Q));
    for (int a = 0; a < 3; ++a) {
        inv[a] = _mm256_div_ps(one, r[4 + a]);
        ok = _mm256_and_ps(ok, _mm256_cmp_ps(_mm256_sub_ps(r[a], r[a]), zero, _CMP_EQ_OQ));
        ok = _mm256_and_ps(ok, _mm256_cmp_ps(_mm256_sub_ps(r[4 + a], r[4 + a]), zero, _CMP_EQ_OQ));
        ok = _mm256_and_ps(ok, _mm256_cmp_ps(_mm256_sub_ps(inv[a], inv[a]), zero, _CMP_EQ_OQ));
    }
    return _mm256_movemask_ps(ok) == 0xFF;
}

// The packet of eight rays given as vectors of their fields (transpose_rays' r), or false. First the cheap
// refusal that incoherent rays meet: the directions' signs differ.
[[gnu::always_inline]] BOXWOOD_TARGET_AVX2 inline bool packet_from_fields(const __m256* r, float max_origin_spread,
                                                                         RayPacket& p) {
    for (int a = 0; a < 3; ++a) {
        const int neg = _mm256_movemask_ps(r[4 + a]);
        if (neg != 0 && neg != 0xFF) return false;
    }
    const __m256 zero = _mm256_setzero_ps();
    const __m256 one = _mm256_set1_ps(1.0f);
    __m256 inv[3];
    if (!lane_rays_ok(r, inv)) return false;
    const __m256 len2 = _mm256_fmadd_ps(r[4], r[4], _mm256_fmadd_ps(r[5], r[5], _mm256_mul_ps(r[6], r[6])));
    const __m256 rlen = _mm256_div_ps(one, _mm256_sqrt_ps(len2));
    for (int a = 0; a < 3; ++a) {
        const int neg = _mm256_movemask_ps(inv[a]);
        if (neg != 0 && neg != 0xFF) return false;  // the rays do not share an octant
        const __m256 n = _mm256_mul_ps(r[4 + a], rlen);
        if (!(hmax(n) - hmin(n) <= packet_max_spread)) return false;
        const float olo = hmin(r[a]), ohi = hmax(r[a]);
        if (!(ohi - olo <= max_origin_spread)) return false;
        p.org_near[a] = neg ? olo : ohi;
        p.org_far[a] = neg ? ohi : olo;
        p.inv_lo[a] = hmin(inv[a]);
        p.inv_hi[a] = hmax(inv[a]);
        p.near_row[a] = a + 3 * (neg != 0);
        p.far_row[a] = a + 3 * (neg == 0);
        _mm256_store_ps(p.org[a], r[a]);
        _mm256_store_ps(p.inv[a], inv[a]);
    }
    p.tmin_lo = hmin(r[3]);
    _mm256_store_ps(p.tmin, r[3]);
    _mm256_store_ps(p.tmax, r[7]);
    // WatertightRay's permutation and shear in lanes: kz the largest |d| (largest_axis's ties: x, then y),
    // kx and ky the next two (swapped when d[kz] < 0), and the same divisions (so the same bits: sz = 1 / d[kz]).
    const __m256 sign = _mm256_set1_ps(-0.0f);
    const __m256 ax = _mm256_andnot_ps(sign, r[4]), ay = _mm256_andnot_ps(sign, r[5]), az = _mm256_andnot_ps(sign, r[6]);
    const __m256 xy = _mm256_cmp_ps(ax, ay, _CMP_GE_OQ), xz = _mm256_cmp_ps(ax, az, _CMP_GE_OQ),
                 yz = _mm256_cmp_ps(ay, az, _CMP_GE_OQ);
    const __m256 z0 = _mm256_and_ps(xy, xz), z1 = _mm256_andnot_ps(xy, yz);  // kz = 0, kz = 1 (else 2)
    // (No lambdas here: they would not carry the function's target attribute.)
    const __m256 dkz = pick_axis(z0, z1, r[6], r[5], r[4]);
    const __m256 neg = _mm256_cmp_ps(dkz, zero, _CMP_LT_OQ);
    const __m256 dkx0 = pick_axis(z0, z1, r[4], r[6], r[5]), dky0 = pick_axis(z0, z1, r[5], r[4], r[6]);
    const __m256 dkx = _mm256_blendv_ps(dkx0, dky0, neg), dky = _mm256_blendv_ps(dky0, dkx0, neg);
    const __m256 a0 = _mm256_setzero_ps(), a1 = _mm256_set1_ps(1.0f), a2 = _mm256_set1_ps(2.0f);
    const __m256 kz = pick_axis(z0, z1, a2, a1, a0);
    const __m256 kx0 = pick_axis(z0, z1, a0, a2, a1), ky0 = pick_axis(z0, z1, a1, a0, a2);
    _mm256_storeu_si256(reinterpret_cast<__m256i*>(p.kz), _mm256_cvttps_epi32(kz));
    _mm256_storeu_si256(reinterpret_cast<__m256i*>(p.kx), _mm256_cvttps_epi32(_mm256_blendv_ps(kx0, ky0, neg)));
    _mm256_storeu_si256(reinterpret_cast<__m256i*>(p.ky), _mm256_cvttps_epi32(_mm256_blendv_ps(ky0, kx0, neg)));
    _mm256_store_ps(p.sx, _mm256_div_ps(dkx, dkz));
    _mm256_store_ps(p.sy, _mm256_div_ps(dky, dkz));
    _mm256_store_ps(p.sz, _mm256_div_ps(one, dkz));
    return true;
}

BOXWOOD_TARGET_AVX2 inline bool make_packet_avx2(const Ray<float>* rays, float max_origin_spread, RayPacket& p) {
    // packet_from_fields' cheap refusal, already before the transpose: the directions' signs differ (bits 4-6
    // of a ray's eight floats).
    const float* f = &rays[0].org.x;
    const int signs = _mm256_movemask_ps(_mm256_loadu_ps(f)) & 0x70;
    for (int k = 1; k < 8; ++k)
        if ((_mm256_movemask_ps(_mm256_loadu_ps(f + 8 * k)) & 0x70) != signs) return false;
    __m256 r[8];
    transpose_rays(rays, r);
    return packet_from_fields(r, max_origin_spread, p);
}

// x, y and z of eight consecutive xyz triples (24 floats at v) in lanes 0-7: each 128-bit half takes four
// triples (12 floats, three 4-float loads) and sorts them with three shuffles.
BOXWOOD_TARGET_AVX2 inline void load_xyz8(const float* v, __m256 out[3]) {
    const __m256 a = _mm256_insertf128_ps(_mm256_castps128_ps256(_mm_loadu_ps(v)), _mm_loadu_ps(v + 12), 1);
    const __m256 b = _mm256_insertf128_ps(_mm256_castps128_ps256(_mm_loadu_ps(v + 4)), _mm_loadu_ps(v + 16), 1);
    const __m256 c = _mm256_insertf128_ps(_mm256_castps128_ps256(_mm_loadu_ps(v + 8)), _mm_loadu_ps(v + 20), 1);
    // Per half: a = x0 y0 z0 x1, b = y1 z1 x2 y2, c = z2 x3 y3 z3.
    const __m256 xy = _mm256_shuffle_ps(b, c, _MM_SHUFFLE(2, 1, 3, 2));  // x2 y2 x3 y3
    const __m256 yz = _mm256_shuffle_ps(a, b, _MM_SHUFFLE(1, 0, 2, 1));  // y0 z0 y1 z1
    out[0] = _mm256_shuffle_ps(a, xy, _MM_SHUFFLE(2, 0, 3, 0));          // x0 x1 x2 x3
    out[1] = _mm256_shuffle_ps(yz, xy, _MM_SHUFFLE(3, 1, 2, 0));         // y0 y1 y2 y3
    out[2] = _mm256_shuffle_ps(yz, c, _MM_SHUFFLE(3, 0, 3, 1));          // z0 z1 z2 z3
}

// The same for eight triples `stride` bytes apart (each triple's three floats adjacent): one masked
// three-float load a triple (never reading past it), then a 4 x 4 transpose in each 128-bit half.
BOXWOOD_TARGET_AVX2 inline void load_xyz8_strided(const std::uint8_t* v, std::ptrdiff_t stride, __m256 out[3]) {
    const __m128i first3 = _mm_setr_epi32(-1, -1, -1, 0);
    __m256 m[4];
    for (int k = 0; k < 4; ++k) {
        const __m128 lo = _mm_maskload_ps(reinterpret_cast<const float*>(v + k * stride), first3);
        const __m128 hi = _mm_maskload_ps(reinterpret_cast<const float*>(v + (k + 4) * stride), first3);
        m[k] = _mm256_insertf128_ps(_mm256_castps128_ps256(lo), hi, 1);  // x y z 0 of triples k and k + 4
    }
    const __m256 t0 = _mm256_unpacklo_ps(m[0], m[1]), t1 = _mm256_unpackhi_ps(m[0], m[1]);  // x0 x1 y0 y1, z0 z1 0 0
    const __m256 t2 = _mm256_unpacklo_ps(m[2], m[3]), t3 = _mm256_unpackhi_ps(m[2], m[3]);  // x2 x3 y2 y3, z2 z3 0 0
    out[0] = _mm256_shuffle_ps(t0, t2, 0x44);
    out[1] = _mm256_shuffle_ps(t0, t2, 0xEE);
    out[2] = _mm256_shuffle_ps(t1, t3, 0x44);
}

BOXWOOD_TARGET_AVX2 inline bool make_packet_strided_avx2(const std::uint8_t* org, std::ptrdiff_t org_stride,
                                                         const std::uint8_t* dir, std::ptrdiff_t dir_stride, float tmin,
                                                         float tmax, float max_origin_spread, RayPacket& p) {
    __m256 r[8];
    load_xyz8_strided(org, org_stride, r);
    load_xyz8_strided(dir, dir_stride, r + 4);
    r[3] = _mm256_set1_ps(tmin);
    r[7] = _mm256_set1_ps(tmax);
    return packet_from_fields(r, max_origin_spread, p);
}

BOXWOOD_TARGET_AVX2 inline bool make_packet_xyz_avx2(const float* org, const float* dir, float tmin, float tmax,
                                                     float max_origin_spread, RayPacket& p) {
    __m256 r[8];
    load_xyz8(org, r);
    load_xyz8(dir, r + 4);
    r[3] = _mm256_set1_ps(tmin);
    r[7] = _mm256_set1_ps(tmax);
    return packet_from_fields(r, max_origin_spread, p);
}
}  // namespace detail
#endif

// Whether this CPU runs the packet kernels.
[[nodiscard]] inline bool packets_supported() {
#if BOXWOOD_X86
    return cpu_supports(Isa::avx2);
#else
    return false;
#endif
}

// Whether rays[0..8) can be traced as one packet (see the header comment); fills `p` when they can. Any rays
// (bad ones never make a packet). Requires packets_supported().
[[nodiscard]] inline bool make_packet(const Ray<float>* rays, float max_origin_spread, RayPacket& p) {
#if BOXWOOD_X86
    return detail::make_packet_avx2(rays, max_origin_spread, p);
#else
    (void)rays, (void)max_origin_spread, (void)p;
    return false;
#endif
}

// The same packet for the eight rays whose origins and directions are the xyz triples org[0..24) and
// dir[0..24) (rays stored as (n, 3) float arrays), all over [tmin, tmax]: the same bits as make_packet over
// those rays, read straight from the caller's arrays (copying them into Ray structs first costs a stall:
// make_packet's wide loads cannot take their data from the copy's narrower stores still in flight).
[[nodiscard]] inline bool make_packet_xyz(const float* org, const float* dir, float tmin, float tmax,
                                          float max_origin_spread, RayPacket& p) {
#if BOXWOOD_X86
    return detail::make_packet_xyz_avx2(org, dir, tmin, tmax, max_origin_spread, p);
#else
    (void)org, (void)dir, (void)tmin, (void)tmax, (void)max_origin_spread, (void)p;
    return false;
#endif
}

// The same for rays whose origin and direction triples lie org_stride and dir_stride bytes apart (each
// triple's three floats adjacent: the two halves of an (n, 6) array, or any row stride), reading exactly
// those 24 floats.
[[nodiscard]] inline bool make_packet_strided(const void* org, std::ptrdiff_t org_stride, const void* dir,
                                              std::ptrdiff_t dir_stride, float tmin, float tmax, float max_origin_spread,
                                              RayPacket& p) {
#if BOXWOOD_X86
    return detail::make_packet_strided_avx2(static_cast<const std::uint8_t*>(org), org_stride,
                                            static_cast<const std::uint8_t*>(dir), dir_stride, tmin, tmax,
                                            max_origin_spread, p);
#else
    (void)org, (void)org_stride, (void)dir, (void)dir_stride, (void)tmin, (void)tmax, (void)max_origin_spread, (void)p;
    return false;
#endif
}

// The batch loop over rays [b, e) that every entry point shares: with `packets`, group(i) traces the eight
// rays [i, i + 8), as one packet (returning true) or each alone (false), until a chunk whose first
// packet_tries groups made no packet (incoherent rays) gives up; single(i) traces the rest one by one.
inline constexpr std::size_t packet_tries = 4;
template <class Group, class Single>
void for_each_group(std::size_t b, std::size_t e, bool packets, Group&& group, Single&& single) {
    std::size_t i = b;
    if (packets)
        for (std::size_t tries = 0, made = 0; i + packet_width <= e && (made > 0 || tries < packet_tries);
             i += packet_width, ++tries)
            made += group(i);
    for (; i < e; ++i) single(i);
}

// The origin spread the batch entry points allow a packet: a 64th of the largest extent of the tree's root
// box (0 when that box is not finite, so that only rays from one point make packets).
[[nodiscard]] inline float packet_origin_spread(const WideNode<8>& root) {
    const Aabb<float> b = root.union_box();
    const float e = std::fmax(b.hi.x - b.lo.x, std::fmax(b.hi.y - b.lo.y, b.hi.z - b.lo.z));
    return std::isfinite(e) && e > 0.0f ? e / 64.0f : 0.0f;
}

#if BOXWOOD_X86
namespace detail {

// Per-ray state of a packet in lanes (lane k = ray k).
struct PacketLanes {
    __m256 tmax;
    BlockRay br[packet_width];
    float tmax_s[packet_width];  // tmax per ray, shrinking as hits are found (tmin is the packet's)
};

// Every lane of x * (x < 0 ? behind : ahead) for ray_single.hpp's widening of a far distance.
BOXWOOD_TARGET_AVX2 inline __m256 widen_far(__m256 x) {
    const __m256 ahead = _mm256_set1_ps(1.0f + 2.0f * gamma_bound<float>(3));
    const __m256 behind = _mm256_set1_ps(1.0f - 2.0f * gamma_bound<float>(3));
    return _mm256_mul_ps(x, _mm256_blendv_ps(ahead, behind, _mm256_cmp_ps(x, _mm256_setzero_ps(), _CMP_LT_OQ)));
}

BOXWOOD_TARGET_AVX2 inline float widen_far(float x) {
    constexpr float widen = 2.0f * gamma_bound<float>(3);
    return x * (x < 0.0f ? 1.0f - widen : 1.0f + widen);
}

// The packet against all eight children: bit l when some ray may enter child l; tn the packet's lower
// bound on the entry distance. box_tmax: the largest live ray's tmax, widened.
BOXWOOD_TARGET_AVX2 inline unsigned packet_hit_children(const WideNode<8>& node, const RayPacket& p, float box_tmax,
                                                        __m256& tn) {
    __m256 lo = _mm256_set1_ps(p.tmin_lo);
    __m256 hi = _mm256_set1_ps(std::numeric_limits<float>::infinity());
    for (int a = 0; a < 3; ++a) {
        const __m256 ilo = _mm256_set1_ps(p.inv_lo[a]), ihi = _mm256_set1_ps(p.inv_hi[a]);
        const __m256 x = _mm256_sub_ps(_mm256_load_ps(node.bounds[p.near_row[a]]), _mm256_set1_ps(p.org_near[a]));
        const __m256 y = _mm256_sub_ps(_mm256_load_ps(node.bounds[p.far_row[a]]), _mm256_set1_ps(p.org_far[a]));
        lo = _mm256_max_ps(_mm256_min_ps(_mm256_mul_ps(x, ilo), _mm256_mul_ps(x, ihi)), lo);
        hi = _mm256_min_ps(_mm256_max_ps(_mm256_mul_ps(y, ilo), _mm256_mul_ps(y, ihi)), hi);
    }
    tn = lo;
    const __m256 tf = _mm256_min_ps(widen_far(hi), _mm256_set1_ps(box_tmax));
    return unsigned(_mm256_movemask_ps(_mm256_cmp_ps(lo, tf, _CMP_LE_OQ)));
}

// Each ray against one box, exactly as the single-ray kernel's hit_children tests it: bit k when ray k enters.
BOXWOOD_TARGET_AVX2 inline unsigned packet_rays_enter(const WideNode<8>& node, unsigned lane, const RayPacket& p,
                                                      const PacketLanes& s) {
    __m256 t0[3], t1[3];
    for (int a = 0; a < 3; ++a) {
        const __m256 org = _mm256_load_ps(p.org[a]), inv = _mm256_load_ps(p.inv[a]);
        t0[a] = _mm256_mul_ps(_mm256_sub_ps(_mm256_set1_ps(node.bounds[p.near_row[a]][lane]), org), inv);
        t1[a] = _mm256_mul_ps(_mm256_sub_ps(_mm256_set1_ps(node.bounds[p.far_row[a]][lane]), org), inv);
    }
    const __m256 tn = _mm256_max_ps(t0[2], _mm256_max_ps(t0[1], _mm256_max_ps(t0[0], _mm256_load_ps(p.tmin))));
    const __m256 t1_min = _mm256_min_ps(
        t1[2], _mm256_min_ps(t1[1], _mm256_min_ps(t1[0], _mm256_set1_ps(std::numeric_limits<float>::infinity()))));
    const __m256 tf = _mm256_min_ps(widen_far(t1_min), widen_far(s.tmax));
    return unsigned(_mm256_movemask_ps(_mm256_cmp_ps(tn, tf, _CMP_LE_OQ)));
}

// The largest of the lanes whose bit is set in live (-inf when none).
BOXWOOD_TARGET_AVX2 inline float packet_max(__m256 v, unsigned live) {
    alignas(32) float x[packet_width];
    _mm256_store_ps(x, v);
    float m = -std::numeric_limits<float>::infinity();
    for (unsigned k = live; k; k &= k - 1) m = x[__builtin_ctz(k)] > m ? x[__builtin_ctz(k)] : m;
    return m;
}

// The smallest of the lanes whose bit is set in live (+inf when none).
BOXWOOD_TARGET_AVX2 inline float packet_min(__m256 v, unsigned live) {
    alignas(32) float x[packet_width];
    _mm256_store_ps(x, v);
    float m = std::numeric_limits<float>::infinity();
    for (unsigned k = live; k; k &= k - 1) m = x[__builtin_ctz(k)] < m ? x[__builtin_ctz(k)] : m;
    return m;
}

// The nearest of a block test's hits (lanes `mask` of t4, u4, v4) as a hit on that triangle of `block`.
BOXWOOD_TARGET_AVX2 inline Hit<float> nearest_block_hit(unsigned mask, __m128 t4, __m128 u4, __m128 v4,
                                                        const TriangleBlock& block) {
    BlockHits bh;
    bh.mask = mask;
    _mm_storeu_ps(bh.t, t4);
    _mm_storeu_ps(bh.u, u4);
    _mm_storeu_ps(bh.v, v4);
    const unsigned l = bh.nearest();
    return Hit<float>{bh.t[l], block.prim[l], bh.u[l], bh.v[l]};
}

// Closest hit (AnyHit false: fills hits[0..8)) or any hit (fills occluded[0..8)) for a packet from make_packet.
template <bool AnyHit>
BOXWOOD_TARGET_AVX2 void packet_kernel(const WideNode<8>* nodes, const TriangleBlock* blocks, const RayPacket& p,
                                       Hit<float>* hits, bool* occluded) {
    constexpr std::size_t N = 8;
    PacketLanes s;
    for (std::size_t k = 0; k < N; ++k) {
        BlockRay& br = s.br[k];
        br.kx = p.kx[k], br.ky = p.ky[k], br.kz = p.kz[k];
        br.ox = p.org[br.kx][k], br.oy = p.org[br.ky][k], br.oz = p.org[br.kz][k];
        br.sx = p.sx[k], br.sy = p.sy[k], br.sz = p.sz[k];
        s.tmax_s[k] = p.tmax[k];
        if constexpr (AnyHit) occluded[k] = false;
        else hits[k] = {};
    }
    s.tmax = _mm256_load_ps(p.tmax);
    unsigned live = 0xFFu;  // any hit: the rays still without a hit
    float box_tmax = widen_far(packet_max(s.tmax, live));

    struct Entry {
        std::uint32_t word;
        float t;
        std::uint32_t parent;  // the node holding this child's box, and its lane
        std::uint32_t lane;
    };
    Entry stack[(N - 1) * (max_tree_depth + 1) + N];  // + N: room for the children sorted in place above the top
    std::size_t size = 0;
    Entry cur{0, 0.0f, 0, 0};  // the root: always an inner node
    for (;;) {
        if (!wide::is_leaf(cur.word)) {
            const WideNode<8>& node = nodes[cur.word];
            __m256 tn;
            unsigned mask = packet_hit_children(node, p, box_tmax, tn);
            if (mask) {
                alignas(32) float t[N];
                _mm256_store_ps(t, tn);
                if ((mask & (mask - 1)) == 0) {
                    const unsigned l = unsigned(__builtin_ctz(mask));
                    cur = Entry{node.child[l], t[l], cur.word, l};
                    continue;
                }
                for (unsigned m = mask; m; m &= m - 1) wide_avx2::prefetch_child<WideNode<8>>(nodes, blocks, node.child[__builtin_ctz(m)]);
                // Nearest (by the packet's lower bound) next, the others pushed farthest first, sorted in
                // the stack itself (as wide_kernel.inl's push_sorted_children, which says why).
                Entry* order = stack + size;
                std::size_t k = 0;
                for (; mask; mask &= mask - 1) {
                    const unsigned l = unsigned(__builtin_ctz(mask));
                    Entry e{node.child[l], t[l], cur.word, l};
                    std::size_t j = k++;
                    for (; j > 0 && order[j - 1].t < e.t; --j) order[j] = order[j - 1];
                    order[j] = e;
                }
                size += k - 1;
                cur = order[k - 1];
                continue;
            }
        } else {
            unsigned rays = packet_rays_enter(nodes[cur.parent], cur.lane, p, s) & live;
            if (rays) {
                const std::uint32_t first = wide::leaf_first(cur.word), end = first + wide::leaf_count(cur.word);
                bool shrunk = false;
                for (std::uint32_t b = first; b < end; ++b) {
                    for (unsigned m = rays; m; m &= m - 1) {
                        const unsigned k = unsigned(__builtin_ctz(m));
                        __m128 t4, u4, v4;
                        const unsigned h = intersect_block_avx2(s.br[k], blocks[b], p.tmin[k], s.tmax_s[k], t4, u4, v4);
                        if (!h) continue;
                        if constexpr (AnyHit) {
                            occluded[k] = true;
                            live &= ~(1u << k);
                            rays &= ~(1u << k);
                        } else {
                            hits[k] = nearest_block_hit(h, t4, u4, v4, blocks[b]);
                            s.tmax_s[k] = hits[k].t;
                        }
                        shrunk = true;
                    }
                }
                if (shrunk) {
                    if constexpr (AnyHit) {
                        if (!live) return;
                    } else {
                        s.tmax = _mm256_loadu_ps(s.tmax_s);
                    }
                    box_tmax = widen_far(packet_max(s.tmax, live));
                }
            }
        }
        for (;;) {
            if (size == 0) return;
            cur = stack[--size];
            if (cur.t <= box_tmax) break;
        }
    }
}

// How few rays a hybrid walk still carries before it hands them to the single-ray kernel (from the node
// where they are), for any hit and for closest hit.
inline constexpr int hybrid_switch_any = 1;
inline constexpr int hybrid_switch_closest = 2;

// Eight rays as the hybrid walks read them: per-lane slab data (WideRay's, bit for bit), intervals, and each
// ray's block-test broadcasts.
struct HybridRays {
    __m256 org[3], inv[3], tmin;
    alignas(32) float tmin_s[packet_width];
    alignas(32) float tmax_s[packet_width];  // tmax per ray (closest hit: shrinking as hits are found)
    BlockRay br[packet_width];
};

// Fills h from rays[0..8), or returns false when some ray is not finite, has a zero (or subnormal) direction
// component or a NaN tmin or tmax (every bad ray among them: the caller traces those alone and checks them),
// or when their origins lie more than max_origin_spread apart on some axis (rays from far apart share little).
BOXWOOD_TARGET_AVX2 inline bool hybrid_rays(const Ray<float>* rays, float max_origin_spread, HybridRays& h) {
    __m256 r[8];
    transpose_rays(rays, r);
    if (!lane_rays_ok(r, h.inv)) return false;
    for (int a = 0; a < 3; ++a) {
        if (!(hmax(r[a]) - hmin(r[a]) <= max_origin_spread)) return false;
        h.org[a] = r[a];
    }
    h.tmin = r[3];
    _mm256_store_ps(h.tmin_s, r[3]);
    _mm256_store_ps(h.tmax_s, r[7]);
    for (std::size_t k = 0; k < packet_width; ++k) h.br[k] = BlockRay(WatertightRay<float>(rays[k]));
    return true;
}

// The rays (bit k for ray k) that enter child l of the node, each tested exactly as the single-ray kernel
// tests it (with finite reciprocals, min and max of the two slab distances are its octant's near and far
// ones); tn their entry distances. box_tmax: each ray's tmax, widened.
BOXWOOD_TARGET_AVX2 inline unsigned hybrid_enter(const WideNode<8>& node, unsigned l, const HybridRays& h, __m256 box_tmax,
                                                 __m256& tn) {
    tn = h.tmin;
    __m256 t1 = _mm256_set1_ps(std::numeric_limits<float>::infinity());
    for (int a = 0; a < 3; ++a) {
        const __m256 t_lo = _mm256_mul_ps(_mm256_sub_ps(_mm256_set1_ps(node.bounds[a][l]), h.org[a]), h.inv[a]);
        const __m256 t_hi = _mm256_mul_ps(_mm256_sub_ps(_mm256_set1_ps(node.bounds[a + 3][l]), h.org[a]), h.inv[a]);
        tn = _mm256_max_ps(_mm256_min_ps(t_lo, t_hi), tn);
        t1 = _mm256_min_ps(_mm256_max_ps(t_lo, t_hi), t1);
    }
    const __m256 tf = _mm256_min_ps(widen_far(t1), box_tmax);
    return unsigned(_mm256_movemask_ps(_mm256_cmp_ps(tn, tf, _CMP_LE_OQ)));
}

// The lanes of a node that hold a child.
BOXWOOD_TARGET_AVX2 inline unsigned node_children(const WideNode<8>& node) {
    const __m256i words = _mm256_load_si256(reinterpret_cast<const __m256i*>(node.child));
    return ~unsigned(_mm256_movemask_ps(_mm256_castsi256_ps(_mm256_cmpeq_epi32(words, _mm256_set1_epi32(-1))))) & 0xFFu;
}

// The single-ray kernel a hybrid walk hands its last rays to (wide_kernel_from, from a node): the one of the ISA
// that traces single rays (AVX-512 where the CPU has it), so that a ray handed over runs as fast as alone.
template <bool AnyHit>
using HybridAlone = bool (*)(const WideNode<8>* nodes, const TriangleBlock* blocks, const Ray<float>& ray,
                             Hit<float>& hit, TraversalCounters* counters, std::uint32_t root);
template <bool AnyHit>
[[nodiscard]] inline HybridAlone<AnyHit> hybrid_alone(Isa isa) {
    if (resolve(isa) == Isa::avx512) return &wide_avx512::wide_kernel_from<wide_avx512::Lanes<8>, WideNode<8>, AnyHit>;
    return &wide_avx2::wide_kernel_from<wide_avx2::Lanes<8>, WideNode<8>, AnyHit>;
}

// The block test a hybrid walk runs at a leaf for each active ray (its precomputed BlockRay): blocks
// [first, end) within [tmin, tmax]. Closest hit: the nearest hit into `hit` and tmax lowered to its t, returning
// whether there was one; any hit: whether there is one. Per ISA like the kernel the rays are handed to
// (hybrid_alone), so that a leaf costs a ray what it costs alone: AVX-512 takes two blocks a pass, as the
// single-ray AVX-512 kernel does, with the same hits (ties between blocks to the first, as in sequence).
template <bool AnyHit>
using HybridLeaf = bool (*)(const BlockRay& br, const TriangleBlock* blocks, std::uint32_t first, std::uint32_t end,
                            float tmin, float& tmax, Hit<float>& hit);
template <bool AnyHit>
BOXWOOD_TARGET_AVX2 bool hybrid_leaf_avx2(const BlockRay& br, const TriangleBlock* blocks, std::uint32_t first,
                                          std::uint32_t end, float tmin, float& tmax, Hit<float>& hit) {
    bool found = false;
    for (std::uint32_t b = first; b < end; ++b) {
        __m128 t4, u4, v4;
        const unsigned m = intersect_block_avx2(br, blocks[b], tmin, tmax, t4, u4, v4);
        if (!m) continue;
        if constexpr (AnyHit) return true;
        hit = nearest_block_hit(m, t4, u4, v4, blocks[b]);
        tmax = hit.t;
        found = true;
    }
    return found;
}
template <bool AnyHit>
BOXWOOD_TARGET_AVX512 bool hybrid_leaf_avx512(const BlockRay& br, const TriangleBlock* blocks, std::uint32_t first,
                                              std::uint32_t end, float tmin, float& tmax, Hit<float>& hit) {
    bool found = false;
    std::uint32_t b = first;
    for (; b + 1 < end; b += 2) {
        BlockPairHits h;
        __m256 t8, u8, v8;
        h.mask = intersect_block_pair_avx512(br, blocks[b], blocks[b + 1], tmin, tmax, t8, u8, v8);
        if (!h.mask) continue;
        if constexpr (AnyHit) return true;
        _mm256_storeu_ps(h.t, t8);
        _mm256_storeu_ps(h.u, u8);
        _mm256_storeu_ps(h.v, v8);
        const unsigned l = h.nearest();
        hit = Hit<float>{h.t[l], blocks[b + (l >> 2)].prim[l & 3u], h.u[l], h.v[l]};
        tmax = hit.t;
        found = true;
    }
    // An odd block last, alone.
    if (b < end && hybrid_leaf_avx2<AnyHit>(br, blocks, b, end, tmin, tmax, hit)) return true;
    return found;
}
template <bool AnyHit>
[[nodiscard]] inline HybridLeaf<AnyHit> hybrid_leaf(Isa isa) {
    if (resolve(isa) == Isa::avx512) return &hybrid_leaf_avx512<AnyHit>;
    return &hybrid_leaf_avx2<AnyHit>;
}

// The hybrid walk for eight rays of any directions (diffuse bounces, shadow rays from nearby points), in the
// manner of Embree's "hybrid" packet kernels (Benthin, Wald, Woop, Ernst, Mark, "Combining Single and
// Packet-Ray Tracing for Arbitrary Ray Distributions on the Intel MIC Architecture", IEEE TVCG 18(9), 2012).
// The eight rays walk the tree together while enough of them are active, each child box tested against each
// ray exactly (hybrid_enter: every ray enters exactly the boxes it would enter alone), so a node's fetch and
// its loop are shared by the rays that reach it; for closest hit each pushed child keeps the rays' entry
// distances, and a ray drops it when popped once its own tmax has passed them. Once no more than
// hybrid_switch_any (or _closest) rays are active at a node, each goes on alone from there (wide_kernel_from). At a leaf each
// active ray runs the single-ray block test (`leaf`, hybrid_leaf's for the ISA). So each ray gets what occluded() / intersect() give it (the prim
// too but between exact ties of t). Any hit pushes a node's children in lane order; closest hit pushes them
// farthest first by the smallest entry distance of the rays that enter each.
// Any hit (AnyHit: fills occluded[0..8)) or closest hit (fills hits[0..8)); returns false, writing nothing,
// where hybrid_rays declines.
template <bool AnyHit>
BOXWOOD_TARGET_AVX2 bool hybrid_kernel(const WideNode<8>* nodes, const TriangleBlock* blocks, const Ray<float>* rays,
                                       float max_origin_spread, Hit<float>* hits, bool* occluded, HybridStats* stats,
                                       HybridAlone<AnyHit> alone, HybridLeaf<AnyHit> leaf) {
    constexpr std::size_t N = packet_width;
    HybridRays h;
    if (!hybrid_rays(rays, max_origin_spread, h)) return false;
    float* tmax_s = h.tmax_s;
    for (std::size_t k = 0; k < N; ++k) {
        if constexpr (AnyHit) occluded[k] = false;
        else hits[k] = {};
    }
    __m256 box_tmax = widen_far(_mm256_load_ps(tmax_s));
    // A child and the rays that entered it; for closest hit also their entry distances, so that each ray
    // drops it once its own tmax has passed them.
    struct Entry {
        std::uint32_t word;
        unsigned rays;
    };
    // Each inner node pushes at most N children over a path of max_tree_depth + 1 nodes.
    constexpr std::size_t capacity = N * (max_tree_depth + 1) + 1;
    Entry stack[capacity];
    struct Distances {
        alignas(32) float t[N];
    };
    Distances tn_stack[AnyHit ? 1 : capacity];
    std::size_t size = 0;
    unsigned live = 0xFFu;  // any hit: the rays without a hit yet
    Entry cur{0, live};
    __m256 cur_tn = h.tmin;
    for (;;) {
        unsigned active = cur.rays & live;
        if constexpr (!AnyHit) active &= unsigned(_mm256_movemask_ps(_mm256_cmp_ps(cur_tn, box_tmax, _CMP_LE_OQ)));
        if (active && __builtin_popcount(active) <= (AnyHit ? hybrid_switch_any : hybrid_switch_closest)) {
            // The rest of this subtree for each ray alone.
            for (unsigned m = active; m; m &= m - 1) {
                const unsigned k = unsigned(__builtin_ctz(m));
                Ray<float> ray = rays[k];
                ray.tmax = tmax_s[k];
                Hit<float> hit;
                TraversalCounters counted;
                const bool any = alone(nodes, blocks, ray, hit, stats ? &counted : nullptr, cur.word);
                if (stats) stats->alone += counted.nodes_visited;
                if constexpr (AnyHit) {
                    if (any) occluded[k] = true, live &= ~(1u << k);
                } else if (hit.found()) {
                    hits[k] = hit;
                    tmax_s[k] = hit.t;
                }
            }
            if constexpr (!AnyHit) box_tmax = widen_far(_mm256_load_ps(tmax_s));
        } else if (active && !wide::is_leaf(cur.word)) {
            const WideNode<8>& node = nodes[cur.word];
            if (stats) ++stats->nodes, stats->rays += unsigned(__builtin_popcount(active));
            const std::size_t first_child = size;
            float keys[N];  // closest hit: the sort keys of this node's children pushed so far, from first_child
            for (unsigned children = node_children(node); children; children &= children - 1) {
                const unsigned l = unsigned(__builtin_ctz(children));
                __m256 tn;
                const unsigned enter = hybrid_enter(node, l, h, box_tmax, tn) & active;
                if (!enter) continue;
                wide_avx2::prefetch_child<WideNode<8>>(nodes, blocks, node.child[l]);
                if constexpr (AnyHit) {
                    stack[size++] = Entry{node.child[l], enter};
                } else {
                    // Nearest last (popped first), by the smallest entry distance of the rays that enter:
                    // insertion into the children pushed so far from this node.
                    const float key = packet_min(tn, enter);
                    std::size_t j = size++;
                    for (; j > first_child && keys[j - 1 - first_child] < key; --j) {
                        stack[j] = stack[j - 1];
                        tn_stack[j] = tn_stack[j - 1];
                        keys[j - first_child] = keys[j - 1 - first_child];
                    }
                    stack[j] = Entry{node.child[l], enter};
                    _mm256_store_ps(tn_stack[j].t, tn);
                    keys[j - first_child] = key;
                }
            }
        } else if (active) {
            const std::uint32_t first = wide::leaf_first(cur.word), end = first + wide::leaf_count(cur.word);
            for (unsigned m = active; m; m &= m - 1) {
                const unsigned k = unsigned(__builtin_ctz(m));
                Hit<float> hit;
                if (!leaf(h.br[k], blocks, first, end, h.tmin_s[k], tmax_s[k], hit)) continue;
                if constexpr (AnyHit) {
                    occluded[k] = true;
                    live &= ~(1u << k);
                } else {
                    hits[k] = hit;
                }
            }
            if constexpr (!AnyHit) box_tmax = widen_far(_mm256_load_ps(tmax_s));
        }
        if (!live || size == 0) return true;
        --size;
        cur = stack[size];
        if constexpr (!AnyHit) cur_tn = _mm256_load_ps(tn_stack[size].t);
    }
}

}  // namespace detail
#endif

// Traces a packet from make_packet: closest hits into hits[0..8). Requires packets_supported().
inline void intersect_packet(const WideNode<8>* nodes, const TriangleBlock* blocks, const RayPacket& p, Hit<float>* hits) {
#if BOXWOOD_X86
    detail::packet_kernel<false>(nodes, blocks, p, hits, nullptr);
#else
    (void)nodes, (void)blocks, (void)p, (void)hits;
#endif
}

// Any hit for rays[0..8) of any directions by the hybrid walk (detail::hybrid_kernel, which says when it
// declines: then it returns false and writes nothing). Requires packets_supported().
// `isa` picks the single-ray kernel that rays handed over run (detail::hybrid_alone; best: AVX-512 where the CPU
// has it) and the walk's leaf test (hybrid_leaf); the walk itself is AVX2.
inline bool occluded_hybrid(const WideNode<8>* nodes, const TriangleBlock* blocks, const Ray<float>* rays, bool* occluded,
                            float max_origin_spread = std::numeric_limits<float>::infinity(), HybridStats* stats = nullptr,
                            Isa isa = Isa::best) {
#if BOXWOOD_X86
    return detail::hybrid_kernel<true>(nodes, blocks, rays, max_origin_spread, nullptr, occluded, stats,
                                       detail::hybrid_alone<true>(isa), detail::hybrid_leaf<true>(isa));
#else
    (void)nodes, (void)blocks, (void)rays, (void)occluded, (void)max_origin_spread, (void)stats, (void)isa;
    return false;
#endif
}

// The same walk for closest hits into hits[0..8) (what intersect() gives each ray, its prim too but between
// exact ties of t), or false.
inline bool intersect_hybrid(const WideNode<8>* nodes, const TriangleBlock* blocks, const Ray<float>* rays, Hit<float>* hits,
                             float max_origin_spread = std::numeric_limits<float>::infinity(), HybridStats* stats = nullptr,
                             Isa isa = Isa::best) {
#if BOXWOOD_X86
    return detail::hybrid_kernel<false>(nodes, blocks, rays, max_origin_spread, hits, nullptr, stats,
                                        detail::hybrid_alone<false>(isa), detail::hybrid_leaf<false>(isa));
#else
    (void)nodes, (void)blocks, (void)rays, (void)hits, (void)max_origin_spread, (void)stats, (void)isa;
    return false;
#endif
}

// Whether a chunk of a batch walks its incoherent groups together: the chunk's first
// hybrid_sample groups that make no packet take the hybrid walk, and the rest of the chunk keeps it when at
// least hybrid_min_shared of those groups' node visits were shared ones (a node the walk visits counts once
// per ray active there; a ray handed to the single-ray kernel counts its own visits). Where rays part at once
// (diffuse bounces off a scanned object, whose tree is deep and fine: 0.61 on the dragon) the walk costs more
// than tracing them alone (7% there, closest hit), and random rays (origins anywhere) share little (0.19-0.43;
// any hit lost 5-18% there); in buildings diffuse rays travel together (0.95-0.96 on the conference room and
// Crytek Sponza) and it gains 30-50%. Results are the same either way (but for the prim of an exact tie).
inline constexpr std::size_t hybrid_sample = 4;
// Groups whose origins lie further apart than this many packet spreads (a 64th of the scene each: so an 8th
// of the scene) go alone without trying (random rays, whose origins are anywhere).
inline constexpr float hybrid_origin_spread = 8.0f;
inline constexpr double hybrid_min_shared = 0.7;
struct HybridChoice {
    HybridStats stats;
    std::size_t tried = 0;
    bool on = true;
    Isa isa = Isa::best;  // the single-ray kernels' (a batch's forced ISA), for the rays a walk hands over
    HybridChoice() = default;
    // allowed false (the batch's probe said no, hybrid_worth_trying): the chunk never walks, so never samples.
    explicit HybridChoice(Isa kernels, bool allowed = true) : on(allowed), isa(kernels) {}
    // intersect_hybrid / occluded_hybrid while the choice is on, learning from the sample; false when the rays
    // go alone.
    // The origins may lie max_origin_spread apart (the batches allow hybrid_origin_spread times a packet's).
    bool intersect(const WideNode<8>* nodes, const TriangleBlock* blocks, const Ray<float>* rays, float max_origin_spread,
                   Hit<float>* hits) {
        return on && learn(intersect_hybrid(nodes, blocks, rays, hits, max_origin_spread, sampling() ? &stats : nullptr, isa));
    }
    bool occluded(const WideNode<8>* nodes, const TriangleBlock* blocks, const Ray<float>* rays, float max_origin_spread,
                  bool* result) {
        return on && learn(occluded_hybrid(nodes, blocks, rays, result, max_origin_spread, sampling() ? &stats : nullptr, isa));
    }

private:
    [[nodiscard]] bool sampling() const { return tried < hybrid_sample; }
    bool learn(bool walked) {
        if (walked && sampling() && ++tried == hybrid_sample) on = stats.shared_at_least(hybrid_min_shared);
        return walked;
    }
};

// A batch's first look at whether its incoherent rays walk together (hybrid_worth_trying): the hybrid walk of
// every group it is given, with HybridChoice's interface, counting what each shares.
struct HybridProbe {
    HybridStats stats;
    Isa isa = Isa::best;
    explicit HybridProbe(Isa kernels) : isa(kernels) {}
    bool intersect(const WideNode<8>* nodes, const TriangleBlock* blocks, const Ray<float>* rays, float max_origin_spread,
                   Hit<float>* hits) {
        return intersect_hybrid(nodes, blocks, rays, hits, max_origin_spread, &stats, isa);
    }
    bool occluded(const WideNode<8>* nodes, const TriangleBlock* blocks, const Ray<float>* rays, float max_origin_spread,
                  bool* result) {
        return occluded_hybrid(nodes, blocks, rays, result, max_origin_spread, &stats, isa);
    }
    // HybridChoice's rule over every walk seen; true when none was walked (every group a packet, or declined).
    [[nodiscard]] bool worth(double min_shared) const {
        return stats.rays + stats.alone == 0 || stats.shared_at_least(min_shared);
    }
};

// Batches of at least hybrid_probe_min rays first walk hybrid_probe_groups groups spread evenly over the batch
// (group(i, scratch, probe) traces rays [i, i + 8) as the batch's group step would, into scratch: the chunks
// trace them again), and where those walks share less than a part of their node visits no chunk tries the walk. Where the
// probe finds it worth trying, each chunk still samples its own rays as before (HybridChoice). The probe's
// groups depend on the count alone, so no result depends on the threads.
//
// The parts, from the protocol's diffuse rays on nine shared meshes (2026-12-25, docs/BENCHMARKS.md, "The
// batch's probe"): closest hit gained from the walk on Crytek Sponza (probe 0.96 shared: +5% on one thread) and
// on the conference room (0.90: level on one thread, +4-18% on two), and lost 3-12% on the rest (Sibenik 0.86,
// Dabrovic Sponza 0.82, the scans 0.63-0.79), where each chunk's own sample (its first hybrid_sample groups,
// walked at about twice their cost alone) kept the walk on or cost 4-8% of the batch finding it should not; any
// hit gained on meshes with 0.80-0.96 shared (the bunny, the turbine blade, Crytek Sponza, Sibenik) and lost 2-3%
// below 0.72, so it keeps the chunks' part.
inline constexpr std::size_t hybrid_probe_groups = 16;
inline constexpr std::size_t hybrid_probe_min = 4096;
inline constexpr double hybrid_probe_min_shared_closest = 0.88;
inline constexpr double hybrid_probe_min_shared_any = hybrid_min_shared;
// The part for a batch whose results are Result: bool for any hit, Hit<float> for closest hit.
template <class Result>
inline constexpr double hybrid_probe_min_shared =
    std::is_same_v<Result, bool> ? hybrid_probe_min_shared_any : hybrid_probe_min_shared_closest;
// group(i, scratch, probe): rays [i, i + 8) as the batch's group step traces them, into Result scratch[8].
template <class Result, class Group>
[[nodiscard]] bool hybrid_worth_trying(std::size_t count, Isa isa, Group&& group) {
    if (count < hybrid_probe_min) return true;
    HybridProbe probe(isa);
    const std::size_t stride = count / hybrid_probe_groups / packet_width * packet_width;
    for (std::size_t j = 0; j < hybrid_probe_groups; ++j) {
        Result scratch[packet_width];
        (void)group(j * stride, scratch, probe);
    }
    return probe.worth(hybrid_probe_min_shared<Result>);
}

// Any hit for each ray of a packet into occluded[0..8). Requires packets_supported().
inline void occluded_packet(const WideNode<8>* nodes, const TriangleBlock* blocks, const RayPacket& p, bool* occluded) {
#if BOXWOOD_X86
    detail::packet_kernel<true>(nodes, blocks, p, nullptr, occluded);
#else
    (void)nodes, (void)blocks, (void)p, (void)occluded;
#endif
}

}  // namespace boxwood
