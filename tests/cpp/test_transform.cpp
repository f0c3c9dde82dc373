// math/transform.hpp: inverse, composition, points and directions, and boxes that contain every
// transformed corner.
#include <gtest/gtest.h>

#include <cmath>
#include <random>
#include <stdexcept>

#include "boxwood/math/transform.hpp"

namespace {

using namespace boxwood;

TEST(Transform, InverseComposeAndBoxes) {
    std::mt19937 rng(8);
    std::uniform_real_distribution<double> u(-1, 1);
    for (int k = 0; k < 100; ++k) {
        Transform<double> m = Transform<double>::rigid(normalize(Vec3<double>{u(rng), u(rng), u(rng) + 2}), u(rng) * 3,
                                                       {u(rng), u(rng), u(rng)});
        m.rows[1] = m.rows[1] * 2.0;
        m.rows[2].x += 0.5;
        const Transform<double> id = m * m.inverse();
        for (std::size_t i = 0; i < 3; ++i)
            for (std::size_t j = 0; j < 3; ++j) EXPECT_NEAR(id.rows[i][j], i == j ? 1.0 : 0.0, 1e-12);
        EXPECT_NEAR(length(id.translation), 0.0, 1e-12);
        const Vec3<double> p{u(rng), u(rng), u(rng)};
        EXPECT_NEAR(length(m.inverse().apply_point(m.apply_point(p)) - p), 0.0, 1e-12);
        EXPECT_NEAR(length(m.apply_direction(p) - (m.apply_point(p) - m.apply_point({0, 0, 0}))), 0.0, 1e-12);
        // The transformed box contains every transformed corner of the box.
        const Aabb<float> box{{-1, -2, -3}, {float(u(rng)), 1, 2}};
        Transform<float> mf;
        for (std::size_t i = 0; i < 3; ++i) {
            mf.rows[i] = {float(m.rows[i].x), float(m.rows[i].y), float(m.rows[i].z)};
            mf.translation[i] = float(m.translation[i]);
        }
        const Aabb<float> tb = mf.apply_box(box);
        for (int c = 0; c < 8; ++c) {
            const Vec3<float> corner{c & 1 ? box.hi.x : box.lo.x, c & 2 ? box.hi.y : box.lo.y, c & 4 ? box.hi.z : box.lo.z};
            EXPECT_TRUE(tb.contains(mf.apply_point(corner)));
        }
    }
    EXPECT_TRUE(Transform<float>::identity().is_identity());
    EXPECT_TRUE(Transform<float>::identity().apply_box(Aabb<float>::empty()).is_empty());
    Transform<float> singular;
    singular.rows[0] = {0, 0, 0};
    EXPECT_THROW((void)singular.inverse(), std::invalid_argument);
    const auto r = Transform<float>::from_rows({1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12});
    EXPECT_EQ(r.apply_point({0, 0, 0}), (Vec3<float>{4, 8, 12}));
    EXPECT_EQ(r.apply_point({1, 0, 0}), (Vec3<float>{5, 13, 21}));
}

TEST(Transform, BoxesFarFromTheOriginBroughtBack) {
    // Where M p and t cancel (a box far away placed next to the origin) the rounding of apply_point is that of
    // the large terms: apply_box must still hold every placed point (corners and points inside).
    std::mt19937 rng(9);
    std::uniform_real_distribution<float> unit(0.0f, 1.0f);
    std::normal_distribution<float> g;
    for (int k = 0; k < 2000; ++k) {
        const Vec3<float> far = normalize(Vec3<float>{g(rng), g(rng), g(rng)}) * std::pow(10.0f, 5.0f * unit(rng));
        Transform<float> m = Transform<float>::rigid(normalize(Vec3<float>{g(rng), g(rng), g(rng)}), 6.28f * unit(rng), {0, 0, 0});
        m.translation = -m.apply_direction(far);
        const Vec3<float> h = Vec3<float>{unit(rng), unit(rng), unit(rng)} * std::pow(10.0f, -4.0f * unit(rng));
        const Aabb<float> box{far - h, far + h};
        const Aabb<float> placed = m.apply_box(box);
        for (int c = 0; c < 16; ++c) {
            Vec3<float> p;
            for (std::size_t a = 0; a < 3; ++a)
                p[a] = c < 8 ? ((c >> a) & 1 ? box.hi[a] : box.lo[a]) : box.lo[a] + (box.hi[a] - box.lo[a]) * unit(rng);
            ASSERT_TRUE(placed.contains(m.apply_point(p))) << k << " " << c;
        }
    }
}

}  // namespace
