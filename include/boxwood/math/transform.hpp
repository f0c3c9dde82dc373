#pragma once
// Affine 3x4 transforms: p' = M p + t, with M a 3x3 matrix (rotation for a rigid transform; any invertible
// matrix otherwise) and t a translation. Used to place one mesh in another's frame (collide, distance).
#include <array>
#include <cmath>
#include <cstddef>
#include <limits>
#include <stdexcept>

#include "boxwood/math/aabb.hpp"

namespace boxwood {

template <class T>
struct Transform {
    // Rows of M: p'.x = dot(rows[0], p) + translation.x, and so on.
    std::array<Vec3<T>, 3> rows{Vec3<T>{1, 0, 0}, Vec3<T>{0, 1, 0}, Vec3<T>{0, 0, 1}};
    Vec3<T> translation{};

    [[nodiscard]] static constexpr Transform identity() { return {}; }
    // From a row-major 3x4 matrix [M | t] (12 values, row by row).
    [[nodiscard]] static constexpr Transform from_rows(const std::array<T, 12>& m) {
        return {{Vec3<T>{m[0], m[1], m[2]}, Vec3<T>{m[4], m[5], m[6]}, Vec3<T>{m[8], m[9], m[10]}},
                Vec3<T>{m[3], m[7], m[11]}};
    }
    // Rotation by `angle` radians about the unit vector `axis` (Rodrigues), then translation by `t`.
    [[nodiscard]] static Transform rigid(const Vec3<T>& axis, T angle, const Vec3<T>& t) {
        const T c = std::cos(angle), s = std::sin(angle), k = T(1) - c;
        const Vec3<T> a = axis;
        return {{Vec3<T>{c + a.x * a.x * k, a.x * a.y * k - a.z * s, a.x * a.z * k + a.y * s},
                 Vec3<T>{a.y * a.x * k + a.z * s, c + a.y * a.y * k, a.y * a.z * k - a.x * s},
                 Vec3<T>{a.z * a.x * k - a.y * s, a.z * a.y * k + a.x * s, c + a.z * a.z * k}},
                t};
    }

    [[nodiscard]] constexpr bool is_identity() const { return *this == Transform{}; }
    [[nodiscard]] constexpr bool operator==(const Transform&) const = default;

    [[nodiscard]] constexpr Vec3<T> apply_direction(const Vec3<T>& d) const {
        return {dot(rows[0], d), dot(rows[1], d), dot(rows[2], d)};
    }
    [[nodiscard]] constexpr Vec3<T> apply_point(const Vec3<T>& p) const { return apply_direction(p) + translation; }
    // Column j of M: the image of the j-th axis.
    [[nodiscard]] constexpr Vec3<T> column(std::size_t j) const { return {rows[0][j], rows[1][j], rows[2][j]}; }

    // The smallest box around the transformed box (J. Arvo, "Transforming Axis-Aligned Bounding Boxes",
    // Graphics Gems 1990): centre and half extents map through M and |M|. Widened by 8 ulps of the
    // magnitudes that enter each coordinate, |M| |c| + |t| + |M| h (not of the result, which is small where
    // M p and t cancel), so that it contains every point of the box as apply_point rounds it, as culling
    // tests need. The empty box stays empty.
    [[nodiscard]] Aabb<T> apply_box(const Aabb<T>& b) const {
        if (b.is_empty()) return b;
        const Vec3<T> centre = b.center(), c = apply_point(centre), h = b.extent() * T(0.5), ac = abs(centre);
        Vec3<T> r, size;
        for (std::size_t i = 0; i < 3; ++i) {
            r[i] = dot(abs(rows[i]), h);
            size[i] = dot(abs(rows[i]), ac) + std::abs(translation[i]) + r[i];
        }
        const Vec3<T> pad = size * (T(8) * std::numeric_limits<T>::epsilon());
        return {c - r - pad, c + r + pad};
    }

    [[nodiscard]] constexpr T determinant() const { return dot(rows[0], cross(rows[1], rows[2])); }

    // The inverse transform; throws std::invalid_argument when M is singular (determinant 0 or not finite).
    [[nodiscard]] Transform inverse() const {
        const T det = determinant();
        if (!(std::isfinite(det) && det != T(0))) throw std::invalid_argument("transform: the matrix is singular");
        // Columns of the adjugate are cross products of rows: M^-1 = [r1 x r2, r2 x r0, r0 x r1] / det.
        const Vec3<T> c0 = cross(rows[1], rows[2]) * (T(1) / det), c1 = cross(rows[2], rows[0]) * (T(1) / det),
                      c2 = cross(rows[0], rows[1]) * (T(1) / det);
        Transform inv;
        inv.rows = {Vec3<T>{c0.x, c1.x, c2.x}, Vec3<T>{c0.y, c1.y, c2.y}, Vec3<T>{c0.z, c1.z, c2.z}};
        inv.translation = -inv.apply_direction(translation);
        return inv;
    }
};

// a * b applies b first, then a.
template <class T>
[[nodiscard]] constexpr Transform<T> operator*(const Transform<T>& a, const Transform<T>& b) {
    Transform<T> out;
    for (std::size_t i = 0; i < 3; ++i)
        out.rows[i] = {dot(a.rows[i], b.column(0)), dot(a.rows[i], b.column(1)), dot(a.rows[i], b.column(2))};
    out.translation = a.apply_point(b.translation);
    return out;
}

}  // namespace boxwood
