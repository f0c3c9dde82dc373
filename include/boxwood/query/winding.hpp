#pragma once
// Generalized winding numbers of a triangle mesh, computed hierarchically (fast winding numbers).
//
// References:
//  - A. Jacobson, L. Kavan, O. Sorkine-Hornung, "Robust Inside-Outside Segmentation using Generalized Winding
//    Numbers", SIGGRAPH 2013: w(q) = sum over triangles of their signed solid angle at q / (4 pi); 1 inside and
//    0 outside a closed, outward-oriented surface, and a smooth fraction near holes, so thresholding at 1/2
//    classifies points robustly on open, non-manifold and self-intersecting meshes.
//  - G. Barill, N. Dickson, R. Schmidt, D. Levin, A. Jacobson, "Fast Winding Numbers for Soups and Clouds",
//    SIGGRAPH 2018: far from a node's triangles their contribution is a Taylor expansion of the dipole kernel
//    g(x) = (x - q) / (4 pi |x - q|^3) about the node's area-weighted centre c, precomputed per node. A node is
//    expanded when |q - c| > beta * r (r bounds the distance from c to the node's triangles); otherwise its
//    children are visited, and leaves near q are summed exactly.
//  - A. van Oosterom, J. Strackee, "The Solid Angle of a Plane Triangle", IEEE TBME 30(2), 1983: the exact
//    solid angle as 2 atan2(a.(b x c), |a||b||c| + (a.b)|c| + (a.c)|b| + (b.c)|a|).
//
// This implements Barill's terms of order 0 (the dipole: sum of area-weighted normals N) and order 1 (the
// matrix M = sum_t a_t n_t (c_t - c)^T), whose truncation error falls as (r / |q - c|)^3; the order-2 term is not
// implemented. With beta = 2 the error per expanded node is below about 1/8^2 of its dipole's magnitude, and
// in practice |w - exact| < 1e-3 on closed meshes (test_winding measures it); beta = inf gives the exact sum.
// Evaluation accumulates in double for float meshes (the solid angles near a surface need it).
#include <algorithm>
#include <array>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <numbers>
#include <span>
#include <stdexcept>
#include <string>
#include <vector>

#include "boxwood/build/config.hpp"
#include "boxwood/mesh_bvh.hpp"
#include "boxwood/traverse/batch.hpp"

namespace boxwood {

// The per-node expansions of a MeshBvh, node for node (expansions[i] belongs to mesh.bvh.nodes[i]).
// Build it once per mesh with build_winding_data; it stays valid as long as the mesh's tree and triangles.
template <class T>
struct WindingData {
    struct Expansion {
        Vec3<T> center;             // area-weighted centroid of the node's triangles (box centre if no area)
        T radius = T(0);            // bound on the distance from center to any point of the node's triangles
        Vec3<T> normal_sum;         // sum of area-weighted normals (1/2 of the cross products), order 0
        std::array<T, 9> moment{};  // row-major sum of (a_t n_t) (c_t - center)^T, order 1
    };
    std::vector<Expansion> expansions;

    [[nodiscard]] std::size_t bytes() const { return expansions.size() * sizeof(Expansion); }
};

// Query-time accuracy of the fast winding number.
template <class T>
struct WindingConfig {
    // Expand a node when the query is farther than beta * radius from its centre. Default 2 (Barill et al.'s
    // choice); larger is more accurate and slower; inf disables the expansion (exact). Must be > 0.
    T beta = T(2);
};

namespace detail {
template <class E, class T>
constexpr Vec3<E> widen_vec(const Vec3<T>& v) { return {E(v.x), E(v.y), E(v.z)}; }

// Signed solid angle of triangle (a, b, c) seen from the origin (vertices relative to the query), in double.
// Positive when the triangle's normal (by the right-hand rule) points away from the query.
inline double solid_angle(const Vec3<double>& a, const Vec3<double>& b, const Vec3<double>& c) {
    const double la = length(a), lb = length(b), lc = length(c);
    const double num = dot(a, cross(b, c));
    const double den = la * lb * lc + dot(a, b) * lc + dot(a, c) * lb + dot(b, c) * la;
    return 2.0 * std::atan2(num, den);
}

// Preorder of the tree's nodes (parents before children), by an explicit stack.
template <class T>
std::vector<std::uint32_t> preorder(const BinaryBvh<T>& bvh) {
    std::vector<std::uint32_t> order;
    if (bvh.nodes.empty()) return order;
    order.reserve(bvh.nodes.size());
    std::vector<std::uint32_t> stack{0};
    while (!stack.empty()) {
        const std::uint32_t i = stack.back();
        stack.pop_back();
        order.push_back(i);
        const BinaryNode<T>& n = bvh.nodes[i];
        if (!n.is_leaf()) {
            stack.push_back(n.index + 1);
            stack.push_back(n.index);
        }
    }
    return order;
}
}  // namespace detail

// Precomputes the expansions bottom-up: leaves from their triangles (in parallel), inner nodes from their
// children (moments re-centred: M_parent = sum_child M_child + N_child (c_child - c_parent)^T).
// Throws std::invalid_argument for a tree that lists a triangle more than once (a spatial-split build):
// each copy would add its solid angle again.
template <class T>
[[nodiscard]] WindingData<T> build_winding_data(const MeshBvh<T>& mesh, ThreadPool* pool = nullptr) {
    using E = double;
    const BinaryBvh<T>& bvh = mesh.bvh;
    {
        std::vector<bool> seen;
        for (std::uint32_t id : bvh.prim_ids) {
            if (id >= seen.size()) seen.resize(std::size_t(id) + 1);
            if (seen[id])
                throw std::invalid_argument("winding numbers need a tree without duplicate references (triangle " +
                                            std::to_string(id) + " is in two leaves; build without spatial splits)");
            seen[id] = true;
        }
    }
    WindingData<T> out;
    out.expansions.resize(bvh.nodes.size());
    if (bvh.nodes.empty()) return out;
    // Double-precision working copy per node, plus its total area (the weight for re-centring).
    struct Work {
        Vec3<E> center, normal_sum;
        E radius = 0, area = 0;
        std::array<E, 9> moment{};
    };
    std::vector<Work> work(bvh.nodes.size());
    auto box_radius = [&](const BinaryNode<T>& n, const Vec3<E>& c) {
        const Vec3<E> lo = detail::widen_vec<E>(n.lo), hi = detail::widen_vec<E>(n.hi);
        const Vec3<E> far = max(hi - c, c - lo);
        return length(far);
    };
    const std::vector<std::uint32_t> order = detail::preorder(bvh);
    parallel_for(pool, 0, order.size(), 1024, [&](std::size_t b, std::size_t e) {
        for (std::size_t k = b; k < e; ++k) {
            const BinaryNode<T>& n = bvh.nodes[order[k]];
            if (!n.is_leaf()) continue;
            Work& w = work[order[k]];
            Vec3<E> weighted{};
            for (std::uint32_t i = n.index; i < n.index + n.prim_count; ++i) {
                const Triangle<T>& t = mesh.triangles[i];
                const Vec3<E> p0 = detail::widen_vec<E>(t.p0), p1 = detail::widen_vec<E>(t.p1),
                              p2 = detail::widen_vec<E>(t.p2);
                const Vec3<E> an = cross(p1 - p0, p2 - p0) * 0.5;
                const E a = length(an);
                w.normal_sum = w.normal_sum + an;
                w.area += a;
                weighted = weighted + (p0 + p1 + p2) * (a / 3.0);
            }
            w.center = w.area > 0 ? weighted * (1.0 / w.area)
                                  : (detail::widen_vec<E>(n.lo) + detail::widen_vec<E>(n.hi)) * 0.5;
            E r = 0;
            for (std::uint32_t i = n.index; i < n.index + n.prim_count; ++i) {
                const Triangle<T>& t = mesh.triangles[i];
                const Vec3<E> p0 = detail::widen_vec<E>(t.p0), p1 = detail::widen_vec<E>(t.p1),
                              p2 = detail::widen_vec<E>(t.p2);
                r = std::max({r, length(p0 - w.center), length(p1 - w.center), length(p2 - w.center)});
                const Vec3<E> an = cross(p1 - p0, p2 - p0) * 0.5;
                const Vec3<E> d = (p0 + p1 + p2) * (1.0 / 3.0) - w.center;
                for (std::size_t x = 0; x < 3; ++x)
                    for (std::size_t y = 0; y < 3; ++y) w.moment[x * 3 + y] += an[x] * d[y];
            }
            w.radius = r;
        }
    });
    for (std::size_t k = order.size(); k-- > 0;) {
        const BinaryNode<T>& n = bvh.nodes[order[k]];
        if (n.is_leaf()) continue;
        Work& w = work[order[k]];
        const Work &l = work[n.index], &r = work[n.index + 1];
        w.area = l.area + r.area;
        w.normal_sum = l.normal_sum + r.normal_sum;
        w.center = w.area > 0 ? (l.center * l.area + r.center * r.area) * (1.0 / w.area)
                              : (detail::widen_vec<E>(n.lo) + detail::widen_vec<E>(n.hi)) * 0.5;
        w.radius = 0;
        for (const Work* c : {&l, &r}) {
            const Vec3<E> shift = c->center - w.center;
            for (std::size_t x = 0; x < 3; ++x)
                for (std::size_t y = 0; y < 3; ++y)
                    w.moment[x * 3 + y] += c->moment[x * 3 + y] + c->normal_sum[x] * shift[y];
            w.radius = std::max(w.radius, length(shift) + c->radius);
        }
        w.radius = std::min(w.radius, box_radius(n, w.center));
    }
    parallel_for(pool, 0, work.size(), 1 << 14, [&](std::size_t b, std::size_t e) {
        for (std::size_t i = b; i < e; ++i) {
            const Work& w = work[i];
            auto& x = out.expansions[i];
            x.center = {T(w.center.x), T(w.center.y), T(w.center.z)};
            // Rounding the centre to T moves it; the radius grows by that much so it stays a bound.
            const Vec3<E> moved = detail::widen_vec<E>(x.center) - w.center;
            x.radius = T(w.radius + length(moved));
            if (E(x.radius) < w.radius + length(moved)) x.radius = std::nextafter(x.radius, std::numeric_limits<T>::infinity());
            x.normal_sum = {T(w.normal_sum.x), T(w.normal_sum.y), T(w.normal_sum.z)};
            for (std::size_t j = 0; j < 9; ++j) x.moment[j] = T(w.moment[j]);
        }
    });
    return out;
}

namespace detail {
template <class T>
void check_winding(const MeshBvh<T>& mesh, const WindingData<T>& data, const WindingConfig<T>& config) {
    if (data.expansions.size() != mesh.bvh.nodes.size())
        throw std::invalid_argument("winding data was built for another tree (expansions.size() != nodes.size())");
    if (!(config.beta > T(0))) throw std::invalid_argument("WindingConfig::beta must be > 0");
}
}  // namespace detail

// The generalized winding number of `mesh` at p (1 inside, 0 outside a closed outward-oriented mesh).
template <class T>
[[nodiscard]] T winding_number(const MeshBvh<T>& mesh, const WindingData<T>& data, const Vec3<T>& p,
                               const WindingConfig<T>& config = {}) {
    detail::check_winding(mesh, data, config);
    using E = double;
    const BinaryBvh<T>& bvh = mesh.bvh;
    if (bvh.nodes.empty()) return T(0);
    const Vec3<E> q = detail::widen_vec<E>(p);
    const E beta = E(config.beta);
    E sum_angles = 0, sum_far = 0;  // exact solid angles and expansion terms, both times 4 pi
    std::uint32_t stack[max_tree_depth + 1];
    std::size_t size = 0;
    stack[size++] = 0;
    while (size > 0) {
        const std::uint32_t i = stack[--size];
        const BinaryNode<T>& n = bvh.nodes[i];
        const auto& x = data.expansions[i];
        const Vec3<E> r = detail::widen_vec<E>(x.center) - q;
        const E r2 = dot(r, r);
        if (r2 > beta * beta * E(x.radius) * E(x.radius)) {
            const E inv = 1.0 / std::sqrt(r2), inv3 = inv * inv * inv, inv5 = inv3 * inv * inv;
            const Vec3<E> nsum = detail::widen_vec<E>(x.normal_sum);
            E trace = 0, rmr = 0;
            for (std::size_t a = 0; a < 3; ++a) {
                trace += E(x.moment[a * 3 + a]);
                for (std::size_t b = 0; b < 3; ++b) rmr += r[a] * E(x.moment[a * 3 + b]) * r[b];
            }
            sum_far += dot(r, nsum) * inv3 + trace * inv3 - 3.0 * rmr * inv5;
            continue;
        }
        if (n.is_leaf()) {
            for (std::uint32_t k = n.index; k < n.index + n.prim_count; ++k) {
                const Triangle<T>& t = mesh.triangles[k];
                sum_angles += detail::solid_angle(detail::widen_vec<E>(t.p0) - q, detail::widen_vec<E>(t.p1) - q,
                                                  detail::widen_vec<E>(t.p2) - q);
            }
        } else {
            stack[size++] = n.index + 1;
            stack[size++] = n.index;
        }
    }
    return T((sum_angles + sum_far) / (4.0 * std::numbers::pi));
}

// out[i] = winding_number(mesh, data, points[i], config), spread over the pool.
template <class T>
void winding_number_batch(const MeshBvh<T>& mesh, const WindingData<T>& data, std::span<const Vec3<T>> points,
                          std::span<T> out, ThreadPool* pool, const BatchOptions& options = {},
                          const WindingConfig<T>& config = {}) {
    if (out.size() != points.size())
        throw std::invalid_argument("winding_number_batch: out must have one entry per point");
    detail::check_winding(mesh, data, config);
    parallel_for(pool, 0, points.size(), options.chunk, [&](std::size_t b, std::size_t e) {
        for (std::size_t i = b; i < e; ++i) out[i] = winding_number(mesh, data, points[i], config);
    }, options.threads);
}

}  // namespace boxwood
