#pragma once
// The API boundary: input is checked here, once, and kernels downstream assume it is valid.
//
// Every check reports the first offending element (lowest index) in an InputError, so a caller can find
// it; nothing is built from input that fails.
#include <algorithm>
#include <array>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <span>
#include <stdexcept>
#include <string>
#include <type_traits>
#include <vector>

#if defined(__SSE2__)
#include <immintrin.h>
#endif

#include "boxwood/math/ray.hpp"
#include "boxwood/parallel/thread_pool.hpp"
#include "boxwood/primitive/triangle.hpp"

namespace boxwood {

// Thrown for invalid input. `field` names the argument ("vertices", "faces", "rays", ...), `index` the
// first offending element, or npos when the problem is not one element's (an empty mesh).
class InputError : public std::invalid_argument {
public:
    static constexpr std::size_t npos = static_cast<std::size_t>(-1);
    InputError(std::string field, std::size_t index, const std::string& what)
        : std::invalid_argument(what), field_(std::move(field)), index_(index) {}
    [[nodiscard]] const std::string& field() const { return field_; }
    [[nodiscard]] std::size_t index() const { return index_; }

private:
    std::string field_;
    std::size_t index_;
};

namespace detail {
// Lowest i in [0, n) with bad(i), or npos; scanned in parallel, deterministic.
template <class Bad>
std::size_t first_bad(std::size_t n, Bad&& bad, ThreadPool* pool) {
    constexpr std::size_t grain = 1 << 15;
    std::vector<std::size_t> first((n + grain - 1) / grain, InputError::npos);
    parallel_for(pool, 0, n, grain, [&](std::size_t b, std::size_t e) {
        for (std::size_t i = b; i < e; ++i)
            if (bad(i)) { first[b / grain] = i; return; }
    });
    for (std::size_t f : first)
        if (f != InputError::npos) return f;
    return InputError::npos;
}

// The error for face `index` = f, which refers to a vertex outside [0, vertex_count).
[[noreturn]] inline void throw_bad_face(std::size_t index, const std::array<std::int64_t, 3>& f, std::size_t vertex_count) {
    throw InputError("faces", index,
                     "faces[" + std::to_string(index) + "] = (" + std::to_string(f[0]) + ", " + std::to_string(f[1]) +
                         ", " + std::to_string(f[2]) + ") refers to a vertex outside [0, " +
                         std::to_string(vertex_count) + ")");
}
}  // namespace detail

// Gathers an indexed triangle mesh into triangles (in face order), checking it first.
// vertex(i) returns vertex i as three values of any arithmetic type (converted to T); face(i) returns
// face i as three signed 64-bit indices. Throws InputError for: no faces, a non-finite vertex
// coordinate (or one that overflows T), a face index that is negative or >= vertex_count.
// Zero-area triangles are accepted and stored in a canonical form (same points) that the intersection test
// never reports (see canonical_degenerate in primitive/triangle.hpp).
//
// make_triangles_into writes them into `tris` instead (resized to the face count, its memory reused: for a
// caller that moves a mesh every frame); on an error its contents are unspecified.
template <class T, class VertexAt, class FaceAt>
void make_triangles_into(std::vector<Triangle<T>>& tris, std::size_t vertex_count, VertexAt&& vertex,
                         std::size_t face_count, FaceAt&& face, ThreadPool* pool = nullptr) {
    if (face_count == 0) throw InputError("faces", InputError::npos, "the mesh has no faces");
    if (face_count >= std::size_t{invalid_id})
        throw InputError("faces", InputError::npos, "too many faces (limit 2^32 - 2)");
    auto as_t = [&](std::size_t i) {
        const auto p = vertex(i);
        return Vec3<T>{static_cast<T>(p[0]), static_cast<T>(p[1]), static_cast<T>(p[2])};
    };
    if (const std::size_t bad = detail::first_bad(vertex_count, [&](std::size_t i) { return !is_finite(as_t(i)); }, pool);
        bad != InputError::npos) {
        const auto p = vertex(bad);
        throw InputError("vertices", bad,
                         "vertices[" + std::to_string(bad) + "] is not finite in " +
                             (sizeof(T) == 4 ? "float32" : "float64") + ": (" + std::to_string(double(p[0])) + ", " +
                             std::to_string(double(p[1])) + ", " + std::to_string(double(p[2])) + ")");
    }
    const auto n = static_cast<std::int64_t>(vertex_count);
    // Faces are checked as they are gathered (one pass over them); a bad one stops its chunk, and the smallest
    // bad index is reported.
    tris.resize(face_count);
    if (const std::size_t bad = detail::first_bad(face_count, [&](std::size_t i) {
            const std::array<std::int64_t, 3> f = face(i);
            if (f[0] < 0 || f[1] < 0 || f[2] < 0 || f[0] >= n || f[1] >= n || f[2] >= n) return true;
            const Triangle<T> tri{as_t(std::size_t(f[0])), as_t(std::size_t(f[1])), as_t(std::size_t(f[2]))};
            tris[i] = is_degenerate(tri) ? canonical_degenerate(tri) : tri;
            return false;
        }, pool);
        bad != InputError::npos)
        detail::throw_bad_face(bad, face(bad), vertex_count);
}

template <class T, class VertexAt, class FaceAt>
[[nodiscard]] std::vector<Triangle<T>> make_triangles(std::size_t vertex_count, VertexAt&& vertex,
                                                      std::size_t face_count, FaceAt&& face,
                                                      ThreadPool* pool = nullptr) {
    std::vector<Triangle<T>> tris;
    make_triangles_into<T>(tris, vertex_count, vertex, face_count, face, pool);
    return tris;
}

namespace detail {
// What check_rays rejects, and its error.
template <class T>
[[nodiscard]] bool zero_direction(const Ray<T>& r) {
    return r.dir.x == T(0) && r.dir.y == T(0) && r.dir.z == T(0);
}
template <class T>
[[nodiscard]] bool bad_ray_scalar(const Ray<T>& r) {
    return !is_finite(r.org) || !is_finite(r.dir) || zero_direction(r) || std::isnan(r.tmin) || std::isnan(r.tmax);
}
template <class T>
[[nodiscard]] bool bad_ray(const Ray<T>& r) {
#if defined(__SSE2__)
    if constexpr (std::is_same_v<T, float>) {
        // The same test on the ray's two halves (org, tmin) and (dir, tmax) at once: |x| < inf fails for an
        // infinite or NaN component, x == x only for NaN. The scalar form's twelve compares and branches per ray
        // were a sixth of the time of a camera ray traced alone in a batch (the conference room, packets off:
        // 41 -> 50 Mrays/s); tests/cpp/test_input.cpp checks that both forms agree.
        static_assert(sizeof(Ray<float>) == 8 * sizeof(float), "a ray is eight floats: org, tmin, dir, tmax");
        const __m128 a = _mm_loadu_ps(&r.org.x), b = _mm_loadu_ps(&r.dir.x);
        const __m128 inf = _mm_set1_ps(std::numeric_limits<float>::infinity()), sign = _mm_set1_ps(-0.0f);
        const int finite = _mm_movemask_ps(_mm_cmplt_ps(_mm_andnot_ps(sign, a), inf)) |
                           _mm_movemask_ps(_mm_cmplt_ps(_mm_andnot_ps(sign, b), inf)) << 4;
        const int ordered = _mm_movemask_ps(_mm_cmpord_ps(a, a)) | _mm_movemask_ps(_mm_cmpord_ps(b, b)) << 4;
        const int zero = _mm_movemask_ps(_mm_cmpeq_ps(b, _mm_setzero_ps())) & 0x7;
        return (finite & 0x77) != 0x77 || (ordered & 0x88) != 0x88 || zero == 0x7;
    }
#endif
    return bad_ray_scalar(r);
}
template <class T>
[[noreturn]] void throw_bad_ray(std::size_t index, const Ray<T>& r) {
    const std::string why = !is_finite(r.org)   ? "origin is not finite"
                            : !is_finite(r.dir) ? "direction is not finite"
                            : zero_direction(r) ? "direction has zero length"
                                                : "tmin or tmax is NaN";
    throw InputError("rays", index, "ray " + std::to_string(index) + ": " + why);
}
}  // namespace detail

// Checks rays before a batch query: finite origin, finite non-zero direction, tmin and tmax not NaN.
// "Non-zero" is per component, not |dir|^2 != 0: a tiny direction such as (1e-30, 0, 0) squares to 0 in
// float yet works in every kernel. Rays are read by index (ray_at(i) -> Ray<T>), so a caller that reads them
// in place from its own arrays checks them without gathering them first.
template <class T, class GetRay>
void check_rays(std::size_t count, GetRay&& ray_at, ThreadPool* pool = nullptr) {
    const std::size_t bad = detail::first_bad(count, [&](std::size_t i) { return detail::bad_ray<T>(ray_at(i)); }, pool);
    if (bad != InputError::npos) detail::throw_bad_ray<T>(bad, ray_at(bad));
}

// The same for a span of rays.
template <class T>
void check_rays(std::span<const Ray<T>> rays, ThreadPool* pool = nullptr) {
    check_rays<T>(rays.size(), [&](std::size_t i) { return rays[i]; }, pool);
}

}  // namespace boxwood
