// query/frustum.hpp: plane extraction against the clip-space definition for both layouts and both depth
// conventions, and overlap_frustum against brute force per triangle (exact clipping of each triangle by
// all six planes), on generated meshes and a shared mesh, plus touching and degenerate cases.
#include <gtest/gtest.h>

#include <array>
#include <cmath>
#include <cstdint>
#include <random>
#include <thread>
#include <vector>

#include "boxwood/mesh_bvh.hpp"
#include "boxwood/query/frustum.hpp"
#include "boxwood/extern_templates.hpp"
#include "convert.hpp"
#include "scenes.hpp"

namespace {

using namespace boxwood;
using namespace boxwood::test;

using Mat = std::array<double, 16>;  // row-major, column vectors: clip = M p

Mat multiply(const Mat& a, const Mat& b) {
    Mat c{};
    for (int r = 0; r < 4; ++r)
        for (int k = 0; k < 4; ++k)
            for (int col = 0; col < 4; ++col) c[std::size_t(4 * r + col)] += a[std::size_t(4 * r + k)] * b[std::size_t(4 * k + col)];
    return c;
}
Mat transpose(const Mat& a) {
    Mat t{};
    for (int r = 0; r < 4; ++r)
        for (int c = 0; c < 4; ++c) t[std::size_t(4 * c + r)] = a[std::size_t(4 * r + c)];
    return t;
}

// Right-handed view looking from eye to target (y up), then a perspective projection with the depth range
// of `depth` (OpenGL's gluPerspective, or the same with z mapped to [0, w]).
Mat view_projection(Vec3<double> eye, Vec3<double> target, double fovy, double aspect, double n, double f, ClipDepth depth) {
    const Vec3<double> fw = normalize(target - eye), s = normalize(cross(fw, Vec3<double>{0, 1, 0})), u = cross(s, fw);
    const Mat view{s.x, s.y, s.z, -dot(s, eye), u.x, u.y, u.z, -dot(u, eye), -fw.x, -fw.y, -fw.z, dot(fw, eye), 0, 0, 0, 1};
    const double t = 1.0 / std::tan(fovy / 2);
    Mat proj{};
    proj[0] = t / aspect;
    proj[5] = t;
    if (depth == ClipDepth::negative_one_to_one) {
        proj[10] = (f + n) / (n - f);
        proj[11] = 2 * f * n / (n - f);
    } else {
        proj[10] = f / (n - f);
        proj[11] = f * n / (n - f);
    }
    proj[14] = -1;
    return multiply(proj, view);
}

bool clip_visible(const Mat& m, const Vec3<double>& p, ClipDepth depth) {
    double c[4];
    for (int r = 0; r < 4; ++r)
        c[r] = m[std::size_t(4 * r)] * p.x + m[std::size_t(4 * r + 1)] * p.y + m[std::size_t(4 * r + 2)] * p.z + m[std::size_t(4 * r + 3)];
    const double w = c[3];
    const double zlo = depth == ClipDepth::negative_one_to_one ? -w : 0.0;
    return -w <= c[0] && c[0] <= w && -w <= c[1] && c[1] <= w && zlo <= c[2] && c[2] <= w;
}

template <class T>
std::span<const T, 16> as_span(const std::array<T, 16>& a) { return std::span<const T, 16>(a); }

template <class T>
std::array<T, 16> cast(const Mat& m) {
    std::array<T, 16> out;
    for (std::size_t i = 0; i < 16; ++i) out[i] = T(m[i]);
    return out;
}

template <class T>
bool inside_planes(const Frustum<T>& f, const Vec3<T>& p, double margin) {
    for (const auto& pl : f.planes)
        if (double(dot(pl.normal, p)) + double(pl.offset) < margin) return false;
    return true;
}

TEST(Frustum, PlanesMatchClipSpaceForBothLayoutsAndDepths) {
    std::mt19937 rng(1);
    std::uniform_real_distribution<double> u(-12, 12);
    for (ClipDepth depth : {ClipDepth::negative_one_to_one, ClipDepth::zero_to_one}) {
        const Mat m = view_projection({1, 2, 10}, {0, 0, 0}, 0.9, 1.5, 0.5, 30, depth);
        const auto row = cast<double>(m), col = cast<double>(transpose(m));
        const Frustum<double> fr = Frustum<double>::from_matrix(as_span(row), MatrixLayout::row_major, depth);
        const Frustum<double> fc = Frustum<double>::from_matrix(as_span(col), MatrixLayout::column_major, depth);
        int visible = 0;
        for (int k = 0; k < 20000; ++k) {
            const Vec3<double> p{u(rng), u(rng), u(rng) - 5};
            const bool want = clip_visible(m, p, depth);
            // Away from the boundary (margin in plane units), the plane test agrees exactly.
            if (inside_planes(fr, p, 1e-9) || !inside_planes(fr, p, -1e-9)) {
                EXPECT_EQ(inside_planes(fr, p, 0), want);
                EXPECT_EQ(inside_planes(fc, p, 0), want);
            }
            visible += want;
        }
        EXPECT_GT(visible, 500);
        EXPECT_LT(visible, 19500);
    }
}

template <class T>
std::vector<std::uint32_t> brute_frustum(const std::vector<Triangle<T>>& tris, const Frustum<T>& f) {
    std::vector<std::uint32_t> out;
    for (std::size_t i = 0; i < tris.size(); ++i) {
        Vec3<detail::edge_type<T>> poly[9];
        if (detail::clip_triangle<T>(tris[i], f.planes, 0x3f, poly) != 0) out.push_back(std::uint32_t(i));
    }
    return out;
}

template <class T>
class FrustumQuery : public ::testing::Test {};
using Scalars = ::testing::Types<float, double>;
TYPED_TEST_SUITE(FrustumQuery, Scalars);

template <class T>
void check_mesh(const std::vector<Triangle<T>>& tris, Vec3<double> centre, double radius, std::uint32_t seed) {
    const MeshBvh<T> mesh = build_mesh_bvh<T>(tris);
    const BuildRecipe<T> sbvh = duplicating_recipe<T>();  // a tree that references some triangles twice
    const MeshBvh<T> split = build_mesh_bvh<T>(tris, sbvh);
    std::mt19937 rng(seed);
    std::uniform_real_distribution<double> u(-1, 1);
    std::size_t nonempty = 0, partial = 0;
    for (int k = 0; k < 30; ++k) {
        const ClipDepth depth = k % 2 ? ClipDepth::zero_to_one : ClipDepth::negative_one_to_one;
        const Vec3<double> eye = centre + normalize(Vec3<double>{u(rng), u(rng), u(rng)}) * radius * (0.3 + 2 * (k % 5) * 0.4);
        const Vec3<double> target = centre + Vec3<double>{u(rng), u(rng), u(rng)} * radius * 0.5;
        const Mat m = view_projection(eye, target, 0.3 + 0.1 * (k % 8), 1.3, radius * 0.05, radius * (1 + k % 4), depth);
        const auto arr = cast<T>(transpose(m));
        const Frustum<T> f = Frustum<T>::from_matrix(as_span(arr), MatrixLayout::column_major, depth);
        const auto want = brute_frustum(tris, f);
        ASSERT_EQ(overlap_frustum(mesh, f), want) << "view " << k;
        ASSERT_EQ(overlap_frustum(split, f), want) << "view " << k << " (spatial splits)";
        nonempty += !want.empty();
        partial += !want.empty() && want.size() < tris.size();
    }
    EXPECT_GT(partial, 5u);
}

TYPED_TEST(FrustumQuery, GeneratedMeshesMatchBruteForce) {
    using T = TypeParam;
    check_mesh(as_scalar<T>(make_soup(4000, 1, 20.0f)), {10, 10, 10}, 15, 1);
    check_mesh(as_scalar<T>(make_sphere(5, {0, 0, 0}, 4).triangles()), {0, 0, 0}, 5, 2);
}

TYPED_TEST(FrustumQuery, SharedMeshMatchesBruteForce) {
    using T = TypeParam;
    const auto bunny = load_shared("bunny");
    if (!bunny) GTEST_SKIP() << "bunny.ply not found";
    const auto tris = as_scalar<T>(bunny->triangles());
    Aabb<T> b;
    for (const auto& t : tris) b.extend(t.bounds());
    const Vec3<T> c = b.center();
    check_mesh(tris, {double(c.x), double(c.y), double(c.z)}, double(length(b.extent())) * 0.6, 3);
}

// Six axis-aligned planes (a box as a frustum) against a grid in z = 0: touching at an edge or vertex is
// exact, and whole subtrees are accepted.
TYPED_TEST(FrustumQuery, TouchingEdgesVerticesAndWholeSubtrees) {
    using T = TypeParam;
    std::vector<Triangle<T>> tris;
    for (int j = 0; j < 8; ++j)
        for (int i = 0; i < 8; ++i) {
            const Vec3<T> a{T(i), T(j), 0}, b{T(i + 1), T(j), 0}, c{T(i + 1), T(j + 1), 0}, d{T(i), T(j + 1), 0};
            tris.push_back({a, b, c});
            tris.push_back({a, c, d});
        }
    const MeshBvh<T> mesh = build_mesh_bvh<T>(tris);
    auto box = [](Vec3<T> lo, Vec3<T> hi) {
        Frustum<T> f;
        f.planes = {Plane<T>{{1, 0, 0}, -lo.x}, Plane<T>{{-1, 0, 0}, hi.x}, Plane<T>{{0, 1, 0}, -lo.y},
                    Plane<T>{{0, -1, 0}, hi.y}, Plane<T>{{0, 0, 1}, -lo.z}, Plane<T>{{0, 0, -1}, hi.z}};
        return f;
    };
    EXPECT_EQ(overlap_frustum(mesh, box({-1, -1, -1}, {9, 9, 1})).size(), tris.size());
    EXPECT_TRUE(overlap_frustum(mesh, box({-1, -1, T(0.5)}, {9, 9, 1})).empty());
    EXPECT_EQ(overlap_frustum(mesh, box({-1, -1, 0}, {9, 9, 1})).size(), tris.size());  // touching from above
    EXPECT_EQ(overlap_frustum(mesh, box({2, 2, -1}, {2, 2, 1})).size(), 6u);                // a vertex
    const auto f = box({2, T(0.25), -1}, {2, T(0.75), 1});                                 // an edge
    EXPECT_EQ(overlap_frustum(mesh, f), brute_frustum(tris, f));
    EXPECT_EQ(overlap_frustum(mesh, f).size(), 2u);
    // A slanted plane through grid vertices (x + y <= 3, touching the diagonal corners).
    Frustum<T> slant = box({-1, -1, -1}, {9, 9, 1});
    slant.planes[1] = {{-1, -1, 0}, 3};
    EXPECT_EQ(overlap_frustum(mesh, slant), brute_frustum(tris, slant));

    const MeshBvh<T> empty = build_mesh_bvh<T>(std::vector<Triangle<T>>{});
    EXPECT_TRUE(overlap_frustum(empty, box({0, 0, 0}, {1, 1, 1})).empty());
    std::vector<Triangle<T>> points(30, Triangle<T>{{1, 1, 1}, {1, 1, 1}, {1, 1, 1}});
    EXPECT_EQ(overlap_frustum(build_mesh_bvh<T>(points), box({1, 1, 1}, {2, 2, 2})).size(), 30u);
    EXPECT_TRUE(overlap_frustum(build_mesh_bvh<T>(points), box({T(1.5), 1, 1}, {2, 2, 2})).empty());

    Frustum<T> bad = box({0, 0, 0}, {1, 1, 1});
    bad.planes[4].offset = std::numeric_limits<T>::quiet_NaN();
    try {
        (void)overlap_frustum(mesh, bad);
        ADD_FAILURE() << "no throw";
    } catch (const InputError& e) {
        EXPECT_EQ(e.field(), "planes");
        EXPECT_EQ(e.index(), 4u);
    }
    std::array<T, 16> nan_matrix{};
    nan_matrix[7] = std::numeric_limits<T>::infinity();
    EXPECT_THROW((void)Frustum<T>::from_matrix(as_span(nan_matrix), MatrixLayout::row_major, ClipDepth::zero_to_one),
                 InputError);
}

TEST(FrustumThreads, ConcurrentQueriesAgree) {
    const auto tris = make_sphere(5, {0, 0, 0}, 4).triangles();
    const MeshBvh<float> mesh = build_mesh_bvh<float>(tris);
    const auto arr = cast<float>(view_projection({6, 1, 2}, {0, 0, 0}, 0.5, 1, 0.1, 20, ClipDepth::zero_to_one));
    const Frustum<float> f = Frustum<float>::from_matrix(as_span(arr), MatrixLayout::row_major, ClipDepth::zero_to_one);
    const auto want = overlap_frustum(mesh, f);
    ASSERT_FALSE(want.empty());
    std::vector<int> ok(4, 0);
    std::vector<std::thread> threads;
    for (int t = 0; t < 4; ++t) threads.emplace_back([&, t] { ok[std::size_t(t)] = overlap_frustum(mesh, f) == want; });
    for (auto& th : threads) th.join();
    EXPECT_EQ(ok, std::vector<int>(4, 1));
}

}  // namespace
