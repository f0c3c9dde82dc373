#pragma once
// Signed distance to a triangle mesh (negative inside) and the inside test, with the sign method named by
// the caller. The magnitude is always the closest-point distance (query/closest_point.hpp); the methods differ
// only in how they decide inside from outside, and so in where they fail:
//
//  - SignMethod::winding: inside when |w| >= 1/2, w the generalized winding number (query/winding.hpp;
//    Jacobson et al. 2013, Barill et al. 2018). Robust on open meshes (holes), self-intersections, soups and
//    nested shells; the only method that degrades gracefully when the mesh is not closed. Fails where
//    orientation is inconsistent (flipped faces cancel their neighbours) and, within the expansion's error
//    (see WindingConfig::beta), for points very near the surface. The slowest of the three.
//  - SignMethod::pseudonormal: the sign of (p - c) . n, c the closest point and n the angle-weighted
//    pseudonormal of the feature (face, edge or vertex) it lies on (J. A. Baerentzen, H. Aanaes, "Signed
//    Distance Computation Using the Angle Weighted Pseudonormal", IEEE TVCG 11(3), 2005). Exact on closed,
//    consistently oriented 2-manifolds, and nearly free (one dot product after the closest point). Wrong
//    beyond the boundary of an open mesh, at non-manifold edges, self-intersections and flipped faces; for
//    points within rounding of the surface the feature, and so the sign, may be misjudged. Zero-area faces
//    have no normal and are skipped (on a closed mesh their points lie on neighbouring faces' edges). Needs
//    the adjacency of the caller's indexed mesh (Pseudonormals, built from vertices, faces and MeshTopology),
//    and assumes mesh.triangles[i] has the vertices of faces[bvh.prim_ids[i]] in order, as make_triangles
//    (input.hpp) stores them.
//  - SignMethod::parity: inside when a ray from p crosses the surface an odd number of times (the even-odd
//    rule), voted by majority over SignedDistanceConfig::parity_rays fixed directions (query/ray_all.hpp).
//    Correct on closed meshes whatever their orientation, nested shells included. Fails on open meshes
//    (the answer depends on the direction; the vote only reduces this), and a ray through an edge or vertex
//    may count two triangles there (the watertight test reports at least one, possibly both); fixed,
//    non-axis-aligned directions make that rare and the vote outvotes a single bad ray.
//
// Points exactly on the surface have distance 0 and are reported outside (+0).
#include <array>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <span>
#include <stdexcept>
#include <vector>

#include "boxwood/mesh_topology.hpp"
#include "boxwood/query/closest_point.hpp"
#include "boxwood/query/ray_all.hpp"
#include "boxwood/query/winding.hpp"

namespace boxwood {

enum class SignMethod { winding, pseudonormal, parity };

// Angle-weighted pseudonormals of an indexed mesh, in the caller's numbering.
template <class T>
struct Pseudonormals {
    std::vector<Vec3<T>> face;    // per face: unit normal (zero for a zero-area face)
    std::vector<Vec3<T>> edge;    // per MeshTopology edge: sum of its faces' unit normals
    std::vector<Vec3<T>> vertex;  // per vertex: sum over its faces of (angle there) * unit normal
    std::vector<std::array<std::uint32_t, 3>> faces, face_edges;  // copied from MeshTopology for the lookup
};

// Builds the pseudonormals of the mesh (vertices, topology.faces). Throws std::invalid_argument when the
// vertex count differs from the topology's.
template <class T>
[[nodiscard]] Pseudonormals<T> build_pseudonormals(std::span<const Vec3<T>> vertices, const MeshTopology& topology,
                                                   ThreadPool* pool = nullptr) {
    if (vertices.size() != topology.vertex_count)
        throw std::invalid_argument("build_pseudonormals: vertices.size() differs from topology.vertex_count");
    using E = double;
    const std::size_t nf = topology.faces.size();
    std::vector<Vec3<E>> face(nf), vertex(vertices.size()), edge(topology.edges.size());
    std::vector<std::array<E, 3>> angle(nf);
    parallel_for(pool, 0, nf, 1 << 12, [&](std::size_t b, std::size_t e) {
        for (std::size_t f = b; f < e; ++f) {
            const auto& ids = topology.faces[f];
            Vec3<E> p[3];
            for (std::size_t k = 0; k < 3; ++k) p[k] = detail::widen_vec<E>(vertices[ids[k]]);
            const Vec3<E> n = cross(p[1] - p[0], p[2] - p[0]);
            const E len = length(n);
            face[f] = len > 0 ? n * (1.0 / len) : Vec3<E>{};
            for (std::size_t k = 0; k < 3; ++k) {
                const Vec3<E> u = p[(k + 1) % 3] - p[k], w = p[(k + 2) % 3] - p[k];
                // atan2 of |u x w| and u.w: accurate for small and near-straight angles, 0 for a zero edge.
                angle[f][k] = len > 0 ? std::atan2(length(cross(u, w)), dot(u, w)) : 0.0;
            }
        }
    });
    for (std::size_t f = 0; f < nf; ++f)
        for (std::size_t k = 0; k < 3; ++k) vertex[topology.faces[f][k]] = vertex[topology.faces[f][k]] + face[f] * angle[f][k];
    parallel_for(pool, 0, edge.size(), 1 << 12, [&](std::size_t b, std::size_t e) {
        for (std::size_t i = b; i < e; ++i)
            for (std::uint32_t j = topology.edge_face_offsets[i]; j < topology.edge_face_offsets[i + 1]; ++j)
                edge[i] = edge[i] + face[topology.edge_faces[j]];
    });
    auto narrow = [](const std::vector<Vec3<E>>& in) {
        std::vector<Vec3<T>> out(in.size());
        for (std::size_t i = 0; i < in.size(); ++i) out[i] = {T(in[i].x), T(in[i].y), T(in[i].z)};
        return out;
    };
    return {narrow(face), narrow(edge), narrow(vertex), topology.faces, topology.face_edges};
}

template <class T>
struct SignedDistanceConfig {
    SignMethod method = SignMethod::winding;
    WindingConfig<T> winding{};   // accuracy of the winding number (SignMethod::winding)
    std::size_t parity_rays = 3;  // directions voted over (SignMethod::parity): odd, 1 to 7; default 3
};

// What the sign methods read; only the chosen method's entry must be set (parity needs neither).
template <class T>
struct SignSources {
    const WindingData<T>* winding = nullptr;             // from build_winding_data(mesh)
    const Pseudonormals<T>* pseudonormals = nullptr;     // from build_pseudonormals(vertices, topology)
};

namespace detail {
// Fixed parity directions: away from the axes and from each other, so that rays along grid-aligned
// geometry (axis-parallel faces, integer vertices) do not graze edges.
template <class T>
Vec3<T> parity_direction(std::size_t i) {
    static constexpr double dirs[7][3] = {{0.5377, 0.8339, -0.1247}, {-0.7071, 0.3185, 0.6311},
                                          {0.2165, -0.6123, 0.7604}, {-0.3391, -0.8660, -0.3673},
                                          {0.8716, -0.1490, 0.4670}, {-0.4290, 0.5116, -0.7444},
                                          {0.1123, 0.2617, 0.9586}};
    return {T(dirs[i][0]), T(dirs[i][1]), T(dirs[i][2])};
}

template <class T>
void check_sign(const MeshBvh<T>& mesh, const SignedDistanceConfig<T>& config, const SignSources<T>& sources) {
    switch (config.method) {
        case SignMethod::winding:
            if (!sources.winding) throw std::invalid_argument("SignMethod::winding needs SignSources::winding");
            check_winding(mesh, *sources.winding, config.winding);
            break;
        case SignMethod::pseudonormal:
            if (!sources.pseudonormals)
                throw std::invalid_argument("SignMethod::pseudonormal needs SignSources::pseudonormals");
            // Every face has at least one reference (more under spatial splits), so fewer references than
            // faces means another mesh. (A full check of the ids would cost O(n) per call.)
            if (mesh.triangles.size() < sources.pseudonormals->face.size() ||
                (mesh.triangles.empty() != sources.pseudonormals->face.empty()))
                throw std::invalid_argument("pseudonormals were built for a mesh with another face count");
            break;
        case SignMethod::parity:
            if (config.parity_rays < 1 || config.parity_rays > 7 || config.parity_rays % 2 == 0)
                throw std::invalid_argument("SignedDistanceConfig::parity_rays must be odd, 1 to 7");
            break;
    }
}

// What a chunk of a point batch carries from one query to the next: the distance hint, and a buffer for
// the parity rays' hits (so that a query allocates nothing).
template <class T>
struct PointScratch {
    DistanceHint<T> hint;
    std::vector<Hit<T>> hits;
};

template <class T>
bool inside_by_parity(const MeshBvh<T>& mesh, const Vec3<T>& p, std::size_t rays, std::vector<Hit<T>>& buffer) {
    std::size_t odd = 0;
    for (std::size_t i = 0; i < rays; ++i) {
        const Ray<T> ray{p, T(0), parity_direction<T>(i), std::numeric_limits<T>::infinity()};
        buffer.clear();
        odd += append_all_hits(mesh, ray, 0, buffer) % 2;
    }
    return 2 * odd > rays;
}

// Closest point ignoring zero-area faces, and the sign of (p - c) . n of its feature: -1, 0 or +1. `hint`
// (a batch's, or null) bounds the first search and takes its answer.
template <class T>
int pseudonormal_side(const MeshBvh<T>& mesh, const Pseudonormals<T>& pn, const Vec3<T>& p, T& distance,
                      DistanceHint<T>* hint = nullptr) {
    const Vec3<T> zero{};
    PointTriangleResult<T> r{};
    constexpr T inf = std::numeric_limits<T>::infinity();
    std::uint32_t f = closest_prim(mesh, p, inf, r, [](std::uint32_t) { return false; }, hint ? hint->bound2(p) : inf);
    if (hint) hint->update(f != invalid_id, r.point);
    if (f != invalid_id && pn.face[f] == zero)  // rare: search again without them
        f = closest_prim(mesh, p, std::numeric_limits<T>::infinity(), r,
                         [&](std::uint32_t prim) { return pn.face[prim] == zero; });
    if (f == invalid_id) {
        distance = std::numeric_limits<T>::infinity();
        return 1;
    }
    distance = std::sqrt(r.distance_squared);
    Vec3<T> n;
    if (r.feature == feature_face) n = pn.face[f];
    else if (r.feature <= feature_vertex2) n = pn.vertex[pn.faces[f][r.feature - feature_vertex0]];
    else n = pn.edge[pn.face_edges[f][r.feature - feature_edge01]];
    const double s = dot(widen_vec<double>(p) - widen_vec<double>(r.point), widen_vec<double>(n));
    return s > 0 ? 1 : s < 0 ? -1 : 0;
}

template <class T>
bool inside_unchecked(const MeshBvh<T>& mesh, const Vec3<T>& p, const SignedDistanceConfig<T>& config,
                      const SignSources<T>& sources, PointScratch<T>* scratch = nullptr) {
    switch (config.method) {
        case SignMethod::winding: return std::abs(winding_number(mesh, *sources.winding, p, config.winding)) >= T(0.5);
        case SignMethod::parity: {
            if (scratch) return inside_by_parity(mesh, p, config.parity_rays, scratch->hits);
            std::vector<Hit<T>> buffer;
            return inside_by_parity(mesh, p, config.parity_rays, buffer);
        }
        case SignMethod::pseudonormal: {
            T d;
            return pseudonormal_side(mesh, *sources.pseudonormals, p, d, scratch ? &scratch->hint : nullptr) < 0;
        }
    }
    return false;
}

template <class T>
T signed_distance_unchecked(const MeshBvh<T>& mesh, const Vec3<T>& p, const SignedDistanceConfig<T>& config,
                            const SignSources<T>& sources, PointScratch<T>* scratch = nullptr) {
    DistanceHint<T>* hint = scratch ? &scratch->hint : nullptr;
    if (config.method == SignMethod::pseudonormal) {
        T d;
        return pseudonormal_side(mesh, *sources.pseudonormals, p, d, hint) < 0 ? -d : d;
    }
    constexpr T inf = std::numeric_limits<T>::infinity();
    const ClosestPoint<T> c = closest_point_bounded(mesh, p, inf, hint ? hint->bound2(p) : inf);
    if (hint) hint->update(c.found(), c.point);
    const T d = c.distance;
    if (d == T(0)) return d;
    return inside_unchecked(mesh, p, config, sources, scratch) ? -d : d;
}
}  // namespace detail

// Distance from p to the mesh, negative inside (+inf for an empty mesh).
template <class T>
[[nodiscard]] T signed_distance(const MeshBvh<T>& mesh, const Vec3<T>& p, const SignedDistanceConfig<T>& config = {},
                                const SignSources<T>& sources = {}) {
    detail::check_sign(mesh, config, sources);
    return detail::signed_distance_unchecked(mesh, p, config, sources);
}

// Whether p is inside, by the method alone (winding and parity skip the distance).
template <class T>
[[nodiscard]] bool contains(const MeshBvh<T>& mesh, const Vec3<T>& p, const SignedDistanceConfig<T>& config = {},
                            const SignSources<T>& sources = {}) {
    detail::check_sign(mesh, config, sources);
    return detail::inside_unchecked(mesh, p, config, sources);
}

// out[i] = signed_distance(mesh, points[i], config, sources), spread over the pool, the points in Morton
// order and each closest-point search bounded by the previous one's answer (as closest_point_batch).
template <class T>
void signed_distance_batch(const MeshBvh<T>& mesh, std::span<const Vec3<T>> points, std::span<T> out,
                           ThreadPool* pool, const BatchOptions& options = {},
                           const SignedDistanceConfig<T>& config = {}, const SignSources<T>& sources = {}) {
    if (out.size() != points.size())
        throw std::invalid_argument("signed_distance_batch: out must have one entry per point");
    detail::check_sign(mesh, config, sources);
    detail::for_each_point_chunk(points, pool, options, [&](const detail::PointChunk& chunk) {
        detail::PointScratch<T> scratch;
        for (std::size_t k = chunk.b; k < chunk.e; ++k) {
            chunk.prefetch(points.data(), out.data(), k);
            const std::size_t i = chunk[k];
            out[i] = detail::signed_distance_unchecked(mesh, points[i], config, sources, &scratch);
        }
    });
}

// out[i] = contains(mesh, points[i], config, sources), spread over the pool, the points in Morton order.
template <class T>
void contains_batch(const MeshBvh<T>& mesh, std::span<const Vec3<T>> points, std::span<bool> out, ThreadPool* pool,
                    const BatchOptions& options = {}, const SignedDistanceConfig<T>& config = {},
                    const SignSources<T>& sources = {}) {
    if (out.size() != points.size()) throw std::invalid_argument("contains_batch: out must have one entry per point");
    detail::check_sign(mesh, config, sources);
    detail::for_each_point_chunk(points, pool, options, [&](const detail::PointChunk& chunk) {
        detail::PointScratch<T> scratch;
        for (std::size_t k = chunk.b; k < chunk.e; ++k) {
            chunk.prefetch(points.data(), out.data(), k);
            const std::size_t i = chunk[k];
            out[i] = detail::inside_unchecked(mesh, points[i], config, sources, &scratch);
        }
    });
}

}  // namespace boxwood
