#pragma once
// The protocol's camera and diffuse rays in C++, for the benchmark programs that trace them (wide_bench.cpp,
// wide_cut_bench.cpp): camera rays as workloads.camera_rays computes them (in double); diffuse rays as
// workloads.diffuse_rays builds them (one cosine-weighted bounce per camera hit about the normal facing the
// camera, offset by offset_epsilon, Malley's method and Duff et al.'s frame) but drawn from
// std::mt19937_64(1), not NumPy's generator: the same distribution, not the same rays.
#include <algorithm>
#include <chrono>
#include <cmath>
#include <functional>
#include <random>
#include <vector>

#include "boxwood/mesh_bvh.hpp"

using namespace boxwood;
using D3 = Vec3<double>;

inline D3 to_d(const Vec3<float>& v) { return {v.x, v.y, v.z}; }
inline Vec3<float> to_f(const D3& v) { return {float(v.x), float(v.y), float(v.z)}; }

inline std::vector<Ray<float>> camera_rays(const Aabb<float>& box, int w, int h) {
    const D3 lo = to_d(box.lo), hi = to_d(box.hi), centre = (lo + hi) * 0.5;
    double half = length(hi - lo) / 2;
    if (half == 0) half = 1;
    const D3 eye = centre + D3{0.9, 0.6, 1.4} * (half * 1.6);
    const D3 fwd = normalize(centre - eye);
    D3 right = cross(fwd, D3{0, 1, 0});
    if (length(right) < 1e-6) right = cross(fwd, D3{0, 0, 1});
    right = normalize(right);
    const D3 up = cross(right, fwd);
    const double pixel = std::tan(60.0 * M_PI / 180 / 2) / (std::min(w, h) / 2.0);
    std::vector<Ray<float>> rays;
    rays.reserve(std::size_t(w) * std::size_t(h));
    for (int j = 0; j < h; ++j)
        for (int i = 0; i < w; ++i) {
            const double x = (i + 0.5 - w / 2.0) * pixel, y = (h / 2.0 - (j + 0.5)) * pixel;
            rays.push_back({to_f(eye), 0, to_f(normalize(fwd + right * x + up * y)), INFINITY});
        }
    return rays;
}

inline std::vector<Ray<float>> diffuse_rays(const std::vector<Triangle<float>>& tris, const Aabb<float>& box,
                                            const std::vector<Ray<float>>& cam, const std::vector<Hit<float>>& hits) {
    const D3 lo = to_d(box.lo), hi = to_d(box.hi);
    const double mag = std::max({std::abs(lo.x), std::abs(lo.y), std::abs(lo.z), std::abs(hi.x), std::abs(hi.y), std::abs(hi.z)});
    const double eps = std::max(1e-4 * length(hi - lo), std::ldexp(mag, -16));
    std::mt19937_64 rng(1);
    std::uniform_real_distribution<double> u01(0, 1);
    std::vector<Ray<float>> out;
    for (std::size_t i = 0; i < cam.size(); ++i) {
        if (!hits[i].found()) continue;
        const D3 o = to_d(cam[i].org), d = to_d(cam[i].dir), p = o + d * double(hits[i].t);
        const Triangle<float>& t = tris[hits[i].prim];
        D3 n = cross(to_d(t.p1) - to_d(t.p0), to_d(t.p2) - to_d(t.p0));
        n = length(n) > 0 ? normalize(n) : normalize(-d);
        if (dot(n, d) > 0) n = -n;
        const double u1 = u01(rng), u2 = u01(rng), r = std::sqrt(u1), phi = 2 * M_PI * u2;
        const double sign = n.z >= 0 ? 1 : -1, a = -1 / (sign + n.z), b = n.x * n.y * a;
        const D3 tangent{1 + sign * n.x * n.x * a, sign * b, -sign * n.x}, bitangent{b, sign + n.y * n.y * a, -n.y};
        const D3 dir = normalize(tangent * (r * std::cos(phi)) + bitangent * (r * std::sin(phi)) + n * std::sqrt(1 - u1));
        out.push_back({to_f(p + n * eps), 0, to_f(dir), INFINITY});
    }
    return out;
}

inline double seconds(const std::function<void()>& f) {
    const auto t0 = std::chrono::steady_clock::now();
    f();
    return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}
