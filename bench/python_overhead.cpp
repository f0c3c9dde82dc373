// The C++ side of bench/python_overhead.py: the same batch through the C++ API, called from the Python process
// (ctypes) so that it runs interleaved with bvh.intersect on the same machine state. Compiled by that script:
//   g++ -std=c++20 -O3 -march=native -shared -fPIC -Iinclude bench/python_overhead.cpp -o /tmp/... -lpthread
// (the Python extension's flags, python/CMakeLists.txt).
#include <cstddef>
#include <cstdint>
#include <exception>
#include <memory>
#include <span>
#include <vector>

#include "boxwood/boxwood.hpp"

namespace {

struct Handle {
    boxwood::MeshBvh<float> mesh;
    std::unique_ptr<boxwood::ThreadPool> pool;
};

boxwood::ThreadPool* pool_for(Handle& h, int threads) { return threads > 1 ? h.pool.get() : nullptr; }

}  // namespace

extern "C" {

// The default recipe's tree over float32 vertices (nv, 3) and int64 faces (nf, 3), as boxwood.BVH builds it;
// null on bad input.
void* bw_build(const float* v, std::size_t nv, const std::int64_t* f, std::size_t nf, int threads) {
    try {
        auto h = std::make_unique<Handle>();
        if (threads > 1) h->pool = std::make_unique<boxwood::ThreadPool>(std::size_t(threads));
        const std::vector<boxwood::Triangle<float>> tris = boxwood::make_triangles<float>(
            nv, [&](std::size_t i) { return std::array<double, 3>{v[3 * i], v[3 * i + 1], v[3 * i + 2]}; }, nf,
            [&](std::size_t i) { return std::array<std::int64_t, 3>{f[3 * i], f[3 * i + 1], f[3 * i + 2]}; },
            h->pool.get());
        h->mesh = boxwood::build_mesh_bvh<float>(tris, {}, h->pool.get());
        return h.release();
    } catch (const std::exception&) {
        return nullptr;
    }
}

void bw_free(void* h) { delete static_cast<Handle*>(h); }

// intersect_each over an array of Ray<float> (8 floats a ray: origin, tmin, direction, tmax), writing t and
// prim (the embree_bench harness's batch call). Returns 0, or 1 when a ray was bad.
int bw_intersect_each(void* handle, const float* rays, std::size_t n, float* t, std::uint32_t* prim, int threads) {
    Handle& h = *static_cast<Handle*>(handle);
    const auto* r = reinterpret_cast<const boxwood::Ray<float>*>(rays);
    const boxwood::BatchOptions options{.threads = std::size_t(threads)};
    try {
        boxwood::intersect_each(
            h.mesh, n, [r](std::size_t i) { return r[i]; },
            [t, prim](std::size_t i, const boxwood::Ray<float>&, const boxwood::Hit<float>& hit) {
                t[i] = hit.t;
                prim[i] = hit.prim;
            },
            pool_for(h, threads), options);
    } catch (const std::exception&) {
        return 1;
    }
    return 0;
}

// intersect_batch: the whole Hit (t, prim, u, v) per ray into `hits` (4 words a ray), as a C++ caller gets it.
int bw_intersect_batch(void* handle, const float* rays, std::size_t n, float* hits, int threads) {
    Handle& h = *static_cast<Handle*>(handle);
    static_assert(sizeof(boxwood::Hit<float>) == 16, "a float Hit is t, prim, u, v");
    const std::span<const boxwood::Ray<float>> r(reinterpret_cast<const boxwood::Ray<float>*>(rays), n);
    const std::span<boxwood::Hit<float>> out(reinterpret_cast<boxwood::Hit<float>*>(hits), n);
    try {
        boxwood::intersect_batch(h.mesh, r, out, pool_for(h, threads), boxwood::BatchOptions{.threads = std::size_t(threads)});
    } catch (const std::exception&) {
        return 1;
    }
    return 0;
}

}  // extern "C"
