#pragma once
// Triangles: the precomputed form that kernels read, and the watertight ray-triangle test.
//
// Reference: S. Woop, C. Benthin, I. Wald, "Watertight Ray/Triangle Intersection", JCGT 2(1), 2013.
// The ray is transformed so that it runs along +z from the origin; the triangle's vertices are sheared
// into that frame and the test reduces to 2D edge functions U, V, W evaluated at the origin. Because each
// edge function depends only on its two endpoints (taken in a fixed order), two triangles sharing an edge
// compute the same value with opposite sign, so a ray through the edge hits at least one of them.
//
// For float input the edge functions are evaluated in double: a product of two floats is exact in double,
// so each edge function is the correctly rounded value of an exact difference and its sign is exact, even
// where the compiler contracts a*b - c*d into a fused multiply-add (GCC does by default), which would
// otherwise break the antisymmetry between neighbours. The paper's "recompute in double when zero" fallback
// is subsumed. For double input each edge function is Kahan's difference of products with explicit fused
// multiply-adds, accurate to a couple of ulps and so of exact sign whatever the compiler contracts.
//
// A triangle whose vertices are exactly collinear is not rejected by the determinant: shearing rounds its
// projected vertices into a sliver. make_triangles (input.hpp) therefore stores such triangles in the
// canonical form (a, a, b) (canonical_degenerate below), whose edge functions are exact negations or zero,
// so it is never hit.
#include <bit>
#include <cmath>
#include <cstdint>
#include <limits>
#include <type_traits>
#include <utility>

#include "boxwood/math/aabb.hpp"
#include "boxwood/math/ray.hpp"
#include "boxwood/simd/cpu.hpp"

#if BOXWOOD_X86
#include <immintrin.h>
#endif

namespace boxwood {

// The form kernels read: the three vertices, stored in BVH leaf order so a leaf's triangles are
// contiguous. Vertices are kept (not edges) because the watertight test must subtract the ray origin
// from each vertex exactly as a neighbouring triangle does.
template <class T>
struct Triangle {
    Vec3<T> p0, p1, p2;

    [[nodiscard]] constexpr Aabb<T> bounds() const {
        Aabb<T> b;
        b.extend(p0); b.extend(p1); b.extend(p2);
        return b;
    }
    [[nodiscard]] constexpr Vec3<T> centroid() const { return (p0 + p1 + p2) * (T(1) / T(3)); }
};

static_assert(sizeof(Triangle<float>) == 9 * sizeof(float), "a float triangle is nine packed floats");

// The box of a run of float triangles, as Aabb::extend over their vertices gives it, bit for bit. On x86 it
// takes three loads and one min and one max per vertex row with SSE (lane 3 ignored) instead of eighteen
// scalar operations: minps(p, lo) keeps lo where the two compare equal, as min(lo, p) does (math/vec.hpp),
// so even +0 against -0 resolves the same way; refits take every leaf box this way.
class TriangleBounds {
public:
    [[gnu::always_inline]] void add(const Triangle<float>& t) {
#if BOXWOOD_X86
        const float* f = &t.p0.x;
        const __m128 a = _mm_loadu_ps(f), b = _mm_loadu_ps(f + 3);
        // p2 from floats 5-8 (not 6-9, past the triangle), rotated so that lanes 0-2 are its x, y, z.
        const __m128 c5 = _mm_loadu_ps(f + 5), c = _mm_shuffle_ps(c5, c5, _MM_SHUFFLE(0, 3, 2, 1));
        lo_ = _mm_min_ps(c, _mm_min_ps(b, _mm_min_ps(a, lo_)));
        hi_ = _mm_max_ps(c, _mm_max_ps(b, _mm_max_ps(a, hi_)));
#else
        box_.extend(t.p0);
        box_.extend(t.p1);
        box_.extend(t.p2);
#endif
    }
    [[nodiscard]] Aabb<float> box() const {
#if BOXWOOD_X86
        alignas(16) float lo[4], hi[4];
        _mm_store_ps(lo, lo_);
        _mm_store_ps(hi, hi_);
        return {{lo[0], lo[1], lo[2]}, {hi[0], hi[1], hi[2]}};
#else
        return box_;
#endif
    }

private:
#if BOXWOOD_X86
    __m128 lo_ = _mm_set1_ps(std::numeric_limits<float>::infinity());
    __m128 hi_ = _mm_set1_ps(-std::numeric_limits<float>::infinity());
#else
    Aabb<float> box_;
#endif
};

namespace detail {
// Edge functions of float triangles are computed in double (products of floats are exact there).
template <class T>
using edge_type = std::conditional_t<std::is_same_v<T, float>, double, T>;

// a*b - c*d. For double: Kahan's algorithm (the rounding error of c*d recovered with an fma), within 2 ulps
// and exactly 0 when a*b == c*d, so the sign is right. For float's double products, which are exact, the
// plain difference is correctly rounded (and an fma the compiler may form changes nothing).
template <class E>
inline E difference_of_products(E a, E b, E c, E d) {
    if constexpr (std::is_same_v<E, double>) {
        const E cd = c * d;
        const E err = std::fma(-c, d, cd);
        return std::fma(a, b, -cd) + err;
    } else {
        return a * b - c * d;
    }
}

// The watertight frame's axes, branch-free: kz the largest |d| from the comparisons xy = |dx| >= |dy|,
// xz = |dx| >= |dz|, yz = |dy| >= |dz| (largest_axis's ties: x, then y); kx and ky the next two in cyclic
// order, swapped when d[kz] < 0 so the winding is kept. WatertightRay and the block kernels' BlockRay both
// take their axes from here.
struct FrameAxes {
    int kx, ky, kz;
    [[nodiscard]] static constexpr int largest(int xy, int xz, int yz) { return 2 - 2 * (xy & xz) - ((1 - xy) & yz); }
    [[nodiscard]] static constexpr FrameAxes of(int kz, bool negative) {
        const int kx0 = (0x09 >> (2 * kz)) & 3, ky0 = (0x12 >> (2 * kz)) & 3;  // (kz + 1) % 3, (kz + 2) % 3
        const int swap = (kx0 ^ ky0) & -int(negative);
        return {kx0 ^ swap, ky0 ^ swap, kz};
    }
};
}  // namespace detail

// Whether the three vertices are exactly collinear (or coincide). Exact for float triangles whose edge
// vectors are exact in double (vertex exponents within 29 of each other); for double, exact up to the
// rounding of the edge vectors.
template <class T>
[[nodiscard]] inline bool is_degenerate(const Triangle<T>& tri) {
    using E = detail::edge_type<T>;
    const E ax = E(tri.p1.x) - E(tri.p0.x), ay = E(tri.p1.y) - E(tri.p0.y), az = E(tri.p1.z) - E(tri.p0.z);
    const E bx = E(tri.p2.x) - E(tri.p0.x), by = E(tri.p2.y) - E(tri.p0.y), bz = E(tri.p2.z) - E(tri.p0.z);
    return detail::difference_of_products(ay, bz, az, by) == E(0) &&
           detail::difference_of_products(az, bx, ax, bz) == E(0) &&
           detail::difference_of_products(ax, by, ay, bx) == E(0);
}

// A degenerate triangle rewritten as (a, a, b), a and b the two farthest-apart vertices: the same point set
// (a segment, or a point), and a form the watertight test never reports (two of its edge functions are
// exact negations of each other and the third is zero).
template <class T>
[[nodiscard]] inline Triangle<T> canonical_degenerate(const Triangle<T>& tri) {
    const T d01 = dot(tri.p1 - tri.p0, tri.p1 - tri.p0), d12 = dot(tri.p2 - tri.p1, tri.p2 - tri.p1),
            d20 = dot(tri.p0 - tri.p2, tri.p0 - tri.p2);
    if (d01 >= d12 && d01 >= d20) return {tri.p0, tri.p0, tri.p1};
    if (d12 >= d20) return {tri.p1, tri.p1, tri.p2};
    return {tri.p2, tri.p2, tri.p0};
}

// Per-ray constants of the watertight test: the dominant axis kz, the other two (kx, ky) ordered to
// keep the winding, and the shear.
template <class T>
struct WatertightRay {
    Vec3<T> org;
    int kx, ky, kz;
    T sx, sy, sz;

    // Without branches or indexed loads, in integer selects on the components' bits: on incoherent rays the
    // branches on the largest axis and its sign mispredicted (10% of a diffuse ray's time), and an indexed
    // load (through Vec3's member table) lengthens the path to the divisions that coherent rays wait on.
    // kz: largest_axis's choice (ties to x, then y); kx, ky the next two in cyclic order, swapped when
    // d[kz] < 0. Always inlined: called, it stored kx and ky (and sx, sy) one by one, and the kernels'
    // BlockRay read each pair back with one wide load, which waits for both stores (forwarding fails).
    [[gnu::always_inline]] explicit WatertightRay(const Ray<T>& r) : org(r.org) {
        using U = std::conditional_t<sizeof(T) == 4, std::uint32_t, std::uint64_t>;
        const Vec3<T> a = abs(r.dir);
        const int xy = a.x >= a.y, xz = a.x >= a.z, yz = a.y >= a.z;
        const int z0 = xy & xz, z1 = (1 - xy) & yz;  // kz = 0, kz = 1 (else 2)
        const U m0 = U(0) - U(z0), m1 = U(0) - U(z1), m2 = ~(m0 | m1);
        const U x = std::bit_cast<U>(r.dir.x), y = std::bit_cast<U>(r.dir.y), z = std::bit_cast<U>(r.dir.z);
        const T dz = std::bit_cast<T>((x & m0) | (y & m1) | (z & m2));
        const U dx0 = (y & m0) | (z & m1) | (x & m2), dy0 = (z & m0) | (x & m1) | (y & m2);
        const U neg = U(0) - U(dz < T(0));
        const T dx = std::bit_cast<T>((dy0 & neg) | (dx0 & ~neg)), dy = std::bit_cast<T>((dx0 & neg) | (dy0 & ~neg));
        const detail::FrameAxes f = detail::FrameAxes::of(detail::FrameAxes::largest(xy, xz, yz), (neg & 1u) != 0);
        kx = f.kx, ky = f.ky, kz = f.kz;
        sx = dx / dz;
        sy = dy / dz;
        sz = T(1) / dz;
    }
};

// Result of one ray-triangle test: t and barycentrics (u, v) with P = (1-u-v) p0 + u p1 + v p2.
template <class T>
struct TriangleHit {
    T t, u, v;
};

// Watertight test. Returns true and fills `out` when the ray hits the triangle with tmin < t < tmax.
// Degenerate (zero-area) triangles have det == 0 and never hit.
template <class T>
[[nodiscard]] inline bool intersect_triangle(const WatertightRay<T>& r, const Triangle<T>& tri, T tmin, T tmax,
                                             TriangleHit<T>& out) {
    const auto kx = static_cast<std::size_t>(r.kx), ky = static_cast<std::size_t>(r.ky),
               kz = static_cast<std::size_t>(r.kz);
    const Vec3<T> a = tri.p0 - r.org, b = tri.p1 - r.org, c = tri.p2 - r.org;
    const T ax = a[kx] - r.sx * a[kz], ay = a[ky] - r.sy * a[kz];
    const T bx = b[kx] - r.sx * b[kz], by = b[ky] - r.sy * b[kz];
    const T cx = c[kx] - r.sx * c[kz], cy = c[ky] - r.sy * c[kz];

    // Edge functions: U for edge (b, c), V for (c, a), W for (a, b), in the wider type E.
    using E = detail::edge_type<T>;
    const E u = detail::difference_of_products(E(cx), E(by), E(cy), E(bx));
    const E v = detail::difference_of_products(E(ax), E(cy), E(ay), E(cx));
    const E w = detail::difference_of_products(E(bx), E(ay), E(by), E(ax));
    if ((u < E(0) || v < E(0) || w < E(0)) && (u > E(0) || v > E(0) || w > E(0))) return false;
    const E det = u + v + w;
    if (det == E(0)) return false;

    const E az = E(r.sz) * E(a[kz]), bz = E(r.sz) * E(b[kz]), cz = E(r.sz) * E(c[kz]);
    const E inv_det = E(1) / det;
    const T t = static_cast<T>((u * az + v * bz + w * cz) * inv_det);
    if (!(t > tmin && t < tmax)) return false;  // also rejects NaN
    out = {t, static_cast<T>(v * inv_det), static_cast<T>(w * inv_det)};
    return true;
}

}  // namespace boxwood
