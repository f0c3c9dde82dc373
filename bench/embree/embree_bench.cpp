// embree_bench: boxwood next to Embree 3 on exactly the same mesh and rays (docs/embree.md).
//
//   embree_bench INPUT [--name NAME] [--repeats N] [--threads N] [--no-builders]
//   embree_bench INPUT --ratio WORKLOAD:closest|any [--repeats N]
//
// --ratio: only boxwood's per-ray kernel and rtcIntersect1/rtcOccluded1 on one workload, one thread, the two
// alternated; prints the median boxwood Mrays/s and the median of the per-repeat ratios boxwood / Embree (the
// figure an A/B of two boxwood builds compares, one process per build, on this noisy machine).
//
// INPUT is written by bench/embree_compare.py (little-endian, packed):
//   char magic[8] = "BWEMBR1\0"; uint64 vertex_count, face_count, workload_count;
//   float32 vertices[vertex_count][3]; uint32 faces[face_count][3];
//   per workload: char name[16] (NUL-padded); uint64 ray_count; float32 tmin, tmax;
//                 float32 rays[ray_count][6] (origin xyz, direction xyz).
// Prints one JSON object on stdout (progress on stderr). Exit status: 0 when every agreement check passed,
// 1 when one failed (the JSON is still printed, agreement_passed false), 2 on bad input or an Embree error.
//
// Order of work: build times first (each thread count with its own Embree device, one device alive at a time:
// Embree's TBB thread limit is process-wide), then the agreement checks, then the timed passes, then the
// builder comparison. Every timed pass is repeated, boxwood and Embree interleaved, and the median reported.
#include <embree3/rtcore.h>
#include <embree3/rtcore_builder.h>

#include <algorithm>
#include <array>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <functional>
#include <limits>
#include <memory>
#include <new>
#include <optional>
#include <sstream>
#include <stdexcept>
#include <string>
#include <thread>
#include <utility>
#include <vector>

#include "boxwood/build/builder.hpp"
#include "boxwood/input.hpp"
#include "boxwood/mesh_bvh.hpp"
#include "boxwood/metrics.hpp"
#include "boxwood/parallel/thread_pool.hpp"
#include "boxwood/traverse/ray_single.hpp"
#include "tree_check.hpp"

namespace {

using boxwood::Ray;
constexpr float inf = std::numeric_limits<float>::infinity();

// ---------------------------------------------------------------------------------------------------------------
// Input

struct Workload {
    std::string name;
    std::vector<Ray<float>> rays;
};

struct Input {
    std::vector<float> vertices;       // (n, 3)
    std::vector<std::uint32_t> faces;  // (m, 3)
    std::vector<Workload> workloads;
    [[nodiscard]] std::size_t vertex_count() const { return vertices.size() / 3; }
    [[nodiscard]] std::size_t face_count() const { return faces.size() / 3; }
};

template <class V>
void read_exact(std::ifstream& in, V* data, std::size_t count, const char* what) {
    in.read(reinterpret_cast<char*>(data), static_cast<std::streamsize>(count * sizeof(V)));
    if (!in) throw std::runtime_error(std::string("input truncated in ") + what);
}

Input read_input(const std::string& path) {
    std::ifstream in(path, std::ios::binary);
    if (!in) throw std::runtime_error("cannot open " + path);
    char magic[8];
    read_exact(in, magic, 8, "header");
    if (std::memcmp(magic, "BWEMBR1", 8) != 0) throw std::runtime_error(path + ": not an embree_bench input");
    std::uint64_t counts[3];
    read_exact(in, counts, 3, "header");
    Input input;
    input.vertices.resize(3 * counts[0]);
    input.faces.resize(3 * counts[1]);
    read_exact(in, input.vertices.data(), input.vertices.size(), "vertices");
    read_exact(in, input.faces.data(), input.faces.size(), "faces");
    for (std::size_t i = 0; i < input.faces.size(); ++i)
        if (input.faces[i] >= counts[0])
            throw std::runtime_error("faces[" + std::to_string(i / 3) + "] refers to a vertex out of range");
    for (std::uint64_t w = 0; w < counts[2]; ++w) {
        char name[16];
        std::uint64_t ray_count = 0;
        float interval[2];
        read_exact(in, name, 16, "workload header");
        read_exact(in, &ray_count, 1, "workload header");
        read_exact(in, interval, 2, "workload header");
        std::vector<float> raw(6 * ray_count);
        read_exact(in, raw.data(), raw.size(), "rays");
        Workload wl{std::string(name, strnlen(name, 16)), std::vector<Ray<float>>(ray_count)};
        for (std::size_t i = 0; i < ray_count; ++i) {
            const float* r = &raw[6 * i];
            wl.rays[i] = {{r[0], r[1], r[2]}, interval[0], {r[3], r[4], r[5]}, interval[1]};
        }
        boxwood::check_rays<float>(wl.rays);
        input.workloads.push_back(std::move(wl));
    }
    return input;
}

// ---------------------------------------------------------------------------------------------------------------
// What every pass fills, whichever library traced it: closest hit (t, prim) or the any-hit flag per ray.

enum class Query { closest, any };

struct Results {
    std::vector<float> t;
    std::vector<std::uint32_t> prim;
    std::vector<std::uint8_t> occluded;
    explicit Results(std::size_t n) : t(n, inf), prim(n, boxwood::invalid_id), occluded(n, 0) {}
};

// Rays [0, count) in chunks of 256 claimed from a shared counter by `threads` std::threads (the caller one of
// them): the same partition for both libraries. 256 is a multiple of 16, so 16-wide packets never straddle.
template <class Body>
void run_threads(std::size_t threads, std::size_t count, Body&& body) {
    constexpr std::size_t chunk = 256;
    std::atomic<std::size_t> next{0};
    auto loop = [&] {
        for (std::size_t b; (b = next.fetch_add(chunk, std::memory_order_relaxed)) < count;)
            body(b, std::min(count, b + chunk));
    };
    std::vector<std::thread> workers;
    for (std::size_t i = 1; i < threads; ++i) workers.emplace_back(loop);
    loop();
    for (auto& w : workers) w.join();
}

double seconds_since(std::chrono::steady_clock::time_point start) {
    return std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
}

double median(std::vector<double> v) {
    if (v.empty()) return std::numeric_limits<double>::quiet_NaN();
    std::sort(v.begin(), v.end());
    const std::size_t h = v.size() / 2;
    return v.size() % 2 ? v[h] : 0.5 * (v[h - 1] + v[h]);
}

// ---------------------------------------------------------------------------------------------------------------
// boxwood: the default recipe over make_triangles, and the one function that calls its ray kernels.

// What trace_boxwood reads: a MeshBvh, whose ray queries run the 8-wide SIMD kernels (the library's default
// for float meshes). prepare_boxwood (re)builds that wide form for trees made outside build_mesh_bvh.
using BoxwoodScene = boxwood::MeshBvh<float>;
BoxwoodScene prepare_boxwood(boxwood::MeshBvh<float> mesh, boxwood::ThreadPool* pool) {
    if (mesh.wide.empty()) boxwood::refresh_wide(mesh, pool);
    return mesh;
}

std::vector<boxwood::Triangle<float>> boxwood_triangles(const Input& in, boxwood::ThreadPool* pool) {
    return boxwood::make_triangles<float>(
        in.vertex_count(), [&](std::size_t i) { return std::array<float, 3>{in.vertices[3 * i], in.vertices[3 * i + 1], in.vertices[3 * i + 2]}; },
        in.face_count(),
        [&](std::size_t i) {
            return std::array<std::int64_t, 3>{in.faces[3 * i], in.faces[3 * i + 1], in.faces[3 * i + 2]};
        },
        pool);
}

// From the vertex and index arrays to a structure ready to trace, as the protocol's "build" workload says.
BoxwoodScene build_boxwood(const Input& in, boxwood::ThreadPool* pool) {
    const auto tris = boxwood_triangles(in, pool);
    return prepare_boxwood(boxwood::build_mesh_bvh<float>(tris, {}, pool), pool);
}

// The boxwood side of every timed pass and every check: rays [begin, end).
void trace_boxwood(const BoxwoodScene& scene, Query query, std::span<const Ray<float>> rays, std::size_t begin,
                   std::size_t end, Results& out) {
    if (query == Query::closest) {
        for (std::size_t i = begin; i < end; ++i) {
            const boxwood::Hit<float> hit = boxwood::intersect(scene, rays[i]);
            out.t[i] = hit.t;
            out.prim[i] = hit.prim;
        }
    } else {
        for (std::size_t i = begin; i < end; ++i) out.occluded[i] = boxwood::occluded(scene, rays[i]);
    }
}

// The batch entry point (intersect_each / occluded_each, one thread: the caller's partition is the harness's),
// which traces groups of eight coherent rays as packets (traverse/packet.hpp) and the others alone. NO_PACKETS
// set in the environment turns packets off (an A/B of the packets against the entry point's own cost).
void trace_boxwood_batch(const BoxwoodScene& scene, Query query, std::span<const Ray<float>> rays, std::size_t begin,
                         std::size_t end, Results& out) {
    // Groups of eight start at multiples of eight whatever the thread partition, so that the results (the prim
    // of an exact tie) do not depend on the thread count.
    if (const std::size_t aligned = std::min(end, (begin + 7) / 8 * 8); aligned != begin && aligned != end) {
        trace_boxwood_batch(scene, query, rays, begin, aligned, out);
        begin = aligned;
    }
    const boxwood::BatchOptions one{.threads = 1, .packets = std::getenv("NO_PACKETS") == nullptr};
    auto ray_at = [&](std::size_t i) { return rays[begin + i]; };
    if (query == Query::closest) {
        boxwood::intersect_each(scene, end - begin, ray_at, [&](std::size_t i, const Ray<float>&, const boxwood::Hit<float>& hit) {
            out.t[begin + i] = hit.t;
            out.prim[begin + i] = hit.prim;
        }, nullptr, one);
    } else {
        boxwood::occluded_each(scene, end - begin, ray_at, [&](std::size_t i, const Ray<float>&, bool o) {
            out.occluded[begin + i] = o;
        }, nullptr, one);
    }
}

// A tree from any builder as a BoxwoodScene: triangles stored in its leaf order, as build_mesh_bvh does.
BoxwoodScene scene_of(boxwood::BinaryBvh<float> bvh, std::span<const boxwood::Triangle<float>> tris,
                      boxwood::ThreadPool* pool) {
    boxwood::MeshBvh<float> mesh{std::move(bvh), std::vector<boxwood::Triangle<float>>(tris.size()), {}};
    for (std::size_t i = 0; i < tris.size(); ++i) mesh.triangles[i] = tris[mesh.bvh.prim_ids[i]];
    return prepare_boxwood(std::move(mesh), pool);
}

// ---------------------------------------------------------------------------------------------------------------
// Embree: a device per thread count, a scene per build quality, rtcIntersect1/rtcOccluded1 per ray (the way
// users call it) and rtcIntersect16/rtcOccluded16 over consecutive rays as a second row.

void embree_error(void*, RTCError code, const char* message) {
    std::fprintf(stderr, "embree_bench: Embree error %d: %s\n", int(code), message ? message : "");
    std::exit(2);
}

class EmbreeDevice {
public:
    explicit EmbreeDevice(std::size_t threads) {
        const std::string config = "threads=" + std::to_string(threads);
        device_ = rtcNewDevice(config.c_str());
        if (!device_) throw std::runtime_error("rtcNewDevice failed (" + config + ")");
        rtcSetDeviceErrorFunction(device_, embree_error, nullptr);
    }
    EmbreeDevice(const EmbreeDevice&) = delete;
    EmbreeDevice& operator=(const EmbreeDevice&) = delete;
    ~EmbreeDevice() { rtcReleaseDevice(device_); }
    [[nodiscard]] RTCDevice get() const { return device_; }

private:
    RTCDevice device_;
};

class EmbreeScene {
public:
    EmbreeScene(RTCDevice device, const Input& in, RTCBuildQuality quality) : scene_(rtcNewScene(device)) {
        rtcSetSceneFlags(scene_, RTC_SCENE_FLAG_NONE);
        rtcSetSceneBuildQuality(scene_, quality);
        RTCGeometry geometry = rtcNewGeometry(device, RTC_GEOMETRY_TYPE_TRIANGLE);
        rtcSetGeometryBuildQuality(geometry, quality);
        auto* v = static_cast<float*>(rtcSetNewGeometryBuffer(geometry, RTC_BUFFER_TYPE_VERTEX, 0, RTC_FORMAT_FLOAT3,
                                                              3 * sizeof(float), in.vertex_count()));
        std::copy(in.vertices.begin(), in.vertices.end(), v);
        auto* f = static_cast<std::uint32_t*>(rtcSetNewGeometryBuffer(
            geometry, RTC_BUFFER_TYPE_INDEX, 0, RTC_FORMAT_UINT3, 3 * sizeof(std::uint32_t), in.face_count()));
        std::copy(in.faces.begin(), in.faces.end(), f);
        rtcCommitGeometry(geometry);
        rtcAttachGeometry(scene_, geometry);
        rtcReleaseGeometry(geometry);
        rtcCommitScene(scene_);
    }
    EmbreeScene(const EmbreeScene&) = delete;
    EmbreeScene& operator=(const EmbreeScene&) = delete;
    ~EmbreeScene() { rtcReleaseScene(scene_); }
    [[nodiscard]] RTCScene get() const { return scene_; }

private:
    RTCScene scene_;
};

void to_embree(const Ray<float>& r, RTCRay& e) {
    e.org_x = r.org.x; e.org_y = r.org.y; e.org_z = r.org.z; e.tnear = r.tmin;
    e.dir_x = r.dir.x; e.dir_y = r.dir.y; e.dir_z = r.dir.z; e.tfar = r.tmax;
    e.time = 0.0f; e.mask = 0xFFFFFFFFu; e.id = 0; e.flags = 0;
}

void trace_embree1(RTCScene scene, Query query, std::span<const Ray<float>> rays, std::size_t begin, std::size_t end,
                   Results& out) {
    RTCIntersectContext context;
    rtcInitIntersectContext(&context);
    for (std::size_t i = begin; i < end; ++i) {
        if (query == Query::closest) {
            RTCRayHit rh;
            to_embree(rays[i], rh.ray);
            rh.hit.geomID = RTC_INVALID_GEOMETRY_ID;
            rh.hit.instID[0] = RTC_INVALID_GEOMETRY_ID;
            rtcIntersect1(scene, &context, &rh);
            const bool hit = rh.hit.geomID != RTC_INVALID_GEOMETRY_ID;
            out.t[i] = hit ? rh.ray.tfar : inf;
            out.prim[i] = hit ? rh.hit.primID : boxwood::invalid_id;
        } else {
            RTCRay ray;
            to_embree(rays[i], ray);
            rtcOccluded1(scene, &context, &ray);
            out.occluded[i] = ray.tfar == -inf;
        }
    }
}

void trace_embree16(RTCScene scene, Query query, std::span<const Ray<float>> rays, std::size_t begin,
                    std::size_t end, Results& out) {
    RTCIntersectContext context;
    rtcInitIntersectContext(&context);
    for (std::size_t b = begin; b < end; b += 16) {
        const std::size_t n = std::min<std::size_t>(16, end - b);
        alignas(64) int valid[16];
        RTCRayHit16 rh;  // RTC_ALIGN(64) in rtcore_ray.h
        for (std::size_t k = 0; k < 16; ++k) {
            valid[k] = k < n ? -1 : 0;
            const Ray<float>& r = rays[b + std::min(k, n - 1)];
            rh.ray.org_x[k] = r.org.x; rh.ray.org_y[k] = r.org.y; rh.ray.org_z[k] = r.org.z; rh.ray.tnear[k] = r.tmin;
            rh.ray.dir_x[k] = r.dir.x; rh.ray.dir_y[k] = r.dir.y; rh.ray.dir_z[k] = r.dir.z; rh.ray.tfar[k] = r.tmax;
            rh.ray.time[k] = 0.0f; rh.ray.mask[k] = 0xFFFFFFFFu; rh.ray.id[k] = 0; rh.ray.flags[k] = 0;
            rh.hit.geomID[k] = RTC_INVALID_GEOMETRY_ID;
            rh.hit.instID[0][k] = RTC_INVALID_GEOMETRY_ID;
        }
        if (query == Query::closest) {
            rtcIntersect16(valid, scene, &context, &rh);
            for (std::size_t k = 0; k < n; ++k) {
                const bool hit = rh.hit.geomID[k] != RTC_INVALID_GEOMETRY_ID;
                out.t[b + k] = hit ? rh.ray.tfar[k] : inf;
                out.prim[b + k] = hit ? rh.hit.primID[k] : boxwood::invalid_id;
            }
        } else {
            rtcOccluded16(valid, scene, &context, &rh.ray);
            for (std::size_t k = 0; k < n; ++k) out.occluded[b + k] = rh.ray.tfar[k] == -inf;
        }
    }
}

// ---------------------------------------------------------------------------------------------------------------
// Embree's BVH builder API (rtcBuildBVH) building a boxwood::BinaryBvh<float>: the callbacks make a pointer tree
// in Embree's thread-local memory, which is then laid out in boxwood's order (siblings adjacent) with an explicit
// stack. Embree 3.13's rtcBuildBVH runs its Morton builder at LOW and its binned SAH builder at MEDIUM; at HIGH
// it adds spatial splits only when given a split callback, which is not given here (a split would reference a
// primitive twice, which a BinaryBvh over boxes must not), so HIGH is the binned SAH builder again.

struct BuilderNode {
    bool leaf;
};
struct BuilderInner : BuilderNode {
    BuilderNode* children[2];
    RTCBounds bounds[2];
};
struct BuilderLeaf : BuilderNode {
    std::uint32_t count;
    std::uint32_t ids[RTC_BUILD_MAX_PRIMITIVES_PER_LEAF];
};

struct BuilderUser {
    std::atomic<bool> bad_arity{false};  // a node with other than two children (maxBranchingFactor is 2)
};

void* builder_create_node(RTCThreadLocalAllocator alloc, unsigned int child_count, void* user) {
    if (child_count != 2) static_cast<BuilderUser*>(user)->bad_arity = true;
    auto* node = new (rtcThreadLocalAlloc(alloc, sizeof(BuilderInner), 16)) BuilderInner{};
    node->leaf = false;
    return node;
}
void builder_set_children(void* node, void** children, unsigned int count, void*) {
    for (unsigned i = 0; i < std::min(count, 2u); ++i)
        static_cast<BuilderInner*>(node)->children[i] = static_cast<BuilderNode*>(children[i]);
}
void builder_set_bounds(void* node, const RTCBounds** bounds, unsigned int count, void*) {
    for (unsigned i = 0; i < std::min(count, 2u); ++i) static_cast<BuilderInner*>(node)->bounds[i] = *bounds[i];
}
void* builder_create_leaf(RTCThreadLocalAllocator alloc, const RTCBuildPrimitive* prims, std::size_t count, void*) {
    auto* leaf = new (rtcThreadLocalAlloc(alloc, sizeof(BuilderLeaf), 16)) BuilderLeaf{};
    leaf->leaf = true;
    leaf->count = static_cast<std::uint32_t>(count);
    for (std::size_t i = 0; i < count; ++i) leaf->ids[i] = prims[i].primID;
    return leaf;
}

boxwood::Aabb<float> aabb_of(const RTCBounds& b) {
    return {{b.lower_x, b.lower_y, b.lower_z}, {b.upper_x, b.upper_y, b.upper_z}};
}

struct EmbreeBinaryBuild {
    boxwood::BinaryBvh<float> bvh;
    double build_ms = 0;    // rtcBuildBVH alone (the callbacks included)
    double convert_ms = 0;  // laying the pointer tree out as a BinaryBvh
};

EmbreeBinaryBuild build_embree_binary(RTCDevice device, std::span<const boxwood::Aabb<float>> boxes,
                                      RTCBuildQuality quality, std::size_t max_leaf_size,
                                      const boxwood::SahCost& sah) {
    // rtcBuildBVH reorders the primitive array, so it gets a fresh copy (not timed).
    std::vector<RTCBuildPrimitive> prims(boxes.size());
    for (std::size_t i = 0; i < boxes.size(); ++i) {
        const auto& b = boxes[i];
        prims[i] = {b.lo.x, b.lo.y, b.lo.z, 0u, b.hi.x, b.hi.y, b.hi.z, static_cast<unsigned>(i)};
    }
    BuilderUser user;
    RTCBVH handle = rtcNewBVH(device);
    RTCBuildArguments args = rtcDefaultBuildArguments();
    args.buildQuality = quality;
    args.maxBranchingFactor = 2;
    args.maxDepth = static_cast<unsigned>(boxwood::max_tree_depth);
    args.minLeafSize = 1;
    args.maxLeafSize = static_cast<unsigned>(max_leaf_size);
    args.traversalCost = sah.traversal_cost;
    args.intersectionCost = sah.intersection_cost;
    args.bvh = handle;
    args.primitives = prims.data();
    args.primitiveCount = prims.size();
    args.primitiveArrayCapacity = prims.size();
    args.createNode = builder_create_node;
    args.setNodeChildren = builder_set_children;
    args.setNodeBounds = builder_set_bounds;
    args.createLeaf = builder_create_leaf;
    args.userPtr = &user;

    EmbreeBinaryBuild out;
    auto start = std::chrono::steady_clock::now();
    const auto* root = static_cast<const BuilderNode*>(rtcBuildBVH(&args));
    out.build_ms = 1e3 * seconds_since(start);
    if (!root) throw std::runtime_error("rtcBuildBVH returned no tree");
    if (user.bad_arity) throw std::runtime_error("rtcBuildBVH made a node with other than two children");

    start = std::chrono::steady_clock::now();
    boxwood::Aabb<float> root_box;
    for (const auto& b : boxes) root_box.extend(b);
    struct Entry {
        const BuilderNode* node;
        std::uint32_t slot;
        boxwood::Aabb<float> box;
    };
    auto& bvh = out.bvh;
    bvh.nodes.reserve(2 * boxes.size());
    bvh.prim_ids.reserve(boxes.size());
    bvh.nodes.emplace_back();
    std::vector<Entry> stack{{root, 0, root_box}};
    while (!stack.empty()) {
        const Entry e = stack.back();
        stack.pop_back();
        bvh.nodes[e.slot].set_bounds(e.box);
        if (e.node->leaf) {
            const auto* leaf = static_cast<const BuilderLeaf*>(e.node);
            bvh.nodes[e.slot].index = static_cast<std::uint32_t>(bvh.prim_ids.size());
            bvh.nodes[e.slot].prim_count = leaf->count;
            bvh.prim_ids.insert(bvh.prim_ids.end(), leaf->ids, leaf->ids + leaf->count);
        } else {
            const auto* inner = static_cast<const BuilderInner*>(e.node);
            const auto first = static_cast<std::uint32_t>(bvh.nodes.size());
            bvh.nodes[e.slot].index = first;
            bvh.nodes[e.slot].prim_count = 0;
            bvh.nodes.resize(bvh.nodes.size() + 2);
            stack.push_back({inner->children[1], first + 1, aabb_of(inner->bounds[1])});
            stack.push_back({inner->children[0], first, aabb_of(inner->bounds[0])});
        }
    }
    out.convert_ms = 1e3 * seconds_since(start);
    rtcReleaseBVH(handle);
    return out;
}

// ---------------------------------------------------------------------------------------------------------------
// Agreement of two closest-hit passes and two any-hit passes, classified (docs/embree.md).

struct Agreement {
    std::size_t rays = 0;
    std::size_t agree = 0;       // same hit/miss; on a hit the same prim and t within the tolerance
    std::size_t ties = 0;        // both hit, t within the tolerance, different prim: a shared edge or vertex
    std::size_t t_differs = 0;   // both hit, t not within the tolerance (one of them leaked through an edge)
    std::size_t only_a = 0;      // a hit, b missed
    std::size_t only_b = 0;      // b hit, a missed
    std::size_t any_differs = 0; // the any-hit flags differ
    double disagree_rate = 0;    // (t_differs + only_a + only_b) / rays
    double any_disagree_rate = 0;
    bool passed = true;
};

constexpr double t_tolerance = 1e-4;     // relative
constexpr double max_disagreement = 1e-4;  // of the rays, not counting ties

Agreement compare(const Results& a, const Results& b, bool with_any) {
    Agreement g;
    g.rays = a.t.size();
    for (std::size_t i = 0; i < g.rays; ++i) {
        const bool ha = a.prim[i] != boxwood::invalid_id, hb = b.prim[i] != boxwood::invalid_id;
        if (with_any && a.occluded[i] != b.occluded[i]) ++g.any_differs;
        if (!ha && !hb) { ++g.agree; continue; }
        if (ha != hb) { ++(ha ? g.only_a : g.only_b); continue; }
        const double ta = a.t[i], tb = b.t[i];
        const bool close = std::abs(ta - tb) <= t_tolerance * std::max(std::abs(ta), std::abs(tb));
        if (!close) ++g.t_differs;
        else if (a.prim[i] != b.prim[i]) ++g.ties;
        else ++g.agree;
    }
    const double n = std::max<double>(1.0, double(g.rays));
    g.disagree_rate = double(g.t_differs + g.only_a + g.only_b) / n;
    g.any_disagree_rate = double(g.any_differs) / n;
    g.passed = g.disagree_rate <= max_disagreement && g.any_disagree_rate <= max_disagreement;
    return g;
}

// ---------------------------------------------------------------------------------------------------------------
// JSON out, by hand: a few nested objects of numbers and strings.

std::string num(double x) {
    if (!std::isfinite(x)) return "null";
    std::ostringstream s;
    s.precision(6);
    s << x;
    return s.str();
}
std::string count(std::size_t n) { return std::to_string(n); }
std::string quote(const std::string& s) {
    std::string out = "\"";
    for (char c : s) {
        if (c == '"' || c == '\\') out += '\\';
        out += c;
    }
    return out + "\"";
}
using Fields = std::vector<std::pair<std::string, std::string>>;
std::string object(const Fields& fields) {
    std::string out = "{";
    for (std::size_t i = 0; i < fields.size(); ++i)
        out += (i ? ", " : "") + quote(fields[i].first) + ": " + fields[i].second;
    return out + "}";
}
std::string array(const std::vector<std::string>& items) {
    std::string out = "[";
    for (std::size_t i = 0; i < items.size(); ++i) out += (i ? ",\n  " : "\n  ") + items[i];
    return out + (items.empty() ? "]" : "\n]");
}

std::string to_json(const Agreement& g) {
    return object({{"rays", count(g.rays)}, {"agree", count(g.agree)}, {"ties", count(g.ties)},
                   {"t_differs", count(g.t_differs)}, {"boxwood_only_hit", count(g.only_a)},
                   {"embree_only_hit", count(g.only_b)}, {"any_hit_differs", count(g.any_differs)},
                   {"disagree_rate", num(g.disagree_rate)}, {"any_disagree_rate", num(g.any_disagree_rate)},
                   {"passed", g.passed ? "true" : "false"}});
}

// ---------------------------------------------------------------------------------------------------------------

struct Options {
    std::string input, name = "mesh";
    std::size_t repeats = 5;
    std::size_t threads = 0;  // "all": 0 = hardware threads
    bool builders = true;
    std::string ratio;  // WORKLOAD:closest|any, or empty
};

Options parse(int argc, char** argv) {
    Options o;
    auto value = [&](int& i) -> std::string {
        if (i + 1 >= argc) throw std::invalid_argument(std::string(argv[i]) + " needs a value");
        return argv[++i];
    };
    for (int i = 1; i < argc; ++i) {
        const std::string a = argv[i];
        if (a == "--name") o.name = value(i);
        else if (a == "--repeats") o.repeats = std::stoul(value(i));
        else if (a == "--threads") o.threads = std::stoul(value(i));
        else if (a == "--no-builders") o.builders = false;
        else if (a == "--ratio") o.ratio = value(i);
        else if (!a.empty() && a[0] == '-') throw std::invalid_argument("unknown option " + a);
        else o.input = a;
    }
    if (o.input.empty()) throw std::invalid_argument("usage: embree_bench INPUT [--name NAME] [--repeats N] [--threads N] [--no-builders]");
    if (o.repeats < 1) throw std::invalid_argument("--repeats must be >= 1");
    if (o.threads == 0) o.threads = std::max(1u, std::thread::hardware_concurrency());
    return o;
}

void log(const std::string& s) { std::fprintf(stderr, "embree_bench: %s\n", s.c_str()); }

using Trace = std::function<void(Query, std::span<const Ray<float>>, std::size_t, std::size_t, Results&)>;

double pass_seconds(std::size_t threads, const Trace& trace, Query query, std::span<const Ray<float>> rays,
                    Results& out) {
    const auto start = std::chrono::steady_clock::now();
    run_threads(threads, rays.size(), [&](std::size_t b, std::size_t e) { trace(query, rays, b, e, out); });
    return seconds_since(start);
}

bool same_results(const Results& a, const Results& b, Query q) {
    return q == Query::closest ? (a.prim == b.prim && std::memcmp(a.t.data(), b.t.data(), a.t.size() * sizeof(float)) == 0)
                               : a.occluded == b.occluded;
}

// --ratio (see the header).
int run_ratio(const Options& opt, const Input& in) {
    const std::size_t colon = opt.ratio.find(':');
    const std::string name = opt.ratio.substr(0, colon), what = colon == std::string::npos ? "" : opt.ratio.substr(colon + 1);
    if (what != "closest" && what != "any") throw std::invalid_argument("--ratio needs WORKLOAD:closest or WORKLOAD:any");
    const Query query = what == "closest" ? Query::closest : Query::any;
    const Workload* wl = nullptr;
    for (const Workload& w : in.workloads)
        if (w.name == name) wl = &w;
    if (!wl) throw std::invalid_argument("no workload " + name + " in " + opt.input);
    const std::span<const Ray<float>> rays(wl->rays);
    const BoxwoodScene scene = build_boxwood(in, nullptr);
    EmbreeDevice device(1);
    const EmbreeScene embree(device.get(), in, RTC_BUILD_QUALITY_MEDIUM);
    Results a(rays.size()), b(rays.size());
    const Trace bw = [&](Query q, auto r, std::size_t i, std::size_t e, Results& o) { trace_boxwood(scene, q, r, i, e, o); };
    const Trace em = [&](Query q, auto r, std::size_t i, std::size_t e, Results& o) { trace_embree1(embree.get(), q, r, i, e, o); };
    pass_seconds(1, bw, query, rays, a);
    pass_seconds(1, em, query, rays, b);
    if (!compare(a, b, query == Query::any).passed) {
        log(name + ": boxwood and Embree disagree; nothing timed");
        return 1;
    }
    std::vector<double> rate, ratio;
    for (std::size_t r = 0; r < opt.repeats; ++r) {
        const double x = double(rays.size()) / pass_seconds(1, bw, query, rays, a) / 1e6;
        const double y = double(rays.size()) / pass_seconds(1, em, query, rays, b) / 1e6;
        rate.push_back(x);
        ratio.push_back(x / y);
    }
    std::printf("%s %s %s boxwood %.3f Mrays/s ratio %.3f\n", opt.name.c_str(), name.c_str(), what.c_str(), median(rate),
                median(ratio));
    return 0;
}

int run(const Options& opt) {
    const Input in = read_input(opt.input);
    if (!opt.ratio.empty()) return run_ratio(opt, in);
    const std::size_t all = opt.threads;
    const std::vector<std::pair<std::string, std::size_t>> settings{{"1", 1}, {"all", all}};
    log(opt.name + ": " + std::to_string(in.face_count()) + " triangles, " + std::to_string(in.workloads.size()) +
        " workloads, threads 1 and " + std::to_string(all));
    std::vector<std::string> failures;

    // Build times: boxwood (ThreadPool of t) and Embree (device threads=t), interleaved.
    Fields build_fields;
    for (const auto& [label, t] : settings) {
        std::unique_ptr<boxwood::ThreadPool> pool = t > 1 ? std::make_unique<boxwood::ThreadPool>(t) : nullptr;
        EmbreeDevice device(t);
        std::vector<double> bw, em;
        for (std::size_t r = 0; r < opt.repeats; ++r) {
            auto start = std::chrono::steady_clock::now();
            { const BoxwoodScene s = build_boxwood(in, pool.get()); }
            bw.push_back(1e3 * seconds_since(start));
            start = std::chrono::steady_clock::now();
            { const EmbreeScene s(device.get(), in, RTC_BUILD_QUALITY_MEDIUM); }
            em.push_back(1e3 * seconds_since(start));
        }
        build_fields.push_back({label, object({{"boxwood", num(median(bw))}, {"embree", num(median(em))},
                                               {"ratio", num(median(bw) / median(em))}})});
    }

    boxwood::ThreadPool pool(all);
    EmbreeDevice device(all);
    const BoxwoodScene boxwood_scene = build_boxwood(in, &pool);
    const EmbreeScene embree_scene(device.get(), in, RTC_BUILD_QUALITY_MEDIUM);
    const bool native16 = rtcGetDeviceProperty(device.get(), RTC_DEVICE_PROPERTY_NATIVE_RAY16_SUPPORTED) != 0;
    const std::vector<std::pair<std::string, Trace>> contenders{
        {"boxwood", [&](Query q, auto rays, std::size_t b, std::size_t e, Results& o) { trace_boxwood(boxwood_scene, q, rays, b, e, o); }},
        {"embree", [&](Query q, auto rays, std::size_t b, std::size_t e, Results& o) { trace_embree1(embree_scene.get(), q, rays, b, e, o); }},
        {"embree16", [&](Query q, auto rays, std::size_t b, std::size_t e, Results& o) { trace_embree16(embree_scene.get(), q, rays, b, e, o); }},
        {"boxwood_batch", [&](Query q, auto rays, std::size_t b, std::size_t e, Results& o) { trace_boxwood_batch(boxwood_scene, q, rays, b, e, o); }},
    };

    std::vector<std::string> workload_json;
    std::vector<Results> boxwood_reference;  // per workload, for the builder table's checks
    for (const Workload& wl : in.workloads) {
        const std::span<const Ray<float>> rays(wl.rays);
        // Check before timing: every contender's closest and any hits against boxwood's.
        std::vector<Results> reference;
        for (const auto& c : contenders) {
            Results r(rays.size());
            pass_seconds(all, c.second, Query::closest, rays, r);
            pass_seconds(all, c.second, Query::any, rays, r);
            reference.push_back(std::move(r));
        }
        const Agreement g1 = compare(reference[0], reference[1], true);
        const Agreement g16 = compare(reference[0], reference[2], true);
        const Agreement gb = compare(reference[0], reference[3], true);
        // boxwood's own any-hit must say what its closest hit says (the rays' intervals are the same).
        std::size_t inconsistent = 0;
        for (std::size_t i = 0; i < rays.size(); ++i)
            inconsistent += reference[0].occluded[i] != (reference[0].prim[i] != boxwood::invalid_id);
        for (const auto& [what, g] : {std::pair{"embree", g1}, std::pair{"embree16", g16}, std::pair{"boxwood batch", gb}})
            if (!g.passed) failures.push_back(wl.name + ": boxwood vs " + what + " disagree on " +
                                              std::to_string(g.t_differs + g.only_a + g.only_b) + " closest and " +
                                              std::to_string(g.any_differs) + " any-hit rays of " + std::to_string(g.rays));
        if (inconsistent) failures.push_back(wl.name + ": boxwood any-hit differs from its closest hit on " + std::to_string(inconsistent) + " rays");
        std::size_t hits = 0;
        for (std::uint32_t p : reference[0].prim) hits += p != boxwood::invalid_id;
        log(wl.name + ": " + std::to_string(rays.size()) + " rays, " + std::to_string(hits) + " hits; ties " +
            std::to_string(g1.ties) + ", disagreements " + std::to_string(g1.t_differs + g1.only_a + g1.only_b) +
            " closest, " + std::to_string(g1.any_differs) + " any-hit");

        Fields query_fields;
        for (const Query q : {Query::closest, Query::any}) {
            Fields thread_fields;
            for (const auto& [label, t] : settings) {
                std::vector<std::vector<double>> mrays(contenders.size());
                std::vector<Results> outs(contenders.size(), Results(rays.size()));
                for (std::size_t r = 0; r < opt.repeats; ++r)
                    for (std::size_t k = 0; k < contenders.size(); ++k) {
                        // Alternate the order so that drift in the machine's load falls on both alike.
                        const std::size_t c = r % 2 ? contenders.size() - 1 - k : k;
                        mrays[c].push_back(double(rays.size()) / pass_seconds(t, contenders[c].second, q, rays, outs[c]) / 1e6);
                    }
                for (std::size_t c = 0; c < contenders.size(); ++c)
                    if (!same_results(outs[c], reference[c], q))
                        failures.push_back(wl.name + ": " + contenders[c].first + " gave different results on " + label + " threads");
                const double b = median(mrays[0]), e1 = median(mrays[1]), e16 = median(mrays[2]), bb = median(mrays[3]);
                thread_fields.push_back({label, object({{"boxwood", num(b)}, {"embree", num(e1)}, {"embree16", num(e16)},
                                                        {"ratio", num(b / e1)}, {"ratio16", num(b / e16)},
                                                        {"batch", num(bb)}, {"batch_ratio", num(bb / e1)},
                                                        {"batch_ratio16", num(bb / e16)}})});
            }
            query_fields.push_back({q == Query::closest ? "closest" : "any", object(thread_fields)});
            log(wl.name + (q == Query::closest ? " closest" : " any-hit") + " timed");
        }
        workload_json.push_back(object({{"name", quote(wl.name)}, {"rays", count(rays.size())},
                                        {"hits", count(hits)}, {"agreement", to_json(g1)},
                                        {"agreement16", to_json(g16)}, {"closest", query_fields[0].second},
                                        {"any", query_fields[1].second}}));
        boxwood_reference.push_back(std::move(reference[0]));
    }

    // The builder comparison (all threads): Embree's scene builds at each quality; then binary trees from Embree's
    // builder API and from boxwood's builders over the same boxes, checked, measured and traced by boxwood.
    std::vector<std::string> scene_rows, builder_rows;
    if (opt.builders) {
        const std::array<std::pair<const char*, RTCBuildQuality>, 3> qualities{
            {{"low", RTC_BUILD_QUALITY_LOW}, {"medium", RTC_BUILD_QUALITY_MEDIUM}, {"high", RTC_BUILD_QUALITY_HIGH}}};
        auto trace_rates = [&](const Trace& trace, const std::string& row, std::vector<std::vector<double>>& rates) {
            for (std::size_t w = 0; w < in.workloads.size(); ++w) {
                const std::span<const Ray<float>> rays(in.workloads[w].rays);
                Results out(rays.size());
                rates[w].push_back(double(rays.size()) / pass_seconds(all, trace, Query::closest, rays, out) / 1e6);
                const Agreement g = compare(boxwood_reference[w], out, false);
                if (!g.passed) failures.push_back(row + " on " + in.workloads[w].name + ": disagrees with boxwood on " +
                                                  std::to_string(g.t_differs + g.only_a + g.only_b) + " rays");
            }
        };
        auto rate_fields = [&](const std::vector<std::vector<double>>& rates) {
            Fields f;
            for (std::size_t w = 0; w < in.workloads.size(); ++w) f.push_back({in.workloads[w].name, num(median(rates[w]))});
            return object(f);
        };

        for (const auto& [qname, quality] : qualities) {
            std::vector<double> build_ms;
            std::vector<std::vector<double>> rates(in.workloads.size());
            for (std::size_t r = 0; r < opt.repeats; ++r) {
                const auto start = std::chrono::steady_clock::now();
                const EmbreeScene scene(device.get(), in, quality);
                build_ms.push_back(1e3 * seconds_since(start));
                const RTCScene handle = scene.get();
                trace_rates([&](Query q, auto rays, std::size_t b, std::size_t e, Results& o) { trace_embree1(handle, q, rays, b, e, o); },
                            std::string("embree scene ") + qname, rates);
            }
            scene_rows.push_back(object({{"quality", quote(qname)}, {"build_ms", num(median(build_ms))},
                                         {"mrays_per_s", rate_fields(rates)}}));
            log(std::string("embree scene build ") + qname + " done");
        }

        const auto tris = boxwood_triangles(in, &pool);
        std::vector<boxwood::Aabb<float>> boxes(tris.size());
        boxwood::triangle_bounds<float>(tris, boxes, &pool);
        const boxwood::BuildRecipe<float> defaults;
        const std::size_t max_leaf = defaults.binned_sah.max_leaf_size;
        const boxwood::SahCost sah = defaults.binned_sah.sah;

        struct Row {
            std::string name, source;
            std::function<EmbreeBinaryBuild()> build;
        };
        std::vector<Row> rows;
        for (const auto& [qname, quality] : qualities)
            rows.push_back({std::string("embree_") + qname, "embree rtcBuildBVH",
                            [&, quality = quality] { return build_embree_binary(device.get(), boxes, quality, max_leaf, sah); }});
        auto boxwood_row = [&](boxwood::BuilderKind kind, boxwood::OptimizerKind optimizer) {
            boxwood::BuildRecipe<float> recipe;
            recipe.builder = kind;
            recipe.optimizer = optimizer;
            std::string name(boxwood::name(kind));
            if (optimizer != boxwood::OptimizerKind::none) name += "+" + std::string(boxwood::name(optimizer));
            rows.push_back({name, "boxwood build_bvh", [&, recipe] {
                                EmbreeBinaryBuild b;
                                const auto start = std::chrono::steady_clock::now();
                                b.bvh = boxwood::build_bvh<float>(boxes, recipe, &pool);
                                b.build_ms = 1e3 * seconds_since(start);
                                return b;
                            }});
        };
        boxwood_row(boxwood::BuilderKind::lbvh, boxwood::OptimizerKind::none);
        boxwood_row(boxwood::BuilderKind::ploc, boxwood::OptimizerKind::none);
        boxwood_row(boxwood::BuilderKind::binned_sah, boxwood::OptimizerKind::none);
        boxwood_row(boxwood::BuilderKind::sweep_sah, boxwood::OptimizerKind::none);
        boxwood_row(boxwood::BuilderKind::sweep_sah, boxwood::OptimizerKind::reinsertion);

        // Repeats outermost, rows inside: each row's builds and passes spread over the whole measurement.
        std::vector<std::vector<double>> build_ms(rows.size()), convert_ms(rows.size());
        std::vector<std::vector<std::vector<double>>> rates(rows.size(), std::vector<std::vector<double>>(in.workloads.size()));
        std::vector<std::optional<boxwood::TreeMetrics>> metrics(rows.size());
        for (std::size_t r = 0; r < opt.repeats; ++r)
            for (std::size_t k = 0; k < rows.size(); ++k) {
                EmbreeBinaryBuild b = rows[k].build();
                build_ms[k].push_back(b.build_ms);
                convert_ms[k].push_back(b.convert_ms);
                if (!metrics[k]) {
                    boxwood::test::TreeCheck check;
                    check.max_leaf_size = max_leaf;
                    const std::string problem = boxwood::test::check_tree<float>(b.bvh, boxes, check);
                    if (!problem.empty()) throw std::runtime_error(rows[k].name + " tree is invalid: " + problem);
                    metrics[k] = boxwood::compute_metrics(b.bvh, sah);
                }
                const BoxwoodScene scene = scene_of(std::move(b.bvh), tris, &pool);
                trace_rates([&](Query q, auto rays, std::size_t bb, std::size_t e, Results& o) { trace_boxwood(scene, q, rays, bb, e, o); },
                            rows[k].name, rates[k]);
            }
        for (std::size_t k = 0; k < rows.size(); ++k) {
            const boxwood::TreeMetrics& m = *metrics[k];
            builder_rows.push_back(object({{"name", quote(rows[k].name)}, {"source", quote(rows[k].source)},
                                           {"build_ms", num(median(build_ms[k]))}, {"convert_ms", num(median(convert_ms[k]))},
                                           {"sah_cost", num(m.sah_cost)}, {"nodes", count(m.nodes)},
                                           {"leaves", count(m.leaves)}, {"max_depth", count(m.max_depth)},
                                           {"mean_leaf_size", num(m.mean_leaf_size)}, {"tree_check", quote("ok")},
                                           {"mrays_per_s", rate_fields(rates[k])}}));
        }
        log("builder comparison done");
    }

    for (const auto& f : failures) log("check failed: " + f);
    const bool passed = failures.empty();
    std::vector<std::string> failure_json;
    for (const auto& f : failures) failure_json.push_back(quote(f));
    const std::string json = object({
        {"mesh", quote(opt.name)},
        {"triangles", count(in.face_count())},
        {"vertices", count(in.vertex_count())},
        {"embree_version", quote(RTC_VERSION_STRING)},
        {"embree_native_ray16", native16 ? "true" : "false"},
        {"threads", object({{"1", "1"}, {"all", count(all)}})},
        {"repeats", count(opt.repeats)},
        {"t_tolerance", num(t_tolerance)},
        {"max_disagreement", num(max_disagreement)},
        {"build_ms", object(build_fields)},
        {"workloads", array(workload_json)},
        {"embree_scene_builds", array(scene_rows)},
        {"builders", array(builder_rows)},
        {"failures", array(failure_json)},
        {"agreement_passed", passed ? "true" : "false"},
    });
    std::printf("%s\n", json.c_str());
    return passed ? 0 : 1;
}

}  // namespace

int main(int argc, char** argv) {
    try {
        return run(parse(argc, argv));
    } catch (const std::exception& e) {
        std::fprintf(stderr, "embree_bench: %s\n", e.what());
        return 2;
    }
}
