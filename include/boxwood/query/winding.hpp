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
// Evaluation accumulates in double for float meshes (the solid angles near a surface need it). A float mesh's
// 8-wide form gets expansions of its own, one per child of each wide node (WindingData::wide), which the AVX-512
// kernel evaluates eight children at a time; the binary tree's serve double meshes and other CPUs. By default
// only the form this CPU's kernel reads is built (WindingForms).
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
#include "boxwood/primitive/triangle_block.hpp"
#include "boxwood/simd/cpu.hpp"
#include "boxwood/traverse/batch.hpp"

#if BOXWOOD_X86
#include <immintrin.h>
#endif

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
    // The same expansions for the children of a float mesh's 8-wide form (mesh.wide), SoA per node:
    // wide[n] lane l is node n's child l (an empty lane has radius -1). What the AVX-512 kernel reads; empty
    // for double meshes and meshes without a wide form.
    struct WideExpansions {
        float center[3][8], radius[8], normal_sum[3][8], trace[8], moment[9][8];
    };
    std::vector<WideExpansions> wide;

    [[nodiscard]] std::size_t bytes() const { return expansions.size() * sizeof(Expansion) + wide.size() * sizeof(WideExpansions); }
};

// Which expansions build_winding_data makes.
//  - used (the default): those winding_number reads on this CPU: the wide form's alone for a float mesh with a
//    wide form where the CPU has AVX-512 (the dragon's: 25 MB instead of 86 MB with both), else the binary tree's.
//  - binary: the binary tree's alone, so winding_number runs the binary kernel on any CPU.
//  - both: the two (winding_number reads the wide ones where it can).
enum class WindingForms { used, binary, both };

// Query-time accuracy of the fast winding number.
template <class T>
struct WindingConfig {
    // Expand a node when the query is farther than beta * radius from its centre. Default 2 (Barill et al.'s
    // choice); larger is more accurate and slower; inf disables the expansion (exact). Must be > 0.
    T beta = T(2);
};

namespace detail {
// Whether this CPU runs the wide winding kernel (winding_wide_avx512).
[[nodiscard]] inline bool wide_winding_runs() {
#if BOXWOOD_X86
    return resolve(Isa::best) == Isa::avx512;
#else
    return false;
#endif
}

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

namespace detail {
// An expansion in double while it is built: centre, area-weighted normal sum, total area (the weight for
// re-centring), radius and first moment.
struct WindingWork {
    Vec3<double> center, normal_sum;
    double radius = 0, area = 0;
    std::array<double, 9> moment{};
};

// The expansion of the triangles each(f) hands to f(p0, p1, p2) (in double): about their area-weighted centroid
// (`fallback` where they have no area), the radius reaching every vertex.
template <class Each>
[[nodiscard]] WindingWork triangles_expansion(Each&& each, const Vec3<double>& fallback) {
    using E = double;
    WindingWork w;
    Vec3<E> weighted{};
    each([&](const Vec3<E>& p0, const Vec3<E>& p1, const Vec3<E>& p2) {
        const Vec3<E> an = cross(p1 - p0, p2 - p0) * 0.5;
        const E a = length(an);
        w.normal_sum = w.normal_sum + an;
        w.area += a;
        weighted = weighted + (p0 + p1 + p2) * (a / 3.0);
    });
    w.center = w.area > 0 ? weighted * (1.0 / w.area) : fallback;
    each([&](const Vec3<E>& p0, const Vec3<E>& p1, const Vec3<E>& p2) {
        w.radius = std::max({w.radius, length(p0 - w.center), length(p1 - w.center), length(p2 - w.center)});
        const Vec3<E> an = cross(p1 - p0, p2 - p0) * 0.5;
        const Vec3<E> d = (p0 + p1 + p2) * (1.0 / 3.0) - w.center;
        for (std::size_t x = 0; x < 3; ++x)
            for (std::size_t y = 0; y < 3; ++y) w.moment[x * 3 + y] += an[x] * d[y];
    });
    return w;
}

// The expansion of a node from its children's (`count` of them), re-centred: M_parent = sum_child M_child +
// N_child (c_child - c_parent)^T; the radius capped by the distance from the centre to the corners of the
// node's box [lo, hi] (whose centre is the fallback where the children have no area).
[[nodiscard]] inline WindingWork combined_expansion(const WindingWork* const* kids, std::size_t count, const Vec3<double>& lo,
                                                    const Vec3<double>& hi) {
    WindingWork w;
    Vec3<double> weighted{};
    for (std::size_t k = 0; k < count; ++k) {
        w.area += kids[k]->area;
        w.normal_sum = w.normal_sum + kids[k]->normal_sum;
        weighted = weighted + kids[k]->center * kids[k]->area;
    }
    w.center = w.area > 0 ? weighted * (1.0 / w.area) : (lo + hi) * 0.5;
    for (std::size_t k = 0; k < count; ++k) {
        const WindingWork& c = *kids[k];
        const Vec3<double> shift = c.center - w.center;
        for (std::size_t x = 0; x < 3; ++x)
            for (std::size_t y = 0; y < 3; ++y) w.moment[x * 3 + y] += c.moment[x * 3 + y] + c.normal_sum[x] * shift[y];
        w.radius = std::max(w.radius, length(shift) + c.radius);
    }
    w.radius = std::min(w.radius, length(max(hi - w.center, w.center - lo)));
    return w;
}

// The expansion stored in T. Rounding the centre to T moves it; the radius grows by that much (and rounds up)
// so it stays a bound.
template <class T>
[[nodiscard]] typename WindingData<T>::Expansion rounded_expansion(const WindingWork& w) {
    typename WindingData<T>::Expansion x;
    x.center = {T(w.center.x), T(w.center.y), T(w.center.z)};
    const double r = w.radius + length(widen_vec<double>(x.center) - w.center);
    x.radius = T(r);
    if (double(x.radius) < r) x.radius = std::nextafter(x.radius, std::numeric_limits<T>::infinity());
    x.normal_sum = {T(w.normal_sum.x), T(w.normal_sum.y), T(w.normal_sum.z)};
    for (std::size_t j = 0; j < 9; ++j) x.moment[j] = T(w.moment[j]);
    return x;
}

// The expansions of the wide form's children, bottom-up from its blocks, as the binary tree's from its leaves;
// writes node `word`'s lanes into out[word] and returns the expansion of the subtree under `word` (box: its box).
// With a pool, the node's children's subtrees are built as tasks (each writes only its own nodes' entries).
inline WindingWork wide_expansion(const WideMeshBvh<WideNode<8>>& tree, std::uint32_t word, const Aabb<float>& box,
                                  std::vector<typename WindingData<float>::WideExpansions>& out,
                                  ThreadPool* pool = nullptr) {
    using E = double;
    const Vec3<E> lo = widen_vec<E>(box.lo), hi = widen_vec<E>(box.hi);
    if (wide::is_leaf(word)) {
        return triangles_expansion(
            [&](auto&& f) {
                for (std::uint32_t b = wide::leaf_first(word), e = b + wide::leaf_count(word); b < e; ++b)
                    for (unsigned l = 0; l < 4; ++l)
                        if (tree.blocks[b].prim[l] != invalid_id) {
                            const Triangle<float> t = tree.blocks[b].triangle(l);
                            f(widen_vec<E>(t.p0), widen_vec<E>(t.p1), widen_vec<E>(t.p2));
                        }
            },
            (lo + hi) * 0.5);
    }
    const WideNode<8>& node = tree.nodes[word];
    WindingWork kids[8];
    parallel_for(pool, 0, 8, 1, [&](std::size_t b, std::size_t e) {
        for (std::size_t l = b; l < e; ++l)
            if (node.child[l] != wide::empty_child) kids[l] = wide_expansion(tree, node.child[l], node.box(l), out);
    });
    const WindingWork* present[8];
    std::size_t count = 0;
    auto& x = out[word];
    for (unsigned l = 0; l < 8; ++l) {
        x.radius[l] = -1.0f;
        for (std::size_t a = 0; a < 3; ++a) x.center[a][l] = x.normal_sum[a][l] = 0.0f;
        for (std::size_t j = 0; j < 9; ++j) x.moment[j][l] = 0.0f;
        x.trace[l] = 0.0f;
        if (node.child[l] == wide::empty_child) continue;
        present[count++] = &kids[l];
        const typename WindingData<float>::Expansion r = rounded_expansion<float>(kids[l]);
        x.radius[l] = r.radius;
        for (std::size_t a = 0; a < 3; ++a) x.center[a][l] = r.center[a], x.normal_sum[a][l] = r.normal_sum[a];
        for (std::size_t j = 0; j < 9; ++j) x.moment[j][l] = r.moment[j];
        x.trace[l] = float(kids[l].moment[0] + kids[l].moment[4] + kids[l].moment[8]);
    }
    return combined_expansion(present, count, lo, hi);
}

// The root's subtrees are built in parallel on the pool (the same bytes whatever the threads).
inline std::vector<typename WindingData<float>::WideExpansions> wide_expansions(const WideMeshBvh<WideNode<8>>& tree,
                                                                              ThreadPool* pool = nullptr) {
    std::vector<typename WindingData<float>::WideExpansions> out(tree.nodes.size());
    Aabb<float> root;
    for (unsigned l = 0; l < 8; ++l)
        if (tree.nodes[0].child[l] != wide::empty_child) root.extend(tree.nodes[0].box(l));
    (void)wide_expansion(tree, 0, root, out, pool);
    return out;
}
}  // namespace detail

// Precomputes the expansions bottom-up: leaves from their triangles (in parallel), inner nodes from their
// children (moments re-centred: M_parent = sum_child M_child + N_child (c_child - c_parent)^T).
// Throws std::invalid_argument for a tree that lists a triangle more than once (a spatial-split build):
// each copy would add its solid angle again.
template <class T>
[[nodiscard]] WindingData<T> build_winding_data(const MeshBvh<T>& mesh, ThreadPool* pool = nullptr,
                                                WindingForms forms = WindingForms::used) {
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
    if constexpr (std::is_same_v<T, float>) {
        if (!mesh.wide.empty() && (forms == WindingForms::both || (forms == WindingForms::used && detail::wide_winding_runs()))) {
            out.wide = detail::wide_expansions(mesh.wide, pool);
            if (forms == WindingForms::used) return out;
        }
    }
    out.expansions.resize(bvh.nodes.size());
    if (bvh.nodes.empty()) return out;
    // Double-precision working copy per node.
    std::vector<detail::WindingWork> work(bvh.nodes.size());
    const std::vector<std::uint32_t> order = detail::preorder(bvh);
    parallel_for(pool, 0, order.size(), 1024, [&](std::size_t b, std::size_t e) {
        for (std::size_t k = b; k < e; ++k) {
            const BinaryNode<T>& n = bvh.nodes[order[k]];
            if (!n.is_leaf()) continue;
            work[order[k]] = detail::triangles_expansion(
                [&](auto&& f) {
                    for (std::uint32_t i = n.index; i < n.index + n.prim_count; ++i) {
                        const Triangle<T>& t = mesh.triangles[i];
                        f(detail::widen_vec<E>(t.p0), detail::widen_vec<E>(t.p1), detail::widen_vec<E>(t.p2));
                    }
                },
                (detail::widen_vec<E>(n.lo) + detail::widen_vec<E>(n.hi)) * 0.5);
        }
    });
    for (std::size_t k = order.size(); k-- > 0;) {
        const BinaryNode<T>& n = bvh.nodes[order[k]];
        if (n.is_leaf()) continue;
        const detail::WindingWork* kids[2] = {&work[n.index], &work[n.index + 1]};
        work[order[k]] = detail::combined_expansion(kids, 2, detail::widen_vec<E>(n.lo), detail::widen_vec<E>(n.hi));
    }
    parallel_for(pool, 0, work.size(), 1 << 14, [&](std::size_t b, std::size_t e) {
        for (std::size_t i = b; i < e; ++i) out.expansions[i] = detail::rounded_expansion<T>(work[i]);
    });
    return out;
}

namespace detail {
// Whether winding_number reads data's wide expansions for this mesh (else the binary tree's).
template <class T>
[[nodiscard]] bool reads_wide(const MeshBvh<T>& mesh, const WindingData<T>& data) {
    if constexpr (std::is_same_v<T, float>)
        return !data.wide.empty() && data.wide.size() == mesh.wide.nodes.size() && wide_winding_runs();
    return false;
}

template <class T>
void check_winding(const MeshBvh<T>& mesh, const WindingData<T>& data, const WindingConfig<T>& config) {
    if (data.expansions.size() != mesh.bvh.nodes.size() && !reads_wide(mesh, data)) {
        if (data.expansions.empty() && !data.wide.empty())
            throw std::invalid_argument("winding data holds only the 8-wide form's expansions, and they do not fit "
                                        "this mesh's wide form on this CPU (build it for this mesh, or with "
                                        "WindingForms::binary)");
        throw std::invalid_argument("winding data was built for another tree (expansions.size() != nodes.size())");
    }
    if (!(config.beta > T(0))) throw std::invalid_argument("WindingConfig::beta must be > 0");
}
}  // namespace detail

#if BOXWOOD_X86
namespace detail {
// atan2(y, x) in eight double lanes (AVX-512), within a few ulps of std::atan2 where x and y are finite and not
// both zero; the other lanes are set in `fallback` (and hold no meaning) for the caller to take std::atan2's.
// The octant symmetries bring the angle to atan(t), t = min(|x|, |y|) / max(|x|, |y|) in [0, 1]; then
// atan t = phi + atan((t - tan phi) / (1 + t tan phi)) about phi = 0, pi/8 or pi/4 leaves |u| <= tan(pi/16),
// where the odd Taylor series of atan u to u^21 is within 3e-18 (the next term, |u|^23 / 23).
BOXWOOD_TARGET_AVX512 inline __m512d atan2_pd8(__m512d y, __m512d x, __mmask8& fallback) {
    const __m512d zero = _mm512_setzero_pd(), one = _mm512_set1_pd(1.0);
    const __m512d ax = _mm512_abs_pd(x), ay = _mm512_abs_pd(y);
    const __m512d big = _mm512_set1_pd(std::numeric_limits<double>::max());
    const __mmask8 finite = _mm512_cmp_pd_mask(ax, big, _CMP_LE_OQ) & _mm512_cmp_pd_mask(ay, big, _CMP_LE_OQ);
    // (The zero-masked forms with every lane kept: GCC 12's unmasked ones start from an undefined register.)
    const __m512d hi = _mm512_maskz_max_pd(0xFF, ax, ay), lo = _mm512_maskz_min_pd(0xFF, ax, ay);
    fallback = __mmask8(~finite | _mm512_cmp_pd_mask(hi, zero, _CMP_EQ_OQ));
    const __m512d t = _mm512_div_pd(lo, _mm512_mask_blend_pd(fallback, hi, one));
    const __mmask8 mid = _mm512_cmp_pd_mask(t, _mm512_set1_pd(0.19891236737965800691), _CMP_GT_OQ);  // tan(pi/16)
    const __mmask8 top = _mm512_cmp_pd_mask(t, _mm512_set1_pd(0.66817863791929891999), _CMP_GT_OQ);  // tan(3 pi/16)
    const __m512d c = _mm512_mask_blend_pd(top, _mm512_mask_blend_pd(mid, zero, _mm512_set1_pd(0.41421356237309504880)), one);
    const __m512d phi = _mm512_mask_blend_pd(top, _mm512_mask_blend_pd(mid, zero, _mm512_set1_pd(0.39269908169872415481)),
                                             _mm512_set1_pd(0.78539816339744830962));
    const __m512d u = _mm512_div_pd(_mm512_sub_pd(t, c), _mm512_fmadd_pd(t, c, one));
    // sum_k c_k z^k, c_k = (-1)^k / (2k + 1), k = 0..10, by Estrin's scheme (a dependency chain of five steps
    // rather than Horner's eleven: a leaf's sum waited on it).
    const __m512d z = _mm512_mul_pd(u, u), z2 = _mm512_mul_pd(z, z), z4 = _mm512_mul_pd(z2, z2), z8 = _mm512_mul_pd(z4, z4);
    auto coef = [](int k) BOXWOOD_TARGET_AVX512 { return _mm512_set1_pd((k % 2 ? -1.0 : 1.0) / double(2 * k + 1)); };
    auto pair = [&](int k) BOXWOOD_TARGET_AVX512 { return _mm512_fmadd_pd(coef(k + 1), z, coef(k)); };  // c_k + c_k+1 z
    const __m512d r0 = _mm512_fmadd_pd(pair(2), z2, pair(0)), r1 = _mm512_fmadd_pd(pair(6), z2, pair(4)),
                  r2 = _mm512_fmadd_pd(coef(10), z2, pair(8));
    const __m512d poly = _mm512_fmadd_pd(r2, z8, _mm512_fmadd_pd(r1, z4, r0));
    __m512d r = _mm512_add_pd(phi, _mm512_mul_pd(u, poly));
    r = _mm512_mask_sub_pd(r, _mm512_cmp_pd_mask(ay, ax, _CMP_GT_OQ), _mm512_set1_pd(std::numbers::pi / 2), r);
    r = _mm512_mask_sub_pd(r, _mm512_cmp_pd_mask(x, zero, _CMP_LT_OQ), _mm512_set1_pd(std::numbers::pi), r);
    // r >= 0 here: y's sign bit onto it (atan2(-0, x) is -0 or -pi).
    const __m512i sign = _mm512_and_si512(_mm512_castpd_si512(y), _mm512_set1_epi64(std::int64_t(0x8000000000000000ull)));
    return _mm512_castsi512_pd(_mm512_or_si512(_mm512_castpd_si512(r), sign));
}

// The solid angles of two blocks' eight triangles at q (lanes 0-3 from a, 4-7 from b; solid_angle's
// expressions lane for lane) over the lanes in `lanes`: added lane by lane to `sum`, but for lanes left to
// std::atan2, whose angles are summed in the result.
BOXWOOD_TARGET_AVX512 inline double block_pair_solid_angles(const TriangleBlock& a, const TriangleBlock& b, unsigned lanes,
                                                            const __m512d* q, __m512d& sum) {
    __m512d v[3][3];
    for (int k = 0; k < 3; ++k)
        for (int axis = 0; axis < 3; ++axis) {
            v[k][axis] = _mm512_sub_pd(_mm512_maskz_cvtps_pd(0xFF, block_pair_row(a, b, k, axis)), q[axis]);
        }
    auto dot = [](const __m512d* x, const __m512d* y) BOXWOOD_TARGET_AVX512 {
        return _mm512_add_pd(_mm512_add_pd(_mm512_mul_pd(x[0], y[0]), _mm512_mul_pd(x[1], y[1])), _mm512_mul_pd(x[2], y[2]));
    };
    const __m512d la = _mm512_maskz_sqrt_pd(0xFF, dot(v[0], v[0])), lb = _mm512_maskz_sqrt_pd(0xFF, dot(v[1], v[1])),
                  lc = _mm512_maskz_sqrt_pd(0xFF, dot(v[2], v[2]));
    const __m512d bc[3] = {_mm512_sub_pd(_mm512_mul_pd(v[1][1], v[2][2]), _mm512_mul_pd(v[1][2], v[2][1])),
                           _mm512_sub_pd(_mm512_mul_pd(v[1][2], v[2][0]), _mm512_mul_pd(v[1][0], v[2][2])),
                           _mm512_sub_pd(_mm512_mul_pd(v[1][0], v[2][1]), _mm512_mul_pd(v[1][1], v[2][0]))};
    const __m512d num = dot(v[0], bc);
    const __m512d den = _mm512_add_pd(_mm512_add_pd(_mm512_add_pd(_mm512_mul_pd(_mm512_mul_pd(la, lb), lc), _mm512_mul_pd(dot(v[0], v[1]), lc)),
                                                    _mm512_mul_pd(dot(v[0], v[2]), lb)),
                                      _mm512_mul_pd(dot(v[1], v[2]), la));
    __mmask8 fallback;
    const __m512d angle = atan2_pd8(num, den, fallback);
    sum = _mm512_mask_add_pd(sum, __mmask8(lanes & ~unsigned(fallback)), sum, _mm512_add_pd(angle, angle));
    double rest_sum = 0.0;
    if (const unsigned rest = lanes & unsigned(fallback)) {
        alignas(64) double n8[8], d8[8];
        _mm512_store_pd(n8, num);
        _mm512_store_pd(d8, den);
        for (unsigned m = rest; m; m &= m - 1) rest_sum += 2.0 * std::atan2(n8[__builtin_ctz(m)], d8[__builtin_ctz(m)]);
    }
    return rest_sum;
}

// winding_number over the 8-wide form (AVX-512): a node's eight children tested and, where far, expanded at
// once in zmm registers of doubles, the binary traversal's expressions lane for lane (from the wide
// children's own expansions, so the cut differs: the same accuracy, not the same bits); near leaves summed
// exactly, eight triangles at a time (block_pair_solid_angles, with atan2_pd8 for std::atan2: on the
// architectural scenes a query sums 40-250 triangles exactly, their big triangles keeping many nodes near).
// About 50 expansions and 50 opened nodes a query on the bunny's binary tree, one at a time.
BOXWOOD_TARGET_AVX512 inline float winding_wide_avx512(const WideMeshBvh<WideNode<8>>& tree,
                                                       const std::vector<typename WindingData<float>::WideExpansions>& x,
                                                       const Vec3<float>& p, float beta) {
    using E = double;
    const Vec3<E> q = widen_vec<E>(p);
    const __m512d qx = _mm512_set1_pd(q.x), qy = _mm512_set1_pd(q.y), qz = _mm512_set1_pd(q.z);
    const __m512d qv[3] = {qx, qy, qz};
    const __m512d beta2 = _mm512_set1_pd(E(beta) * E(beta)), zero = _mm512_setzero_pd(), three = _mm512_set1_pd(3.0);
    // (The zero-masked conversions with every lane kept: GCC 12's unmasked ones warn under -Wall.)
    auto load = [&](const float* v) BOXWOOD_TARGET_AVX512 { return _mm512_maskz_cvtps_pd(0xFF, _mm256_loadu_ps(v)); };
    __m512d far_sum = zero, angle_lanes = zero;
    E angles = 0;
    std::uint32_t stack[8 * (max_tree_depth + 1)];
    std::size_t size = 0;
    stack[size++] = 0;  // the root: always an inner node
    while (size > 0) {
        const std::uint32_t n = stack[--size];
        const auto& e = x[n];
        const __m512d rx = _mm512_sub_pd(load(e.center[0]), qx), ry = _mm512_sub_pd(load(e.center[1]), qy),
                      rz = _mm512_sub_pd(load(e.center[2]), qz);
        const __m512d r2 = _mm512_add_pd(_mm512_add_pd(_mm512_mul_pd(rx, rx), _mm512_mul_pd(ry, ry)), _mm512_mul_pd(rz, rz));
        const __m512d radius = load(e.radius);
        const __mmask8 valid = _mm512_cmp_pd_mask(radius, zero, _CMP_GE_OQ);
        const __mmask8 far = valid & _mm512_cmp_pd_mask(r2, _mm512_mul_pd(_mm512_mul_pd(beta2, radius), radius), _CMP_GT_OQ);
        if (far) {
            const __m512d inv = _mm512_div_pd(_mm512_set1_pd(1.0), _mm512_maskz_sqrt_pd(0xFF, r2));
            const __m512d inv3 = _mm512_mul_pd(_mm512_mul_pd(inv, inv), inv), inv5 = _mm512_mul_pd(_mm512_mul_pd(inv3, inv), inv);
            const __m512d r[3] = {rx, ry, rz};
            const __m512d dn = _mm512_add_pd(_mm512_add_pd(_mm512_mul_pd(rx, load(e.normal_sum[0])), _mm512_mul_pd(ry, load(e.normal_sum[1]))),
                                             _mm512_mul_pd(rz, load(e.normal_sum[2])));
            __m512d rmr = zero;
            for (int a = 0; a < 3; ++a)
                for (int b = 0; b < 3; ++b) rmr = _mm512_add_pd(rmr, _mm512_mul_pd(_mm512_mul_pd(r[a], load(e.moment[a * 3 + b])), r[b]));
            const __m512d term = _mm512_sub_pd(_mm512_add_pd(_mm512_mul_pd(dn, inv3), _mm512_mul_pd(load(e.trace), inv3)),
                                               _mm512_mul_pd(_mm512_mul_pd(three, rmr), inv5));
            far_sum = _mm512_mask_add_pd(far_sum, far, far_sum, term);
        }
        const WideNode<8>& node = tree.nodes[n];
        for (unsigned near = unsigned(valid & ~far); near; near &= near - 1) {
            const std::uint32_t c = node.child[__builtin_ctz(near)];
            if (!wide::is_leaf(c)) {
                stack[size++] = c;
                continue;
            }
            // The leaf's blocks two at a time (an odd last one in the low lanes), padding lanes left out.
            for (std::uint32_t b = wide::leaf_first(c), end = b + wide::leaf_count(c); b < end; b += 2) {
                const TriangleBlock& first = tree.blocks[b];
                const TriangleBlock& second = b + 1 < end ? tree.blocks[b + 1] : first;
                const unsigned lanes = first.lane_mask() | (b + 1 < end ? second.lane_mask() << 4 : 0u);
                angles += block_pair_solid_angles(first, second, lanes, qv, angle_lanes);
            }
        }
    }
    alignas(64) E lanes[8], exact[8];
    _mm512_store_pd(lanes, far_sum);
    _mm512_store_pd(exact, angle_lanes);
    const E far_total = ((lanes[0] + lanes[1]) + (lanes[2] + lanes[3])) + ((lanes[4] + lanes[5]) + (lanes[6] + lanes[7]));
    angles += ((exact[0] + exact[1]) + (exact[2] + exact[3])) + ((exact[4] + exact[5]) + (exact[6] + exact[7]));
    return float((angles + far_total) / (4.0 * std::numbers::pi));
}
}  // namespace detail
#endif

// The generalized winding number of `mesh` at p (1 inside, 0 outside a closed outward-oriented mesh). On a
// float mesh with a wide form, where the CPU has AVX-512, over the wide form's expansions (WindingData::wide).

template <class T>
[[nodiscard]] T winding_number(const MeshBvh<T>& mesh, const WindingData<T>& data, const Vec3<T>& p,
                               const WindingConfig<T>& config = {}) {
    detail::check_winding(mesh, data, config);
#if BOXWOOD_X86
    if constexpr (std::is_same_v<T, float>) {
        if (detail::reads_wide(mesh, data)) return detail::winding_wide_avx512(mesh.wide, data.wide, p, config.beta);
    }
#endif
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
    parallel_for(pool, 0, points.size(), options.chunk_for(points.size()), [&](std::size_t b, std::size_t e) {
        for (std::size_t i = b; i < e; ++i) out[i] = winding_number(mesh, data, points[i], config);
    }, options.threads);
}

}  // namespace boxwood
