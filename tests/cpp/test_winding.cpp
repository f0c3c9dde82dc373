// query/winding.hpp: fast winding numbers against the exact long-double sum of solid angles: closed meshes
// (0 outside, 1 inside), open meshes (fractional), beta = inf exact, beta = 2 within a bound, degenerate
// meshes, and the batch form from several threads.
#include <gtest/gtest.h>

#include <random>

#include <cmath>
#include <cstring>
#include <limits>
#include <string>
#include <thread>
#include <type_traits>
#include <vector>

#include "boxwood/query/winding.hpp"
#include "boxwood/extern_templates.hpp"
#include "convert.hpp"
#include "point_oracle.hpp"
#include "scenes.hpp"

namespace {

using namespace boxwood;
using namespace boxwood::test;

template <class T>
class WindingTest : public ::testing::Test {};
using Scalars = ::testing::Types<float, double>;
TYPED_TEST_SUITE(WindingTest, Scalars);

// Maximum |fast - exact| over points at least `margin` (relative to the diagonal) from the surface is below
// tol_far; beta = inf must match the exact sum to rounding everywhere (off the surface).
template <class T>
void check_mesh(const std::vector<Triangle<T>>& tris, std::size_t n, double tol_far, const std::string& name,
                bool closed) {
    const MeshBvh<T> mesh = build_mesh_bvh<T>(tris);
    // The forms this CPU's kernel reads, and the binary tree's alone (the binary kernel, whatever the CPU).
    const WindingData<T> used = build_winding_data(mesh);
    const WindingData<T> binary = build_winding_data(mesh, nullptr, WindingForms::binary);
    ASSERT_EQ(binary.expansions.size(), mesh.bvh.nodes.size());
    const auto points = query_points_around<T>(std::span<const Triangle<T>>(tris), n, 41);
    for (const WindingData<T>* data : {&used, &binary}) {
        const std::string form = name + (data == &used ? " (used)" : " (binary)");
        double worst = 0;
        for (std::size_t i = 0; i < points.size(); ++i) {
            if (i % 8 == 4 || i % 8 == 5) continue;  // exactly on the surface: w is undefined there
            const Vec3<T>& p = points[i];
            const double exact = double(oracle_winding(std::span<const Triangle<T>>(tris), p));
            const double full = double(winding_number(mesh, *data, p, WindingConfig<T>{std::numeric_limits<T>::infinity()}));
            EXPECT_NEAR(full, exact, sizeof(T) == 4 ? 1e-5 : 1e-9) << form << " point " << i;
            // Default beta = 2: the order-1 expansion's error, well below the 1/2 that classification needs.
            const double fast = double(winding_number(mesh, *data, p));
            worst = std::max(worst, std::abs(fast - exact));
            EXPECT_NEAR(fast, exact, 0.1) << form << " point " << i;
            // beta = 8: error falls as beta^-3.
            const double fine = double(winding_number(mesh, *data, p, WindingConfig<T>{T(8)}));
            EXPECT_NEAR(fine, exact, std::max(tol_far, sizeof(T) == 4 ? 1e-6 : 0.0)) << form << " point " << i;
            if (closed && std::abs(exact - std::round(exact)) < 1e-3) {
                EXPECT_TRUE(std::round(exact) == 0 || std::round(exact) == 1) << form << " " << exact;
                EXPECT_EQ(std::abs(fast) >= 0.5, std::round(exact) == 1) << form << " point " << i;
            }
        }
        ::testing::Test::RecordProperty(form + "_worst_error_beta2", std::to_string(worst));
        std::printf("%s %s: max |w_fast - w_exact| at beta 2 = %.3g\n", form.c_str(), sizeof(T) == 4 ? "float" : "double",
                    worst);
    }
}

// build_winding_data makes the forms asked for: by default only those this CPU's kernel reads (a float mesh's
// wide form alone where the CPU has AVX-512), and a mesh's data does not pass for another's.
TYPED_TEST(WindingTest, BuildsTheFormsAskedFor) {
    using T = TypeParam;
    const MeshBvh<T> mesh = build_mesh_bvh<T>(as_scalar<T>(make_sphere(4, {0, 0, 0}, 1).triangles()));
    const bool wide = std::is_same_v<T, float> && !mesh.wide.empty() && resolve(Isa::best) == Isa::avx512;
    const WindingData<T> used = build_winding_data(mesh);
    EXPECT_EQ(used.expansions.size(), wide ? 0 : mesh.bvh.nodes.size());
    EXPECT_EQ(used.wide.size(), wide ? mesh.wide.nodes.size() : 0);
    const WindingData<T> binary = build_winding_data(mesh, nullptr, WindingForms::binary);
    EXPECT_EQ(binary.expansions.size(), mesh.bvh.nodes.size());
    EXPECT_TRUE(binary.wide.empty());
    const WindingData<T> both = build_winding_data(mesh, nullptr, WindingForms::both);
    EXPECT_EQ(both.expansions.size(), mesh.bvh.nodes.size());
    EXPECT_EQ(both.wide.size(), (std::is_same_v<T, float> ? mesh.wide.nodes.size() : 0));
    if (wide) {
        EXPECT_LT(used.bytes(), both.bytes());
    }
    // The kernels over either form agree within the approximation at beta 2 (the cuts differ; check_mesh bounds
    // each against the exact sum), and to rounding at beta = inf.
    const Vec3<T> p{T(0.3), T(-0.2), T(0.1)}, q{T(3), T(1), T(-2)};
    for (const Vec3<T>& x : {p, q}) {
        EXPECT_NEAR(double(winding_number(mesh, used, x)), double(winding_number(mesh, binary, x)), 0.1);
        const WindingConfig<T> exact{std::numeric_limits<T>::infinity()};
        EXPECT_NEAR(double(winding_number(mesh, both, x, exact)), double(winding_number(mesh, binary, x, exact)), 1e-6);
    }
    // Another mesh's data, in either form, is refused.
    const MeshBvh<T> other = build_mesh_bvh<T>(as_scalar<T>(make_sphere(3, {0, 0, 0}, 1).triangles()));
    EXPECT_THROW((void)winding_number(other, used, p), std::invalid_argument);
    EXPECT_THROW((void)winding_number(other, binary, p), std::invalid_argument);
}

TYPED_TEST(WindingTest, ClosedSphereIsZeroOrOne) {
    using T = TypeParam;
    check_mesh(as_scalar<T>(make_sphere(4, {1, 2, 3}, 4).triangles()), 600, 5e-3, "sphere", true);
}

TYPED_TEST(WindingTest, OpenMeshIsFractional) {
    using T = TypeParam;
    // A hemisphere: the sphere with the faces above z = c.z removed, so w varies smoothly through (0, 1).
    auto tris = as_scalar<T>(make_sphere(4, {0, 0, 0}, 2).triangles());
    std::erase_if(tris, [](const Triangle<T>& t) { return t.centroid().z > T(0); });
    check_mesh(tris, 600, 5e-3, "hemisphere", false);
    const MeshBvh<T> mesh = build_mesh_bvh<T>(tris);
    const WindingData<T> data = build_winding_data(mesh);
    // The centre of a hemisphere sees half the sphere.
    EXPECT_NEAR(double(winding_number(mesh, data, Vec3<T>{0, 0, 0})), 0.5, 0.06);
    const WindingConfig<T> exact{std::numeric_limits<T>::infinity()};
    EXPECT_NEAR(double(winding_number(mesh, data, Vec3<T>{0, 0, 0}, exact)), 0.5, 1e-6);
}

// Far from an open mesh the expansions alone answer, and their order-1 term (the moment) carries the error
// down to order 2: on a hemisphere of radius 1 seen from 3 to 12 radii away, |w - exact| d^3 stays below 0.06
// (measured 0.029; without the moment term 0.22-0.55, without its trace 0.125). Checks the float path (the
// wide kernel, where the CPU has AVX-512) and the double one (the binary kernel) alike.
TYPED_TEST(WindingTest, FarFieldCarriesTheMoment) {
    using T = TypeParam;
    auto tris = as_scalar<T>(make_sphere(4, {0, 0, 0}, 1).triangles());
    std::erase_if(tris, [](const Triangle<T>& t) { return t.centroid().z > T(0); });
    const MeshBvh<T> mesh = build_mesh_bvh<T>(tris);
    const WindingData<T> data = build_winding_data(mesh);
    std::mt19937 rng(5);
    std::normal_distribution<double> g;
    double worst = 0;
    for (int i = 0; i < 200; ++i) {
        Vec3<double> d{g(rng), g(rng), g(rng)};
        d = d * ((3.0 + 9.0 * double(i) / 200.0) / length(d));
        const Vec3<T> p{T(d.x), T(d.y), T(d.z)};
        const double exact = double(oracle_winding(std::span<const Triangle<T>>(tris), p));
        const double fast = double(winding_number(mesh, data, p));
        const double dist = length(d);
        worst = std::max(worst, std::abs(fast - exact) * dist * dist * dist);
    }
    std::printf("hemisphere far field %s: max |w - exact| d^3 = %.3g\n", sizeof(T) == 4 ? "float" : "double", worst);
    EXPECT_LT(worst, 0.06);
}

TYPED_TEST(WindingTest, SoupAndDegenerate) {
    using T = TypeParam;
    check_mesh(as_scalar<T>(make_soup(1500, 42, 20.0f)), 400, 5e-3, "soup", false);
    std::vector<Triangle<float>> zero = make_soup(200, 43, 5.0f);
    for (std::size_t i = 0; i < zero.size(); i += 2) zero[i].p1 = zero[i].p2 = zero[i].p0;
    check_mesh(as_scalar<T>(zero), 200, 5e-3, "zero_area", false);
    check_mesh(as_scalar<T>(std::vector<Triangle<float>>{{{0, 0, 0}, {1, 0, 0}, {0, 1, 0}}}), 100, 1e-6, "one", false);
    const MeshBvh<T> empty = build_mesh_bvh<T>(std::span<const Triangle<T>>{});
    EXPECT_EQ(winding_number(empty, build_winding_data(empty), Vec3<T>{}), T(0));
}

TYPED_TEST(WindingTest, SharedClosedMesh) {
    using T = TypeParam;
    auto spot = load_shared("spot");
    if (!spot) GTEST_SKIP() << "shared mesh spot not found";
    check_mesh(as_scalar<T>(spot->triangles()), 300, 5e-3, "spot", true);
}

TYPED_TEST(WindingTest, BatchThreadsAndValidation) {
    using T = TypeParam;
    const auto tris = as_scalar<T>(make_sphere(5, {0, 0, 0}, 1).triangles());
    const MeshBvh<T> mesh = build_mesh_bvh<T>(tris);
    ThreadPool pool(4);
    const WindingData<T> data = build_winding_data(mesh, &pool, WindingForms::both);
    const WindingData<T> serial = build_winding_data(mesh, nullptr, WindingForms::both);
    ASSERT_EQ(data.expansions.size(), mesh.bvh.nodes.size());
    ASSERT_EQ(data.expansions.size(), serial.expansions.size());
    for (std::size_t i = 0; i < data.expansions.size(); ++i) {
        EXPECT_TRUE(data.expansions[i].center == serial.expansions[i].center);
        EXPECT_EQ(data.expansions[i].radius, serial.expansions[i].radius);
    }
    ASSERT_EQ(data.wide.size(), serial.wide.size());
    for (std::size_t i = 0; i < data.wide.size(); ++i)
        EXPECT_EQ(std::memcmp(&data.wide[i], &serial.wide[i], sizeof(data.wide[i])), 0) << "wide node " << i;
    const auto points = query_points_around<T>(std::span<const Triangle<T>>(tris), 2000, 44);
    std::vector<T> out(points.size());
    winding_number_batch<T>(mesh, data, points, out, &pool, {0, 32});
    std::vector<T> threaded(points.size());
    std::vector<std::thread> threads;
    for (std::size_t t = 0; t < 3; ++t)
        threads.emplace_back([&, t] {
            for (std::size_t i = t; i < points.size(); i += 3) threaded[i] = winding_number(mesh, data, points[i]);
        });
    for (auto& th : threads) th.join();
    for (std::size_t i = 0; i < points.size(); ++i) {
        EXPECT_EQ(out[i], winding_number(mesh, data, points[i]));
        EXPECT_EQ(threaded[i], out[i]);
    }
    EXPECT_THROW((void)winding_number(mesh, data, Vec3<T>{}, WindingConfig<T>{T(0)}), std::invalid_argument);
    const MeshBvh<T> other = build_mesh_bvh<T>(as_scalar<T>(make_soup(10, 1)));
    EXPECT_THROW((void)winding_number(other, data, Vec3<T>{}), std::invalid_argument);
    EXPECT_THROW((void)build_winding_data(build_mesh_bvh<T>(as_scalar<T>(make_soup(2000, 5, 30.0f)), duplicating_recipe<T>())),
                 std::invalid_argument);
    std::vector<T> short_out(2);
    EXPECT_THROW(winding_number_batch<T>(mesh, data, points, short_out, &pool), std::invalid_argument);
}

#if BOXWOOD_X86
// The AVX-512 kernel's leaf sums: atan2_pd8 against std::atan2 (random angles over many magnitudes, signed zeros,
// subnormals, infinities and NaN, which must be left to the caller), and block_pair_solid_angles against the
// scalar solid_angle triangle by triangle (padding lanes, degenerate triangles, the query on a vertex).
// The kernels through target-attributed wrappers (the sanitizer builds compile tests without -march=native).
BOXWOOD_TARGET_AVX512 unsigned atan2_lanes(const double* y, const double* x, double* out) {
    __mmask8 fallback = 0;
    _mm512_storeu_pd(out, detail::atan2_pd8(_mm512_loadu_pd(y), _mm512_loadu_pd(x), fallback));
    return fallback;
}
BOXWOOD_TARGET_AVX512 double pair_solid_angles(const TriangleBlock& a, const TriangleBlock& b, unsigned lanes, const Vec3<double>& q) {
    const __m512d qv[3] = {_mm512_set1_pd(q.x), _mm512_set1_pd(q.y), _mm512_set1_pd(q.z)};
    __m512d sum = _mm512_set1_pd(0.25);  // added to, lane by lane
    const double rest = detail::block_pair_solid_angles(a, b, lanes, qv, sum);
    alignas(64) double s8[8];
    _mm512_store_pd(s8, sum);
    double total = rest;
    for (double x : s8) total += x - 0.25;
    return total;
}

TEST(WindingKernels, Atan2LanesMatchStd) {
    if (!cpu_supports(Isa::avx512)) GTEST_SKIP() << "no AVX-512 on this CPU: the kernel is not used here";
    std::mt19937_64 rng(3);
    std::uniform_real_distribution<double> unit(-1.0, 1.0);
    std::uniform_int_distribution<int> exponent(-1060, 1000);
    const double inf = std::numeric_limits<double>::infinity();
    const std::vector<double> special = {0.0, -0.0, 1.0, -1.0, 4e-320, -4e-320, 0.5, -2.0, 1e300, -1e300, inf, -inf,
                                         std::numeric_limits<double>::quiet_NaN()};
    std::vector<double> ys, xs;
    for (int i = 0; i < 200000; ++i) {
        const bool scaled = i % 3 == 0;
        ys.push_back(unit(rng) * (scaled ? std::ldexp(1.0, exponent(rng)) : 1.0));
        xs.push_back(unit(rng) * (i % 5 == 0 ? std::ldexp(1.0, exponent(rng)) : 1.0));
    }
    for (double y : special)
        for (double x : special) ys.push_back(y), xs.push_back(x);
    while (ys.size() % 8) ys.push_back(1.0), xs.push_back(1.0);
    std::size_t left_to_caller = 0;
    for (std::size_t i = 0; i < ys.size(); i += 8) {
        double got[8];
        const unsigned fallback = atan2_lanes(&ys[i], &xs[i], got);
        for (unsigned l = 0; l < 8; ++l) {
            const double y = ys[i + l], x = xs[i + l];
            const bool should_fall_back = !std::isfinite(x) || !std::isfinite(y) || (x == 0.0 && y == 0.0);
            ASSERT_EQ(bool(fallback >> l & 1), should_fall_back) << "y " << y << " x " << x;
            if (should_fall_back) {
                ++left_to_caller;
                continue;
            }
            const double want = std::atan2(y, x);
            const double ulp = std::abs(std::nextafter(want, 2 * want + 1.0) - want);
            EXPECT_LE(std::abs(got[l] - want), 4 * std::max(ulp, std::numeric_limits<double>::denorm_min()))
                << "y " << y << " x " << x << ": " << got[l] << " against " << want;
            EXPECT_EQ(std::signbit(got[l]), std::signbit(want)) << "y " << y << " x " << x;
        }
    }
    // Every pair of specials with a non-finite value (169 - 10 * 10) or both zero (4), at least.
    EXPECT_GE(left_to_caller, 73u);
}

TEST(WindingKernels, BlockPairSolidAnglesMatchScalar) {
    if (!cpu_supports(Isa::avx512)) GTEST_SKIP() << "no AVX-512 on this CPU: the kernel is not used here";
    std::mt19937_64 rng(4);
    std::uniform_real_distribution<float> unit(-1.0f, 1.0f);
    for (int trial = 0; trial < 3000; ++trial) {
        std::vector<Triangle<float>> tris(8);
        for (auto& t : tris) t = {{unit(rng), unit(rng), unit(rng)}, {unit(rng), unit(rng), unit(rng)}, {unit(rng), unit(rng), unit(rng)}};
        if (trial % 4 == 1) tris[2].p2 = tris[2].p1;                          // a degenerate triangle
        if (trial % 4 == 2) tris[5] = {tris[5].p0, tris[5].p0, tris[5].p0};  // a point
        const std::uint32_t count = trial % 3 == 0 ? 8 : 5 + trial % 3;      // padding lanes in the second block
        std::vector<std::uint32_t> ids(count);
        for (std::uint32_t i = 0; i < count; ++i) ids[i] = i;
        TriangleBlock blocks[2];
        pack_triangle_blocks(std::span<const Triangle<float>>(tris.data(), count), ids, blocks);
        Vec3<double> q{unit(rng), unit(rng), unit(rng)};
        if (trial % 7 == 3) q = {tris[1].p1.x, tris[1].p1.y, tris[1].p1.z};  // on a vertex: that lane left to std::atan2
        for (unsigned lanes : {0xFFu, 0x0Fu, 0xA5u, 0u}) {
            double want = 0.0, scale = 0.0;
            for (unsigned l = 0; l < 8; ++l) {
                if (!(lanes >> l & 1) || l >= count) continue;
                const Triangle<float>& t = tris[l];
                const double w = detail::solid_angle(Vec3<double>{t.p0.x, t.p0.y, t.p0.z} - q, Vec3<double>{t.p1.x, t.p1.y, t.p1.z} - q,
                                                     Vec3<double>{t.p2.x, t.p2.y, t.p2.z} - q);
                want += w;
                scale += std::abs(w);
            }
            unsigned valid = 0;
            for (unsigned l = 0; l < 8; ++l) valid |= unsigned(blocks[l / 4].prim[l % 4] != invalid_id) << l;
            const double got = pair_solid_angles(blocks[0], blocks[1], lanes & valid, q);
            EXPECT_NEAR(got, want, 1e-13 * (1.0 + scale)) << "trial " << trial << " lanes " << lanes;
        }
    }
}
#endif

}  // namespace
