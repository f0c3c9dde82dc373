#pragma once
// Every hit along a ray, in t order: for parity (inside/outside) tests, thickness, depth peeling.
//
// The traversal of traverse/ray_single.hpp (or, on a float mesh's 8-wide form, of traverse/wide.hpp's
// kernels) without interval shrinking: every leaf the ray's interval crosses
// is visited and every triangle that the watertight test hits in (tmin, tmax) is counted once. A ray through an
// edge or vertex shared by several triangles reports each of them that the test hits (the watertight test
// guarantees at least one, not exactly one).
//
// The batched form returns compressed rows (CSR): per ray, offsets[i] .. offsets[i+1] index flat arrays of
// t, prim, u, v. Rays are processed in chunks, each chunk appending to its own buffer (one traversal per
// ray), and the buffers are then copied once into the flat arrays, which a binding can hand over without a
// further copy (each is a std::vector that can be moved into the array's owner).
#include <algorithm>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <span>
#include <stdexcept>
#include <type_traits>
#include <vector>

#include "boxwood/mesh_bvh.hpp"
#include "boxwood/traverse/batch.hpp"
#include "boxwood/traverse/ray_single.hpp"
#include "boxwood/traverse/wide.hpp"

namespace boxwood {

namespace detail {
// Appends the nearest min(total, max_hits) hits of `ray` to `hits`, sorted by (t, prim); returns the total.
template <class T>
std::size_t append_all_hits(const MeshBvh<T>& mesh, Ray<T> ray, std::size_t max_hits, std::vector<Hit<T>>& hits) {
    const std::size_t first = hits.size();
    bool done = false;
    if constexpr (std::is_same_v<T, float>) {
        // The 8-wide form where it is built: the same block test, so the same hits bit for bit.
        if (!mesh.wide.empty()) {
            wide_all_kernel<WideNode<8>>()(mesh.wide.nodes.data(), mesh.wide.blocks.data(), ray, hits);
            done = true;
        }
    }
    if (!done) {
        const WatertightRay<T> wr(ray);
        const Triangle<T>* tris = mesh.triangles.data();
        const std::uint32_t* ids = mesh.bvh.prim_ids.data();
        traverse(mesh.bvh, ray, [&](std::uint32_t begin, std::uint32_t end) {
            for (std::uint32_t i = begin; i < end; ++i) {
                TriangleHit<T> th;
                if (intersect_triangle(wr, tris[i], ray.tmin, ray.tmax, th)) hits.push_back({th.t, ids[i], th.u, th.v});
            }
            return false;
        });
    }
    // A spatial-split tree lists some triangles in several leaves: their copies hit at the same t and are
    // reported once.
    auto order = [](const Hit<T>& a, const Hit<T>& b) { return a.t < b.t || (a.t == b.t && a.prim < b.prim); };
    const auto b = hits.begin() + std::ptrdiff_t(first);
    std::sort(b, hits.end(), order);
    hits.erase(std::unique(b, hits.end(), [](const Hit<T>& x, const Hit<T>& y) { return x.t == y.t && x.prim == y.prim; }),
               hits.end());
    const std::size_t total = hits.size() - first;
    if (total > max_hits) hits.resize(first + max_hits);
    return total;
}
}  // namespace detail

// Replaces `hits` with the nearest max_hits hits of `ray` in t order (ties by prim) and returns how many hits
// there are in all, so a caller sees truncation (returned value > hits.size()).
template <class T>
std::size_t intersect_all(const MeshBvh<T>& mesh, const Ray<T>& ray, std::size_t max_hits, std::vector<Hit<T>>& hits) {
    hits.clear();
    return detail::append_all_hits(mesh, ray, max_hits, hits);
}

// Hits of many rays in compressed rows: ray i's hits are entries [offsets[i], offsets[i+1]) of t, prim, u, v
// (in t order), and total[i] >= offsets[i+1] - offsets[i] is its full count before truncation to max_hits.
template <class T>
struct RayHits {
    std::vector<std::int64_t> offsets;  // rays + 1 entries, offsets[0] = 0
    std::vector<std::uint32_t> total;   // per ray, saturated at 2^32 - 1
    std::vector<T> t, u, v;
    std::vector<std::uint32_t> prim;    // the caller's triangle index
};

// All hits of every ray (up to max_hits each), spread over the pool. Rays are assumed valid: check them
// at the boundary with check_rays (input.hpp).
template <class T>
[[nodiscard]] RayHits<T> intersect_all_batch(const MeshBvh<T>& mesh, std::span<const Ray<T>> rays,
                                             std::size_t max_hits, ThreadPool* pool,
                                             const BatchOptions& options = {}) {
    const std::size_t n = rays.size(), chunk = options.chunk_for(n);
    RayHits<T> out;
    out.offsets.assign(n + 1, 0);
    out.total.assign(n, 0);
    std::vector<std::vector<Hit<T>>> buffers((n + chunk - 1) / chunk);
    parallel_for(pool, 0, n, chunk, [&](std::size_t b, std::size_t e) {
        std::vector<Hit<T>>& buf = buffers[b / chunk];
        for (std::size_t i = b; i < e; ++i) {
            const std::size_t before = buf.size();
            const std::size_t total = detail::append_all_hits(mesh, rays[i], max_hits, buf);
            out.total[i] = static_cast<std::uint32_t>(std::min<std::size_t>(total, invalid_id));
            out.offsets[i + 1] = std::int64_t(buf.size() - before);
        }
    }, options.threads);
    for (std::size_t i = 0; i < n; ++i) out.offsets[i + 1] += out.offsets[i];
    const auto m = static_cast<std::size_t>(out.offsets[n]);
    out.t.resize(m);
    out.u.resize(m);
    out.v.resize(m);
    out.prim.resize(m);
    parallel_for(pool, 0, buffers.size(), 1, [&](std::size_t b, std::size_t e) {
        for (std::size_t c = b; c < e; ++c) {
            auto at = static_cast<std::size_t>(out.offsets[c * chunk]);
            for (const Hit<T>& h : buffers[c]) {
                out.t[at] = h.t;
                out.u[at] = h.u;
                out.v[at] = h.v;
                out.prim[at] = h.prim;
                ++at;
            }
            std::vector<Hit<T>>().swap(buffers[c]);
        }
    }, options.threads);
    return out;
}

}  // namespace boxwood
