#pragma once
// Robust, conservative ray-box slab test.
//
// Reference: T. Ize, "Robust BVH Ray Traversal", JCGT 2(2), 2013.
//
// Rounding: with the reciprocal precomputed, each slab distance t = (b - o) * inv carries at most three
// roundings (the subtraction, the reciprocal, the product), so the computed value is within a factor
// (1 +- gamma(3)) of the exact one, gamma(n) = n u / (1 - n u), u the unit roundoff. Scaling the far
// distance by (1 + 2 gamma(3)) therefore keeps every exact intersection interval inside the computed one:
// no box that the exact ray touches is ever culled (the test may accept a box it only grazes). A far
// distance behind the origin (t < 0, reachable when tmin < 0) is scaled by (1 - 2 gamma(3)) instead, so
// that it too moves towards +inf: scaling it by (1 + 2 gamma(3)) would narrow the interval and cull flat
// boxes (entry == exit) behind the origin.
//
// Zero direction components: 1/(+-0) = +-inf, so t = (b - o) * inv is +-inf (the slab is all or nothing,
// which is exact) or NaN when b == o exactly (the origin lies on that slab's plane). The min/max below keep
// the accumulator when the candidate is NaN, so such a slab is treated as unbounded: conservative again.
#include <cstddef>
#include <limits>

#include "boxwood/math/aabb.hpp"
#include "boxwood/math/ray.hpp"

namespace boxwood {

template <class T>
inline constexpr T gamma_bound(int n) {
    constexpr T u = std::numeric_limits<T>::epsilon() * T(0.5);
    return (T(n) * u) / (T(1) - T(n) * u);
}

// Everything about a ray that the slab test needs, computed once per ray.
template <class T>
struct RayBoxPrecomputed {
    Vec3<T> org;
    Vec3<T> inv_dir;
    // For each axis, 0 if the direction is non-negative (near plane = lo) else 1 (near plane = hi).
    int octant[3];

    explicit RayBoxPrecomputed(const Ray<T>& r) : org(r.org) {
        for (int a = 0; a < 3; ++a) {
            inv_dir[a] = T(1) / r.dir[a];
            octant[a] = std::signbit(inv_dir[a]) ? 1 : 0;
        }
    }
};

// Returns the entry distance into the box clipped to [tmin, tmax], or +inf when the ray misses it.
// Always inlined: GCC otherwise leaves it a call in the binary traversal, which in a Scene's TLAS walk was
// 16% of the samples on its own (inlined: 4-9% more diffuse rays through a 1,000-instance scene).
// `far_scale` is 1 + 2 gamma(3) for t >= 0 and 1 - 2 gamma(3) for t < 0: it always widens the interval.
template <class T>
[[nodiscard]] [[gnu::always_inline]] inline T intersect_box(const RayBoxPrecomputed<T>& r, const Aabb<T>& box, T tmin, T tmax) {
    constexpr T far_scale = T(1) + T(2) * gamma_bound<T>(3);
    constexpr T far_scale_behind = T(1) - T(2) * gamma_bound<T>(3);
    T tn = tmin, tf = tmax;
    for (int a = 0; a < 3; ++a) {
        const T near_plane = r.octant[a] ? box.hi[a] : box.lo[a];
        const T far_plane = r.octant[a] ? box.lo[a] : box.hi[a];
        const T t0 = (near_plane - r.org[a]) * r.inv_dir[a];
        const T t1_raw = (far_plane - r.org[a]) * r.inv_dir[a];
        const T t1 = t1_raw * (t1_raw < T(0) ? far_scale_behind : far_scale);  // NaN stays NaN
        tn = t0 > tn ? t0 : tn;  // NaN candidate keeps the accumulator
        tf = t1 < tf ? t1 : tf;
    }
    return tn <= tf ? tn : std::numeric_limits<T>::infinity();
}

}  // namespace boxwood
