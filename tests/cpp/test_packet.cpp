// traverse/packet.hpp: which rays make a packet, and packets traced against the single-ray 8-wide kernel
// (the same t bits, (u, v), hit/miss, and the same prim unless two triangles tie at that t) and the
// brute-force oracle, closest and any hit, on generated scenes and the shared meshes; the batch entry points
// with packets on and off.
#include <gtest/gtest.h>

#include <functional>

#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <random>
#include <string>
#include <vector>

#include "boxwood/mesh_bvh.hpp"
#include "boxwood/traverse/packet.hpp"
#include "boxwood/wide_mesh_bvh.hpp"
#include "boxwood/extern_templates.hpp"
#include "oracle.hpp"
#include "scenes.hpp"

namespace {

using namespace boxwood;
using namespace boxwood::test;
constexpr float inf = std::numeric_limits<float>::infinity();
using V = Vec3<float>;

V normalized(V v) {
    const float l = std::sqrt(v.x * v.x + v.y * v.y + v.z * v.z);
    return {v.x / l, v.y / l, v.z / l};
}

// Pinhole camera rays, row-major, `fov` radians across the image, looking from eye at target.
std::vector<Ray<float>> camera_rays(V eye, V target, std::size_t w, std::size_t h, float fov) {
    const V f = normalized(target - eye);
    const V up = std::fabs(f.y) > 0.9f ? V{1, 0, 0} : V{0, 1, 0};
    const V r = normalized(V{f.y * up.z - f.z * up.y, f.z * up.x - f.x * up.z, f.x * up.y - f.y * up.x});
    const V u{r.y * f.z - r.z * f.y, r.z * f.x - r.x * f.z, r.x * f.y - r.y * f.x};
    const float s = std::tan(fov / 2);
    std::vector<Ray<float>> rays;
    for (std::size_t y = 0; y < h; ++y)
        for (std::size_t x = 0; x < w; ++x) {
            const float px = (2 * (float(x) + 0.5f) / float(w) - 1) * s;
            const float py = (1 - 2 * (float(y) + 0.5f) / float(h)) * s * float(h) / float(w);
            rays.push_back({eye, 0.0f, f + r * px + u * py, inf});
        }
    return rays;
}

// A scene of closed spheres inside a soup of loose triangles.
std::vector<Triangle<float>> spheres_and_soup(std::uint32_t seed) {
    std::vector<Triangle<float>> tris = make_soup(3000, seed, 8.0f);
    for (int i = 0; i < 5; ++i) {
        const float c = float(i) - 2.0f;
        const auto s = make_sphere(3, {c * 2.5f, 0.5f * c, 0.0f}, 1.0f + 0.2f * float(i)).triangles();
        tris.insert(tris.end(), s.begin(), s.end());
    }
    return tris;
}

// Camera rays of a 256-wide image `rows` high towards spheres_and_soup's scene, then scattered rays from
// normal_distribution(seed) up to `total` rays.
std::vector<Ray<float>> camera_then_scattered(std::size_t rows, std::size_t total, std::uint32_t seed) {
    std::vector<Ray<float>> rays = camera_rays({0, 0, -18}, {0, 0, 0}, 256, rows, 0.7f);
    std::mt19937 rng(seed);
    std::normal_distribution<float> g;
    while (rays.size() < total) rays.push_back({{g(rng) * 5, g(rng) * 5, g(rng) * 5}, 0.0f, {g(rng), g(rng), g(rng)}, inf});
    return rays;
}

bool same_bits(float a, float b) { return std::memcmp(&a, &b, sizeof a) == 0; }

// Expects the packet's hit to be the single-ray kernel's: hit/miss and t bit for bit; the prim and (u, v)
// too, or else another triangle that the watertight test hits at the same t.
void expect_same_hit(const MeshBvh<float>& mesh, const std::vector<Triangle<float>>& by_id, const Ray<float>& ray,
                     const Hit<float>& packet, const Hit<float>& single, std::size_t i) {
    ASSERT_EQ(packet.found(), single.found()) << "ray " << i;
    if (!single.found()) return;
    ASSERT_TRUE(same_bits(packet.t, single.t)) << "ray " << i << ": t " << packet.t << " vs " << single.t;
    if (packet.prim == single.prim) {
        EXPECT_TRUE(same_bits(packet.u, single.u) && same_bits(packet.v, single.v)) << "ray " << i;
        return;
    }
    const auto th = watertight_hit(by_id[packet.prim], ray);
    ASSERT_TRUE(th.has_value()) << "ray " << i << ": packet prim " << packet.prim << " is not hit";
    EXPECT_TRUE(same_bits(th->t, single.t)) << "ray " << i << ": a different prim at a different t";
    (void)mesh;
}

// Traces every group of eight with make_packet (when it accepts) and compares it with single rays; returns
// how many groups made packets.
std::size_t compare_packets(const MeshBvh<float>& mesh, const std::vector<Triangle<float>>& by_id,
                            const std::vector<Ray<float>>& rays, float spread) {
    const WideNode<8>* nodes = mesh.wide.nodes.data();
    const TriangleBlock* blocks = mesh.wide.blocks.data();
    std::size_t packets = 0;
    for (std::size_t i = 0; i + packet_width <= rays.size(); i += packet_width) {
        RayPacket p;
        if (!make_packet(&rays[i], spread, p)) continue;
        ++packets;
        Hit<float> hits[packet_width];
        bool occ[packet_width];
        intersect_packet(nodes, blocks, p, hits);
        occluded_packet(nodes, blocks, p, occ);
        for (std::size_t k = 0; k < packet_width; ++k) {
            const Ray<float>& ray = rays[i + k];
            expect_same_hit(mesh, by_id, ray, hits[k], intersect(mesh.wide, ray), i + k);
            EXPECT_EQ(occ[k], occluded(mesh.wide, ray)) << "ray " << i + k;
            if (::testing::Test::HasFatalFailure()) return packets;
        }
    }
    return packets;
}

class PacketTest : public ::testing::Test {
protected:
    void SetUp() override {
        if (!packets_supported()) GTEST_SKIP() << "this CPU has no AVX2: the packet kernels do not run (batches trace single rays)";
    }
};

TEST_F(PacketTest, MakePacketTakesCoherentRaysOnly) {
    const std::vector<Ray<float>> cam = camera_rays({0, 0, -10}, {0, 0, 0}, 1024, 4, 0.8f);
    RayPacket p;
    EXPECT_TRUE(make_packet(&cam[0], 0.0f, p));  // one origin: no spread needed
    // Each lane holds its ray's slab and watertight data, bit for bit; the intervals hold every lane.
    for (std::size_t k = 0; k < packet_width; ++k) {
        const RayBoxPrecomputed<float> rb(cam[k]);
        const WatertightRay<float> wr(cam[k]);
        EXPECT_EQ(p.kx[k], wr.kx);
        EXPECT_EQ(p.ky[k], wr.ky);
        EXPECT_EQ(p.kz[k], wr.kz);
        EXPECT_TRUE(same_bits(p.sx[k], wr.sx) && same_bits(p.sy[k], wr.sy) && same_bits(p.sz[k], wr.sz)) << k;
        EXPECT_TRUE(same_bits(p.tmin[k], cam[k].tmin) && same_bits(p.tmax[k], cam[k].tmax)) << k;
        for (std::size_t a = 0; a < 3; ++a) {
            EXPECT_TRUE(same_bits(p.org[a][k], rb.org[a]) && same_bits(p.inv[a][k], rb.inv_dir[a])) << k << " " << a;
            EXPECT_LE(p.inv_lo[a], rb.inv_dir[a]);
            EXPECT_GE(p.inv_hi[a], rb.inv_dir[a]);
            EXPECT_EQ(p.near_row[a], int(a) + 3 * rb.octant[a]);
        }
    }
    // Rays of every octant, and ones whose largest axis (the watertight permutation) differs lane to lane.
    // Ties between components (largest_axis takes x, then y) where the lanes' directions are equal.
    for (const V d : {V{1, 2, 3}, V{-1, 2, 3}, V{1, -2, 3}, V{1, 2, -3}, V{-3, -2, -1}, V{2, -3, 1}, V{-1, 1.001f, -1},
                      V{2, 2, 1}, V{-2, 1, -2}, V{1, -3, 3}, V{-1, -1, -1}})
    for (const float step : {0.0f, 0.001f}) {
        std::vector<Ray<float>> r(packet_width);
        for (std::size_t k = 0; k < packet_width; ++k) r[k] = {{1, 2, 3}, 0.5f, d + V{1, 1, 1} * (step * float(k) * (d.x > 0 ? 1.0f : -1.0f)), 9.0f};
        RayPacket q;
        ASSERT_TRUE(make_packet(r.data(), 0.0f, q)) << d.x << " " << d.y << " " << d.z;
        for (std::size_t k = 0; k < packet_width; ++k) {
            const WatertightRay<float> wr(r[k]);
            EXPECT_TRUE(q.kx[k] == wr.kx && q.ky[k] == wr.ky && q.kz[k] == wr.kz && same_bits(q.sx[k], wr.sx) &&
                        same_bits(q.sy[k], wr.sy) && same_bits(q.sz[k], wr.sz));
        }
    }
    auto with = [&](auto&& change) {
        std::vector<Ray<float>> r(cam.begin(), cam.begin() + packet_width);
        change(r);
        RayPacket q;
        return make_packet(r.data(), 0.01f, q);
    };
    EXPECT_TRUE(with([](auto&) {}));
    EXPECT_FALSE(with([](auto& r) { r[3].dir.x = -r[3].dir.x + (r[3].dir.x == 0 ? -1e-3f : 0.0f); })) << "another octant";
    EXPECT_FALSE(with([](auto& r) { r[5].dir.y = 0.0f; })) << "a zero component";
    EXPECT_FALSE(with([](auto& r) { r[2].dir = {r[2].dir.x + 0.2f, r[2].dir.y, r[2].dir.z}; })) << "directions apart";
    EXPECT_FALSE(with([](auto& r) { r[7].org.x += 0.02f; })) << "origins apart";
    EXPECT_TRUE(with([](auto& r) { r[7].org.x += 0.005f; })) << "origins within the spread";
    EXPECT_FALSE(with([](auto& r) { r[1].org.z = inf; })) << "an infinite origin";
    EXPECT_FALSE(with([](auto& r) { r[4].tmax = std::nanf(""); })) << "a NaN tmax";
    EXPECT_FALSE(with([](auto& r) { r[0].dir.z = std::nanf(""); })) << "a NaN direction";
    EXPECT_FALSE(with([](auto& r) { r[6].dir = r[6].dir * 1e-30f; r[6].dir.x = 1e-45f; })) << "an infinite reciprocal";
    // Diffuse-like rays from one point: random directions never make a packet.
    std::mt19937 rng(3);
    std::normal_distribution<float> g;
    std::size_t made = 0;
    for (int t = 0; t < 200; ++t) {
        std::vector<Ray<float>> r(packet_width);
        for (auto& ray : r) ray = {{0, 0, 0}, 0.0f, {g(rng), g(rng), g(rng)}, inf};
        RayPacket q;
        made += make_packet(r.data(), 1.0f, q);
    }
    EXPECT_EQ(made, 0u);
}

// make_packet_xyz reads eight rays from (n, 3) arrays and make_packet_strided from strided ones (here the
// halves of an (n, 6) array): each accepts exactly the groups make_packet accepts and fills the same packet,
// bit for bit; and intersect_each over a reader that offers it gives the same hits
// as over one that does not, bad rays inside a group included.
TEST_F(PacketTest, PacketsFromXyzArraysEqualPacketsFromRays) {
    std::vector<std::vector<Ray<float>>> groups;
    const std::vector<Ray<float>> cam = camera_rays({0, 0, -10}, {0, 0, 0}, 1024, 2, 0.8f);
    for (std::size_t i = 0; i + packet_width <= cam.size(); i += packet_width)
        groups.emplace_back(cam.begin() + std::ptrdiff_t(i), cam.begin() + std::ptrdiff_t(i + packet_width));
    for (const V d : {V{1, 2, 3}, V{-1, 2, 3}, V{1, -2, 3}, V{1, 2, -3}, V{-3, -2, -1}, V{2, -3, 1}, V{-1, 1.001f, -1}}) {
        std::vector<Ray<float>> r(packet_width);
        for (std::size_t k = 0; k < packet_width; ++k) r[k] = {{1, 2, 3 + 0.001f * float(k)}, 0.0f, d + V{1, 1, 1} * (0.001f * float(k)), inf};
        groups.push_back(r);
    }
    const float nan = std::nanf("");
    const std::function<void(Ray<float>&)> changes[] = {
        [](Ray<float>& r) { r.dir.x = -r.dir.x + (r.dir.x == 0 ? -1e-3f : 0.0f); }, [](Ray<float>& r) { r.dir.y = 0.0f; },
        [](Ray<float>& r) { r.org.x += 0.02f; }, [](Ray<float>& r) { r.org.z = inf; }, [&](Ray<float>& r) { r.dir.z = nan; },
        [&](Ray<float>& r) { r.org.y = nan; }, [](Ray<float>& r) { r.dir = {0, 0, 0}; }};
    for (const auto& change : changes)
        for (std::size_t lane : {0u, 3u, 7u}) {
            std::vector<Ray<float>> r = groups[5];
            change(r[lane]);
            groups.push_back(r);
        }
    std::mt19937 rng(4);
    std::normal_distribution<float> g;
    for (int t = 0; t < 20; ++t) {
        std::vector<Ray<float>> r(packet_width);
        for (auto& ray : r) ray = {{0, 0, 0}, 0.0f, {g(rng), g(rng), g(rng)}, inf};
        groups.push_back(r);
    }
    std::size_t accepted = 0;
    for (const float tmin : {0.0f, 0.25f})
        for (const float tmax : {inf, 30.0f})
            for (std::size_t n = 0; n < groups.size(); ++n) {
                std::vector<Ray<float>> r = groups[n];
                float o[3 * packet_width], d[3 * packet_width], od[6 * packet_width];  // od: an (n, 6) array
                for (std::size_t k = 0; k < packet_width; ++k) {
                    r[k].tmin = tmin, r[k].tmax = tmax;
                    for (std::size_t a = 0; a < 3; ++a) {
                        o[3 * k + a] = r[k].org[a], d[3 * k + a] = r[k].dir[a];
                        od[6 * k + a] = r[k].org[a], od[6 * k + 3 + a] = r[k].dir[a];
                    }
                }
                for (const float spread : {0.0f, 0.01f}) {
                    RayPacket p, q;
                    std::memset(static_cast<void*>(&p), 0, sizeof p);
                    std::memset(static_cast<void*>(&q), 0, sizeof q);
                    const bool made = make_packet(r.data(), spread, p);
                    ASSERT_EQ(make_packet_xyz(o, d, tmin, tmax, spread, q), made) << "group " << n;
                    if (made) {
                        EXPECT_EQ(std::memcmp(&p, &q, sizeof p), 0) << "group " << n;
                    }
                    for (const bool interleaved : {false, true}) {
                        RayPacket s;
                        std::memset(static_cast<void*>(&s), 0, sizeof s);
                        const bool got = interleaved ? make_packet_strided(od, 24, od + 3, 24, tmin, tmax, spread, s)
                                                     : make_packet_strided(o, 12, d, 12, tmin, tmax, spread, s);
                        ASSERT_EQ(got, made) << "group " << n << " interleaved " << interleaved;
                        if (made) {
                            EXPECT_EQ(std::memcmp(&p, &s, sizeof p), 0) << "group " << n << " interleaved " << interleaved;
                        }
                    }
                    accepted += made;
                }
            }
    EXPECT_GT(accepted, groups.size());

    const auto tris = spheres_and_soup(6);
    const MeshBvh<float> mesh = build_mesh_bvh<float>(tris);
    std::vector<Ray<float>> rays = camera_rays({0, 0, -18}, {0, 0, 0}, 128, 24, 0.7f);
    for (int i = 0; i < 203; ++i) rays.push_back({{g(rng) * 5, g(rng) * 5, g(rng) * 5}, 0.0f, {g(rng), g(rng), g(rng)}, inf});
    rays[45].dir.y = nan;
    rays[300].org.x = inf;
    std::vector<float> o(3 * rays.size()), d(3 * rays.size());
    for (std::size_t i = 0; i < rays.size(); ++i)
        for (std::size_t a = 0; a < 3; ++a) o[3 * i + a] = rays[i].org[a], d[3 * i + a] = rays[i].dir[a];
    struct Plain {
        const float *o, *d;
        Ray<float> operator()(std::size_t i) const {
            return {{o[3 * i], o[3 * i + 1], o[3 * i + 2]}, 0.0f, {d[3 * i], d[3 * i + 1], d[3 * i + 2]}, inf};
        }
    };
    struct Packing : Plain {
        bool make_packet(std::size_t i, float spread, RayPacket& p) const {
            return make_packet_xyz(o + 3 * i, d + 3 * i, 0.0f, inf, spread, p);
        }
    };
    ThreadPool pool(2);
    for (std::size_t threads : {1u, 2u}) {
        std::vector<Hit<float>> a(rays.size()), b(rays.size());
        std::size_t bad_a = 0, bad_b = 0;
        try {
            intersect_each(mesh, rays.size(), Plain{o.data(), d.data()},
                           [&](std::size_t i, const Ray<float>&, const Hit<float>& h) { a[i] = h; }, &pool, {.threads = threads});
        } catch (const InputError& e) {
            bad_a = e.index();
        }
        try {
            intersect_each(mesh, rays.size(), Packing{{o.data(), d.data()}},
                           [&](std::size_t i, const Ray<float>&, const Hit<float>& h) { b[i] = h; }, &pool, {.threads = threads});
        } catch (const InputError& e) {
            bad_b = e.index();
        }
        EXPECT_EQ(bad_a, 45u);
        EXPECT_EQ(bad_b, 45u);
        std::size_t found = 0;
        for (std::size_t i = 0; i < rays.size(); ++i) {
            if (i == 45 || i == 300) continue;
            expect_same_hit(mesh, tris, rays[i], a[i], b[i], i);
            EXPECT_TRUE(same_bits(a[i].t, b[i].t) && a[i].prim == b[i].prim) << "ray " << i;
            found += b[i].found();
            if (HasFailure()) return;
        }
        EXPECT_GT(found, rays.size() / 4);
    }
}

TEST_F(PacketTest, CameraRaysEqualSingleRaysOnGeneratedScenes) {
    for (std::uint32_t seed : {1u, 2u}) {
        const auto tris = spheres_and_soup(seed);
        const MeshBvh<float> mesh = build_mesh_bvh<float>(tris);
        ASSERT_FALSE(mesh.wide.empty());
        const float spread = packet_origin_spread(mesh.wide.nodes[0]);
        std::size_t total = 0, packets = 0;
        for (const V eye : {V{0, 0, -20}, V{3, 7, 11}, V{0.3f, 0.2f, 0.1f}, V{-15, -2, 1}}) {
            // Sanitizers trace fewer rows, not narrower ones: eight pixels of a narrower image are too far apart to make packets.
            std::vector<Ray<float>> rays = camera_rays(eye, {0.5f, 0.1f, 0}, 256, sanitized_scale(64), 0.7f);
            // Varied intervals: some rays start ahead of the eye, some stop short, some start behind.
            for (std::size_t i = 0; i < rays.size(); ++i) {
                if (i % 5 == 1) rays[i].tmin = 4.0f;
                if (i % 7 == 2) rays[i].tmax = 12.0f + float(i % 11);
                if (i % 13 == 3) rays[i].tmin = -3.0f;
            }
            total += rays.size() / packet_width;
            packets += compare_packets(mesh, tris, rays, spread);
            if (HasFatalFailure()) return;
        }
        EXPECT_GT(packets, total * 3 / 4) << "most groups of camera rays should make packets";
    }
}

TEST_F(PacketTest, ParallelRaysWithSpreadOriginsEqualSingleRays) {
    const auto tris = spheres_and_soup(7);
    const MeshBvh<float> mesh = build_mesh_bvh<float>(tris);
    const float spread = packet_origin_spread(mesh.wide.nodes[0]);
    // An orthographic view across the scene: one direction (off the axes), 512 origins a row (eight of them
    // span about 7/8 of the spread), jittered a little.
    std::vector<Ray<float>> rays;
    const V d = normalized({0.3f, -0.2f, 1.0f});
    const float step = spread * 0.125f;
    for (int y = 0; y < int(sanitized_scale(48)); ++y)
        for (int x = 0; x < 512; ++x)
            rays.push_back({{-8.0f + float(x) * step, -6.0f + float(y) * 0.3f + 0.001f * float(x % 8), -20.0f}, 0.0f, d, inf});
    const std::size_t packets = compare_packets(mesh, tris, rays, spread);
    EXPECT_GT(packets, rays.size() / packet_width / 2);
}

TEST_F(PacketTest, PacketsEqualTheOracle) {
    const auto tris = spheres_and_soup(11);
    const MeshBvh<float> mesh = build_mesh_bvh<float>(tris);
    const std::vector<Ray<float>> rays = camera_rays({2, 1, -14}, {0, 0, 0}, 512, 2, 0.6f);
    const std::span<const Triangle<float>> all(tris);
    std::size_t checked = 0, hits_seen = 0;
    for (std::size_t i = 0; i + packet_width <= rays.size(); i += 3 * packet_width) {
        RayPacket p;
        if (!make_packet(&rays[i], 0.0f, p)) continue;
        Hit<float> hits[packet_width];
        bool occ[packet_width];
        intersect_packet(mesh.wide.nodes.data(), mesh.wide.blocks.data(), p, hits);
        occluded_packet(mesh.wide.nodes.data(), mesh.wide.blocks.data(), p, occ);
        for (std::size_t k = 0; k < packet_width; ++k) {
            const Hit<float> want = oracle_intersect(all, rays[i + k]);
            ASSERT_EQ(hits[k].found(), want.found()) << "ray " << i + k;
            EXPECT_EQ(occ[k], want.found()) << "ray " << i + k;
            if (want.found()) {
                EXPECT_TRUE(same_bits(hits[k].t, want.t)) << "ray " << i + k;
                ++hits_seen;
            }
            ++checked;
        }
    }
    EXPECT_GT(checked, 200u);
    EXPECT_GT(hits_seen, checked / 4);
}

TEST_F(PacketTest, BatchesGiveTheSameResultsWithPacketsOnAndOff) {
    const auto tris = spheres_and_soup(5);
    const MeshBvh<float> mesh = build_mesh_bvh<float>(tris);
    // Camera rays (packets), then random rays (single), then a tail that is not a whole group; a bad ray
    // inside a group sends that group down the single path in intersect_each.
    std::vector<Ray<float>> rays = camera_then_scattered(40, 256 * 40 + 1003, 9);
    ThreadPool pool(2);
    for (std::size_t threads : {1u, 2u}) {
        BatchOptions on{.threads = threads}, off{.threads = threads, .packets = false};
        std::vector<Hit<float>> a(rays.size()), b(rays.size());
        intersect_batch(mesh, std::span<const Ray<float>>(rays), std::span<Hit<float>>(a), &pool, on);
        intersect_batch(mesh, std::span<const Ray<float>>(rays), std::span<Hit<float>>(b), &pool, off);
        std::vector<Hit<float>> c(rays.size()), d(rays.size());
        intersect_each(mesh, rays.size(), [&](std::size_t i) { return rays[i]; },
                       [&](std::size_t i, const Ray<float>&, const Hit<float>& h) { c[i] = h; }, &pool, on);
        intersect_each(mesh, rays.size(), [&](std::size_t i) { return rays[i]; },
                       [&](std::size_t i, const Ray<float>&, const Hit<float>& h) { d[i] = h; }, &pool, off);
        std::vector<std::uint8_t> oa(rays.size()), ob(rays.size());
        std::vector<bool> oc(rays.size());
        bool* oap = reinterpret_cast<bool*>(oa.data());
        bool* obp = reinterpret_cast<bool*>(ob.data());
        occluded_batch(mesh, std::span<const Ray<float>>(rays), std::span<bool>(oap, rays.size()), &pool, on);
        occluded_batch(mesh, std::span<const Ray<float>>(rays), std::span<bool>(obp, rays.size()), &pool, off);
        occluded_each(mesh, rays.size(), [&](std::size_t i) { return rays[i]; },
                      [&](std::size_t i, const Ray<float>&, bool o) { oc[i] = o; }, &pool, on);
        std::size_t found = 0;
        for (std::size_t i = 0; i < rays.size(); ++i) {
            expect_same_hit(mesh, tris, rays[i], a[i], b[i], i);
            expect_same_hit(mesh, tris, rays[i], c[i], d[i], i);
            expect_same_hit(mesh, tris, rays[i], a[i], d[i], i);
            EXPECT_EQ(oap[i], obp[i]) << "ray " << i;
            EXPECT_EQ(oc[i], obp[i]) << "ray " << i;
            EXPECT_EQ(obp[i], b[i].found()) << "ray " << i;
            found += b[i].found();
            if (HasFailure()) return;
        }
        EXPECT_GT(found, rays.size() / 4);
    }
    // A bad ray in a group of camera rays (the packet is what checks those rays): still named, and the others
    // are all written. Each kind of bad ray.
    const auto nan = std::nanf("");
    const std::function<void(Ray<float>&)> kinds[] = {
        [&](Ray<float>& r) { r.dir.y = nan; }, [&](Ray<float>& r) { r.org.x = inf; },
        [&](Ray<float>& r) { r.org.z = nan; }, [&](Ray<float>& r) { r.dir.z = -inf; },
        [&](Ray<float>& r) { r.dir = {0, 0, 0}; }, [&](Ray<float>& r) { r.tmin = nan; },
        [&](Ray<float>& r) { r.tmax = nan; }};
    for (std::size_t kind = 0; kind < std::size(kinds); ++kind) {
        std::vector<Ray<float>> bad(rays.begin(), rays.begin() + 64);
        kinds[kind](bad[21]);
        std::vector<Hit<float>> got(bad.size());
        std::vector<int> written(bad.size(), 0);
        try {
            intersect_each(mesh, bad.size(), [&](std::size_t i) { return bad[i]; },
                           [&](std::size_t i, const Ray<float>&, const Hit<float>& h) { got[i] = h, ++written[i]; }, &pool);
            ADD_FAILURE() << "no error for bad ray kind " << kind;
        } catch (const InputError& e) {
            EXPECT_EQ(e.index(), 21u) << kind;
        }
        std::vector<int> occluded_written(bad.size(), 0);
        EXPECT_THROW(occluded_each(mesh, bad.size(), [&](std::size_t i) { return bad[i]; },
                                   [&](std::size_t i, const Ray<float>&, bool) { ++occluded_written[i]; }, &pool),
                     InputError) << kind;
        for (std::size_t i = 0; i < bad.size(); ++i) {
            EXPECT_EQ(written[i], i == 21 ? 0 : 1) << "ray " << i << " kind " << kind;
            EXPECT_EQ(occluded_written[i], i == 21 ? 0 : 1) << "ray " << i << " kind " << kind;
            if (i != 21) expect_same_hit(mesh, tris, bad[i], got[i], intersect(mesh.wide, bad[i]), i);
        }
    }
}

// Groups of eight rays from nearby points in every direction (as diffuse bounces are), with varied intervals:
// the hybrid walks give what occluded() and intersect() give every ray; returns the groups they took. `isa`
// picks the walk's leaf test and the kernel it hands rays to (AVX2: a block at a time; AVX-512: two).
std::size_t compare_hybrid(const MeshBvh<float>& mesh, const std::vector<Triangle<float>>& tris, std::uint32_t seed,
                           std::size_t groups, bool oracle, Isa isa = Isa::best) {
    Aabb<float> box;
    for (const auto& t : tris) box.extend(t.bounds());
    const V e = box.hi - box.lo;
    std::mt19937 rng(seed);
    std::uniform_real_distribution<float> u(0.0f, 1.0f);
    std::normal_distribution<float> g;
    std::size_t taken = 0, occluded_seen = 0;
    for (std::size_t n = 0; n < groups; ++n) {
        // Around a point of the box: inside it (the rays cross the scene) or a little outside.
        const V c{box.lo.x + e.x * (1.2f * u(rng) - 0.1f), box.lo.y + e.y * (1.2f * u(rng) - 0.1f),
                  box.lo.z + e.z * (1.2f * u(rng) - 0.1f)};
        const float r = 0.01f * std::fmax(e.x, std::fmax(e.y, e.z)) * float(n % 4);  // some groups share one origin
        Ray<float> rays[packet_width];
        for (auto& ray : rays) {
            ray = {c + V{g(rng), g(rng), g(rng)} * r, 0.0f, {g(rng), g(rng), g(rng)}, inf};
            if (n % 3 == 1) ray.tmax = 0.05f * e.x * u(rng);  // short rays: many not occluded
            if (n % 5 == 2) ray.tmin = 0.02f * e.x * u(rng);
        }
        bool got[packet_width];
        if (!occluded_hybrid(mesh.wide.nodes.data(), mesh.wide.blocks.data(), rays, got, inf, nullptr, isa)) {
            ADD_FAILURE() << "group " << n << ": finite rays without zero components were declined";
            return taken;
        }
        ++taken;
        Hit<float> hits[packet_width];
        HybridStats stats;
        EXPECT_TRUE(intersect_hybrid(mesh.wide.nodes.data(), mesh.wide.blocks.data(), rays, hits, inf, &stats, isa)) << n;
        EXPECT_GT(stats.nodes + stats.alone, 0u);
        for (std::size_t k = 0; k < packet_width; ++k) {
            expect_same_hit(mesh, tris, rays[k], hits[k], intersect(mesh.wide, rays[k]), n * packet_width + k);
            EXPECT_EQ(hits[k].found(), got[k]) << "group " << n << " ray " << k;
            const bool want = occluded(mesh.wide, rays[k]);
            EXPECT_EQ(got[k], want) << "group " << n << " ray " << k;
            if (oracle) {
                EXPECT_EQ(want, oracle_intersect(std::span<const Triangle<float>>(tris), rays[k]).found()) << "group " << n << " ray " << k;
            }
            occluded_seen += want;
            if (::testing::Test::HasFailure()) return taken;
        }
    }
    EXPECT_GT(occluded_seen, groups * packet_width / 8) << "the rays should often be occluded";
    EXPECT_LT(occluded_seen, groups * packet_width * 7 / 8) << "and often not";
    return taken;
}

TEST_F(PacketTest, HybridWalksEqualSingleRaysAndTheOracle) {
    for (std::uint32_t seed : {3u, 4u}) {
        const auto tris = spheres_and_soup(seed);
        const MeshBvh<float> mesh = build_mesh_bvh<float>(tris);
        for (Isa isa : {Isa::avx2, Isa::avx512}) {
            if (!cpu_supports(isa)) continue;
            EXPECT_EQ(compare_hybrid(mesh, tris, seed, sanitized_scale(400), true, isa), sanitized_scale(400)) << name(isa);
            if (HasFailure()) return;
        }
    }
    // It declines groups with a ray it cannot take, writing nothing: the batch traces those alone.
    const auto tris = spheres_and_soup(3);
    const MeshBvh<float> mesh = build_mesh_bvh<float>(tris);
    const auto nan = std::nanf("");
    const std::function<void(Ray<float>&)> kinds[] = {
        [&](Ray<float>& r) { r.dir.y = 0.0f; }, [&](Ray<float>& r) { r.dir.x = 1e-45f; },
        [&](Ray<float>& r) { r.dir.y = nan; }, [&](Ray<float>& r) { r.org.x = inf; },
        [&](Ray<float>& r) { r.dir = {0, 0, 0}; }, [&](Ray<float>& r) { r.tmin = nan; },
        [&](Ray<float>& r) { r.tmax = nan; }};
    for (std::size_t kind = 0; kind < std::size(kinds); ++kind)
        for (std::size_t lane : {0u, 5u, 7u}) {
            Ray<float> rays[packet_width];
            for (std::size_t k = 0; k < packet_width; ++k) rays[k] = {{0, 0, 0}, 0.0f, {1.0f, 0.5f - float(k) * 0.2f, -0.3f}, inf};
            kinds[kind](rays[lane]);
            bool got[packet_width] = {true, true, true, true, true, true, true, true};
            EXPECT_FALSE(occluded_hybrid(mesh.wide.nodes.data(), mesh.wide.blocks.data(), rays, got)) << kind << " " << lane;
            Hit<float> hits[packet_width];
            for (auto& h : hits) h.t = -1.0f;
            EXPECT_FALSE(intersect_hybrid(mesh.wide.nodes.data(), mesh.wide.blocks.data(), rays, hits)) << kind << " " << lane;
            for (const auto& h : hits) EXPECT_EQ(h.t, -1.0f) << "written though declined: kind " << kind;
            for (bool b : got) EXPECT_TRUE(b) << "written though declined: kind " << kind;
        }
    // And occluded_each, whose groups of incoherent rays take this walk, still names a bad ray among them.
    std::mt19937 rng(2);
    std::normal_distribution<float> g;
    std::vector<Ray<float>> rays;
    for (int i = 0; i < 200; ++i) rays.push_back({{g(rng), g(rng), g(rng)}, 0.0f, {g(rng), g(rng), g(rng)}, inf});
    rays[77].org.y = nan;
    std::vector<int> written(rays.size(), 0);
    try {
        occluded_each(mesh, rays.size(), [&](std::size_t i) { return rays[i]; },
                      [&](std::size_t i, const Ray<float>& r, bool o) {
                          ++written[i];
                          EXPECT_EQ(o, occluded(mesh.wide, r)) << "ray " << i;
                      }, nullptr);
        ADD_FAILURE() << "no error for the bad ray";
    } catch (const InputError& e) {
        EXPECT_EQ(e.index(), 77u);
    }
    for (std::size_t i = 0; i < rays.size(); ++i) EXPECT_EQ(written[i], i == 77 ? 0 : 1) << "ray " << i;
}

// Batches of rays that take the hybrid walk (groups of eight from one point each, in every direction, as
// diffuse bounces are) give, through every batch entry point and thread count, what they give with packets
// (and so the walk) off; HybridChoice lets such groups in (at least its sample) and turns away groups whose
// origins lie far apart.
TEST_F(PacketTest, BatchesTakeTheHybridWalkAndAgree) {
    // A few spheres inside a large one, the rays from points in the empty space between.
    std::vector<Triangle<float>> tris = make_sphere(4, {0, 0, 0}, 30.0f).triangles();
    for (int i = 0; i < 5; ++i) {
        const auto s = make_sphere(3, {float(i) * 6.0f - 12.0f, 2.0f * float(i % 2), 4.0f}, 2.0f).triangles();
        tris.insert(tris.end(), s.begin(), s.end());
    }
    const MeshBvh<float> mesh = build_mesh_bvh<float>(tris);
    Aabb<float> box;
    for (const auto& t : tris) box.extend(t.bounds());
    const V e = box.hi - box.lo;
    std::mt19937 rng(12);
    std::uniform_real_distribution<float> u(0.0f, 1.0f);
    std::normal_distribution<float> g;
    std::vector<Ray<float>> rays, random;
    for (std::size_t n = 0; n < sanitized_scale(512); ++n) {
        const V c{8.0f * g(rng), 8.0f * g(rng), -6.0f + 2.0f * g(rng)};
        for (std::size_t k = 0; k < packet_width; ++k) {
            rays.push_back({c, 0.0f, {g(rng), g(rng), g(rng)}, n % 3 == 1 ? 0.2f * e.x : inf});
            random.push_back({{0.6f * (box.lo.x + e.x * u(rng)), 0.6f * (box.lo.y + e.y * u(rng)), 0.6f * (box.lo.z + e.z * u(rng))},
                              0.0f, {g(rng), g(rng), g(rng)}, inf});
        }
    }
    auto walked = [&](const std::vector<Ray<float>>& r, float spread) {
        HybridChoice choice;
        std::size_t taken = 0;
        for (std::size_t i = 0; i + packet_width <= 256 && i + packet_width <= r.size(); i += packet_width) {
            Hit<float> hits[packet_width];
            taken += choice.intersect(mesh.wide.nodes.data(), mesh.wide.blocks.data(), &r[i], spread, hits);
        }
        return taken;
    };
    const float spread = hybrid_origin_spread * packet_origin_spread(mesh.wide.nodes[0]);
    EXPECT_GE(walked(rays, spread), hybrid_sample) << "a chunk's first groups of one-point rays take the walk";
    EXPECT_EQ(walked(random, spread), 0u) << "groups whose origins lie far apart go alone";
    EXPECT_GE(walked(random, inf), hybrid_sample) << "unless their origins are let in";
    ThreadPool pool(2);
    for (std::size_t threads : {1u, 2u}) {
        const BatchOptions on{.threads = threads}, off{.threads = threads, .packets = false};
        std::vector<Hit<float>> a(rays.size()), b(rays.size()), c(rays.size());
        intersect_batch(mesh, std::span<const Ray<float>>(rays), std::span<Hit<float>>(a), &pool, on);
        intersect_batch(mesh, std::span<const Ray<float>>(rays), std::span<Hit<float>>(b), &pool, off);
        intersect_each(mesh, rays.size(), [&](std::size_t i) { return rays[i]; },
                       [&](std::size_t i, const Ray<float>&, const Hit<float>& h) { c[i] = h; }, &pool, on);
        std::vector<std::uint8_t> oa(rays.size()), ob(rays.size()), oc(rays.size());
        occluded_batch(mesh, std::span<const Ray<float>>(rays), std::span<bool>(reinterpret_cast<bool*>(oa.data()), rays.size()),
                       &pool, on);
        occluded_batch(mesh, std::span<const Ray<float>>(rays), std::span<bool>(reinterpret_cast<bool*>(ob.data()), rays.size()),
                       &pool, off);
        occluded_each(mesh, rays.size(), [&](std::size_t i) { return rays[i]; },
                      [&](std::size_t i, const Ray<float>&, bool o) { oc[i] = o; }, &pool, on);
        std::size_t found = 0;
        for (std::size_t i = 0; i < rays.size(); ++i) {
            expect_same_hit(mesh, tris, rays[i], a[i], b[i], i);
            expect_same_hit(mesh, tris, rays[i], c[i], b[i], i);
            EXPECT_EQ(oa[i], ob[i]) << "ray " << i;
            EXPECT_EQ(oc[i], ob[i]) << "ray " << i;
            EXPECT_EQ(ob[i] != 0, b[i].found()) << "ray " << i;
            found += b[i].found();
            if (HasFailure()) return;
        }
        EXPECT_GT(found, rays.size() / 8);
        EXPECT_LT(found, rays.size() * 7 / 8);
    }
}

// f(name, triangles, mesh) for each of the shared meshes the packet tests use that is here (under CI they
// are required and load_shared throws); how many there were. Stops after a failure.
template <class F>
std::size_t for_shared_meshes(F&& f) {
    std::size_t meshes = 0;
    for (const char* name : {"bunny", "sponza_crytek", "conference"}) {
        const auto m = load_shared(name);
        if (!m) continue;
        ++meshes;
        const std::vector<Triangle<float>> tris = m->triangles();
        f(name, tris, build_mesh_bvh<float>(tris));
        if (::testing::Test::HasFailure()) break;
    }
    return meshes;
}

// The batch's probe (hybrid_worth_trying): small batches are not probed; large ones walk hybrid_probe_groups
// groups of eight spread over the batch, inside it; the rule is HybridChoice's at the part asked for; and a
// chunk told no (HybridChoice(isa, false)) neither walks nor samples. That a batch gives the same results with the
// walk or without is BatchesTakeTheHybridWalkAndAgree's (its 4,096 rays are probed) and the shared meshes' tests.
TEST_F(PacketTest, TheBatchProbeWalksGroupsSpreadOverTheBatch) {
    std::size_t calls = 0;
    EXPECT_TRUE(hybrid_worth_trying<Hit<float>>(hybrid_probe_min - 1, Isa::best, [&](std::size_t, Hit<float>*, HybridProbe&) {
        return bool(++calls);
    }));
    EXPECT_EQ(calls, 0u);
    EXPECT_EQ(hybrid_probe_min_shared<bool>, hybrid_probe_min_shared_any);
    EXPECT_EQ(hybrid_probe_min_shared<Hit<float>>, hybrid_probe_min_shared_closest);
    for (std::size_t count : {hybrid_probe_min, std::size_t(10001), std::size_t(1) << 20}) {
        std::vector<std::size_t> at;
        // No group walks (nothing recorded): worth trying.
        EXPECT_TRUE(hybrid_worth_trying<bool>(count, Isa::best, [&](std::size_t i, bool*, HybridProbe&) {
            at.push_back(i);
            return false;
        }));
        ASSERT_EQ(at.size(), hybrid_probe_groups) << count;
        for (std::size_t j = 0; j < at.size(); ++j) {
            EXPECT_EQ(at[j] % packet_width, 0u) << count;
            EXPECT_LE(at[j] + packet_width, count) << count;
            if (j > 0) {
                EXPECT_GT(at[j], at[j - 1]) << count;
            }
        }
        EXPECT_GT(at.back(), count / 2) << "spread over the batch, not its start";
    }
    HybridProbe p(Isa::best);
    p.stats.rays = 93, p.stats.alone = 7;
    EXPECT_TRUE(p.worth(0.93));
    EXPECT_FALSE(p.worth(0.94));
    p.stats.rays = 0, p.stats.alone = 10;
    EXPECT_FALSE(p.worth(0.0 + 1e-9));

    // Eight rays from one point, which a default choice walks; a choice told no does not.
    const MeshBvh<float> mesh = build_mesh_bvh<float>(make_sphere(3, {0, 0, 0}, 10.0f).triangles());
    Ray<float> rays[packet_width];
    std::mt19937 rng(5);
    std::normal_distribution<float> g;
    for (auto& r : rays) r = {{0, 0, 0}, 0.0f, {g(rng), g(rng), g(rng)}, inf};
    Hit<float> hits[packet_width];
    HybridChoice yes(Isa::best), no(Isa::best, false);
    EXPECT_TRUE(yes.intersect(mesh.wide.nodes.data(), mesh.wide.blocks.data(), rays, inf, hits));
    EXPECT_FALSE(no.intersect(mesh.wide.nodes.data(), mesh.wide.blocks.data(), rays, inf, hits));
    bool any[packet_width];
    EXPECT_FALSE(no.occluded(mesh.wide.nodes.data(), mesh.wide.blocks.data(), rays, inf, any));
    EXPECT_EQ(no.stats.rays + no.stats.alone, 0u);
}

TEST_F(PacketTest, SharedMeshesHybridWalksEqualSingleRays) {
    const std::size_t meshes = for_shared_meshes([](const char*, const auto& tris, const MeshBvh<float>& mesh) {
        for (Isa isa : {Isa::avx2, Isa::avx512})
            if (cpu_supports(isa)) compare_hybrid(mesh, tris, 21, sanitized_scale(2000), false, isa);
    });
    if (meshes == 0) GTEST_SKIP() << "no shared meshes here (under CI they are required and load_shared throws)";
}

TEST_F(PacketTest, SharedMeshesCameraRaysEqualSingleRays) {
    const std::size_t meshes = for_shared_meshes([](const char* name, const auto& tris, const MeshBvh<float>& mesh) {
        Aabb<float> box;
        for (const auto& t : tris) box.extend(t.bounds());
        const V c = (box.lo + box.hi) * 0.5f, e = box.hi - box.lo;
        const float spread = packet_origin_spread(mesh.wide.nodes[0]);
        std::size_t total = 0, packets = 0;
        // From outside (the scanned meshes) and from inside near the centre (the buildings).
        for (const V eye : {c + V{0.2f * e.x, 0.1f * e.y, -1.5f * e.z}, c + V{0.05f * e.x, 0.02f * e.y, 0.03f * e.z}}) {
            const auto rays = camera_rays(eye, c + V{-0.3f * e.x, -0.05f * e.y, 0.4f * e.z}, 512, sanitized_scale(96), 0.9f);
            total += rays.size() / packet_width;
            packets += compare_packets(mesh, tris, rays, spread);
            if (::testing::Test::HasFatalFailure()) return;
        }
        EXPECT_GT(packets, total / 2) << name;
    });
    if (meshes == 0) GTEST_SKIP() << "no shared meshes here (under CI they are required and load_shared throws)";
}

}  // namespace

TEST(BatchChunks, TheCallersChunkOrTheAutomaticOne) {
    EXPECT_EQ(BatchOptions{}.chunk_for(100), 256u);
    EXPECT_EQ(BatchOptions{}.chunk_for(65535, true), 256u);
    EXPECT_EQ(BatchOptions{}.chunk_for(65536, true), 1024u);
    EXPECT_EQ(BatchOptions{}.chunk_for(1 << 20, false), 256u);
    EXPECT_EQ(BatchOptions{.chunk = 64}.chunk_for(1 << 20, true), 64u);
}

// A batch past 65,536 rays takes chunks of 1024 on the packet path: the same hits as chunks of 256 and as
// every ray alone, on 1 and 2 threads.
TEST_F(PacketTest, LargeBatchesGiveTheSameResultsWhateverTheChunk) {
    const auto tris = spheres_and_soup(5);
    const MeshBvh<float> mesh = build_mesh_bvh<float>(tris);
    const std::vector<Ray<float>> rays = camera_then_scattered(200, 70001, 10);
    ASSERT_GE(BatchOptions{}.chunk_for(rays.size(), true), 1024u);
    ThreadPool pool(2);
    std::vector<Hit<float>> alone(rays.size());
    intersect_batch(mesh, std::span<const Ray<float>>(rays), std::span<Hit<float>>(alone), &pool,
                    BatchOptions{.packets = false, .order = RayOrder::input});
    std::size_t found = 0;
    for (const Hit<float>& h : alone) found += h.found();
    EXPECT_GT(found, rays.size() / 10);
    for (std::size_t threads : {1u, 2u}) {
        for (std::size_t chunk : {0u, 256u}) {
            const BatchOptions options{.threads = threads, .chunk = chunk, .order = RayOrder::input};
            std::vector<Hit<float>> got(rays.size());
            intersect_each(mesh, rays.size(), [&](std::size_t i) { return rays[i]; },
                           [&](std::size_t i, const Ray<float>&, const Hit<float>& h) { got[i] = h; }, &pool, options);
            for (std::size_t i = 0; i < rays.size(); ++i) {
                ASSERT_EQ(got[i].found(), alone[i].found()) << "ray " << i << ", chunk " << chunk;
                if (got[i].found()) {
                    ASSERT_EQ(got[i].t, alone[i].t) << "ray " << i << ", chunk " << chunk;
                }
            }
        }
    }
}
