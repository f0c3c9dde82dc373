#pragma once
// Three-component vector, the one geometric vocabulary type of the core.
#include <algorithm>
#include <cmath>
#include <cstddef>

namespace boxwood {

template <class T>
struct Vec3 {
    T x{}, y{}, z{};

    constexpr Vec3() = default;
    constexpr Vec3(T x_, T y_, T z_) : x(x_), y(y_), z(z_) {}
    constexpr explicit Vec3(T s) : x(s), y(s), z(s) {}

    // Indexing through a table of member pointers: well defined, and a single offset load for a run-time
    // axis (a chain of comparisons showed up in the builder's profile).
    constexpr T& operator[](std::size_t i) { return this->*members[i]; }
    constexpr T operator[](std::size_t i) const { return this->*members[i]; }

    constexpr Vec3 operator+(const Vec3& o) const { return {x + o.x, y + o.y, z + o.z}; }
    constexpr Vec3 operator-(const Vec3& o) const { return {x - o.x, y - o.y, z - o.z}; }
    constexpr Vec3 operator*(const Vec3& o) const { return {x * o.x, y * o.y, z * o.z}; }
    constexpr Vec3 operator*(T s) const { return {x * s, y * s, z * s}; }
    constexpr Vec3 operator-() const { return {-x, -y, -z}; }
    constexpr bool operator==(const Vec3&) const = default;

private:
    static constexpr T Vec3::*members[3] = {&Vec3::x, &Vec3::y, &Vec3::z};
};

template <class T> constexpr Vec3<T> operator*(T s, const Vec3<T>& v) { return v * s; }

template <class T> constexpr T dot(const Vec3<T>& a, const Vec3<T>& b) {
    return a.x * b.x + a.y * b.y + a.z * b.z;
}
template <class T> constexpr Vec3<T> cross(const Vec3<T>& a, const Vec3<T>& b) {
    return {a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x};
}
template <class T> T length(const Vec3<T>& v) { return std::sqrt(dot(v, v)); }
template <class T> Vec3<T> normalize(const Vec3<T>& v) { return v * (T(1) / length(v)); }

// Component-wise min/max. Written as `a < b ? a : b` so that a NaN in `b` yields `a`
// (the accumulator): the slab test relies on this order (see math/ray_box.hpp).
template <class T> constexpr Vec3<T> min(const Vec3<T>& a, const Vec3<T>& b) {
    return {b.x < a.x ? b.x : a.x, b.y < a.y ? b.y : a.y, b.z < a.z ? b.z : a.z};
}
template <class T> constexpr Vec3<T> max(const Vec3<T>& a, const Vec3<T>& b) {
    return {b.x > a.x ? b.x : a.x, b.y > a.y ? b.y : a.y, b.z > a.z ? b.z : a.z};
}
template <class T> Vec3<T> abs(const Vec3<T>& v) { return {std::abs(v.x), std::abs(v.y), std::abs(v.z)}; }

namespace detail {
// v in scalar type E (float to double: exact), for the predicates and estimates that work in a wider type.
template <class E, class T>
constexpr Vec3<E> widen_vec(const Vec3<T>& v) { return {E(v.x), E(v.y), E(v.z)}; }
}  // namespace detail

template <class T> constexpr std::size_t largest_axis(const Vec3<T>& v) {
    return v.x >= v.y ? (v.x >= v.z ? 0 : 2) : (v.y >= v.z ? 1 : 2);
}
template <class T> bool is_finite(const Vec3<T>& v) {
    return std::isfinite(v.x) && std::isfinite(v.y) && std::isfinite(v.z);
}

}  // namespace boxwood
