#pragma once
// Brute-force references for the point queries (closest point, k nearest, winding number, all hits along a
// ray) and the point sets they are tested on. Every triangle is visited; the winding number is summed in long
// double.
#include <algorithm>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <numbers>
#include <random>
#include <span>
#include <vector>

#include "boxwood/primitive/point_triangle.hpp"
#include "boxwood/math/ray.hpp"

namespace boxwood::test {

// Squared distance from p to every triangle, by the library's triangle test (the tree is what is checked).
template <class T>
std::vector<T> all_distances_squared(std::span<const Triangle<T>> tris, const Vec3<T>& p) {
    std::vector<T> d(tris.size());
    for (std::size_t i = 0; i < tris.size(); ++i) d[i] = closest_point_on_triangle(p, tris[i]).distance_squared;
    return d;
}

// Minimum squared distance and the lowest index attaining it (invalid_id when tris is empty).
template <class T>
std::pair<T, std::uint32_t> oracle_closest(std::span<const Triangle<T>> tris, const Vec3<T>& p) {
    T best = std::numeric_limits<T>::infinity();
    std::uint32_t id = invalid_id;
    for (std::size_t i = 0; i < tris.size(); ++i) {
        const T d = closest_point_on_triangle(p, tris[i]).distance_squared;
        if (d < best) { best = d; id = std::uint32_t(i); }
    }
    return {best, id};
}

// Exact generalized winding number in long double (van Oosterom & Strackee per triangle).
template <class T>
long double oracle_winding(std::span<const Triangle<T>> tris, const Vec3<T>& p) {
    using L = long double;
    auto w = [&](const Vec3<T>& x) { return Vec3<L>{L(x.x) - L(p.x), L(x.y) - L(p.y), L(x.z) - L(p.z)}; };
    L sum = 0;
    for (const Triangle<T>& t : tris) {
        const Vec3<L> a = w(t.p0), b = w(t.p1), c = w(t.p2);
        const L la = std::sqrt(dot(a, a)), lb = std::sqrt(dot(b, b)), lc = std::sqrt(dot(c, c));
        sum += 2 * std::atan2(dot(a, cross(b, c)), la * lb * lc + dot(a, b) * lc + dot(a, c) * lb + dot(b, c) * la);
    }
    return sum / (4 * std::numbers::pi_v<long double>);
}

// Query points around a mesh: uniform in its box enlarged 1.2x, near the surface (triangle points pushed off
// by a small random offset), exactly on it (vertices, edge midpoints, face points), and far away.
template <class T>
std::vector<Vec3<T>> query_points_around(std::span<const Triangle<T>> tris, std::size_t n, std::uint32_t seed) {
    std::mt19937 rng(seed);
    std::uniform_real_distribution<T> u(0, 1);
    Aabb<T> box;
    for (const auto& t : tris) box.extend(t.bounds());
    const Vec3<T> c = box.center(), e = box.extent();
    const T diag = length(e);
    std::vector<Vec3<T>> out;
    std::uniform_int_distribution<std::size_t> pick(0, tris.size() - 1);
    for (std::size_t i = 0; i < n; ++i) {
        const Triangle<T>& t = tris[pick(rng)];
        T a = u(rng), b = u(rng);
        if (a + b > 1) { a = 1 - a; b = 1 - b; }
        const Vec3<T> on = t.p0 + (t.p1 - t.p0) * a + (t.p2 - t.p0) * b;
        const Vec3<T> jitter{u(rng) - T(0.5), u(rng) - T(0.5), u(rng) - T(0.5)};
        switch (i % 8) {
            case 0: case 1: case 2:
                out.push_back(c + Vec3<T>{(u(rng) - T(0.5)) * e.x, (u(rng) - T(0.5)) * e.y, (u(rng) - T(0.5)) * e.z} * T(1.2));
                break;
            case 3: out.push_back(on + jitter * (diag * T(1e-3))); break;
            case 4: out.push_back(on); break;
            case 5: out.push_back(i % 16 < 8 ? t.p1 : (t.p0 + t.p2) * T(0.5)); break;
            case 6: out.push_back(c + jitter * (diag * T(40))); break;
            default: out.push_back(on + jitter * (diag * T(0.05))); break;
        }
    }
    return out;
}

}  // namespace boxwood::test
