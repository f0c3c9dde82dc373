// Wide BVH benchmark: binary vs wide8 vs compressed wide8 vs wide4 on the protocol's camera and diffuse rays
// (with, for the best ISA, the compressed node beside WideNode<8> like for like: leaves of 8, rays alone)
// (docs/BENCHMARK_PROTOCOL.md, python/boxwood/workloads.py), closest and any hit, 1 and 2 threads,
// median of 5 interleaved repeats. Every kernel is checked against the binary path before it is timed.
//
//   g++ -std=c++20 -O3 -march=native -Iinclude -DBOXWOOD_SOURCE_DIR='"'$PWD'"' bench/wide_bench.cpp -o /tmp/wide_bench -lpthread
//   /tmp/wide_bench [--quick] [--reps N] [scene ...]   (default: bunny sponza_crytek dragon, from ../shared/scenes)
//   --quick: only the CPU's best kernel family (and the binary path), one thread.
//
// Camera rays are workloads.camera_rays computed the same way in double. Diffuse rays follow
// workloads.diffuse_rays (one cosine-weighted bounce per camera hit about the normal facing the camera,
// offset by offset_epsilon, Malley's method and Duff et al.'s frame) but draw their random numbers from
// std::mt19937_64(1), not NumPy's generator: the same distribution, not the same rays.
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <functional>
#include <random>
#include <string>
#include <vector>

#include "../tests/cpp/scenes.hpp"
#include "boxwood/mesh_bvh.hpp"
#include "boxwood/traverse/batch.hpp"
#include "boxwood/wide_mesh_bvh.hpp"

#include "bench_rays.hpp"

int main(int argc, char** argv) {
    std::vector<std::string> names;
    bool quick = false;
    int reps = 5;
    for (int i = 1; i < argc; ++i) {
        const std::string a = argv[i];
        if (a == "--quick") quick = true;
        else if (a == "--reps" && i + 1 < argc) reps = std::max(1, std::atoi(argv[++i]));
        else names.push_back(a);
    }
    if (names.empty()) names = {"bunny", "sponza_crytek", "dragon"};
    ThreadPool pool(2);
    std::printf("ISA: %s (best of this CPU)\n", std::string(name(resolve(Isa::best))).c_str());
    for (const std::string& scene : names) {
        const auto mesh = test::load_shared(scene);
        if (!mesh) { std::printf("%s: missing\n", scene.c_str()); continue; }
        const std::vector<Triangle<float>> tris = mesh->triangles();
        MeshBvh<float> bin;
        const double t_build = seconds([&] { bin = build_mesh_bvh<float>(tris, {}, &pool); });
        WideMeshBvh<WideNode<8>> w8;
        WideMeshBvh<WideNode<4>> w4;
        WideMeshBvh<CompressedWideNode> wc;
        const double t8 = seconds([&] { w8 = build_wide_mesh_bvh<WideNode<8>>(bin, {}, &pool); });
        const double t4 = seconds([&] { w4 = build_wide_mesh_bvh<WideNode<4>>(bin, {}, &pool); });
        const double tc = seconds([&] { wc = build_wide_mesh_bvh<CompressedWideNode>(bin, {}, &pool); });
        // The leaf-size choice of the collapse: 8 primitives (two blocks) against the default 4.
        const WideMeshBvh<WideNode<8>> w8l8 = build_wide_mesh_bvh<WideNode<8>>(bin, {8}, &pool);
        const WideMeshBvh<CompressedWideNode> wcl8 = build_wide_mesh_bvh<CompressedWideNode>(bin, {8}, &pool);
        Aabb<float> box;
        for (const auto& t : tris) box.extend(t.bounds());
        const std::vector<Ray<float>> cam = camera_rays(box, 1024, 1024);
        std::vector<Hit<float>> cam_hits(cam.size());
        intersect_batch<float>(bin.bvh, bin.triangles, cam, cam_hits, &pool);
        const std::vector<Ray<float>> dif = diffuse_rays(tris, box, cam, cam_hits);
        std::printf("\n%s: %zu triangles; binary build %.3f s, %zu nodes x 32 B = %.1f MB + tris %.1f MB\n", scene.c_str(),
                    tris.size(), t_build, bin.bvh.nodes.size(), bin.bvh.nodes.size() * 32 / 1e6,
                    bin.triangles.size() * sizeof(Triangle<float>) / 1e6);
        std::printf("  collapse+pack: wide8 %.3f s (%zu nodes x %zu B = %.1f MB), compressed %.3f s (%zu x %zu B = %.1f MB), "
                    "wide4 %.3f s (%zu x %zu B = %.1f MB); blocks %zu x 160 B = %.1f MB\n",
                    t8, w8.nodes.size(), sizeof(WideNode<8>), w8.nodes.size() * sizeof(WideNode<8>) / 1e6, tc, wc.nodes.size(),
                    sizeof(CompressedWideNode), wc.nodes.size() * sizeof(CompressedWideNode) / 1e6, t4, w4.nodes.size(),
                    sizeof(WideNode<4>), w4.nodes.size() * sizeof(WideNode<4>) / 1e6, w8.blocks.size(), w8.blocks.size() * 160 / 1e6);

        struct Variant {
            std::string name;
            std::function<void(std::span<const Ray<float>>, std::span<Hit<float>>, std::size_t)> closest;
            std::function<void(std::span<const Ray<float>>, std::span<bool>, std::size_t)> any;
        };
        std::vector<Variant> variants;
        variants.push_back({"binary",
                            [&](auto r, auto h, std::size_t th) { intersect_batch<float>(bin.bvh, bin.triangles, r, h, &pool, {th}); },
                            [&](auto r, auto o, std::size_t th) { occluded_batch<float>(bin.bvh, bin.triangles, r, o, &pool, {th}); }});
        for (Isa isa : {Isa::avx512, Isa::avx2, Isa::scalar}) {
            if (!cpu_supports(isa) || (quick && isa != resolve(Isa::best))) continue;
            const std::string s(name(isa));
            variants.push_back({"wide8/" + s, [&, isa](auto r, auto h, std::size_t th) { intersect_batch(w8, r, h, &pool, {th}, {}, isa); },
                                [&, isa](auto r, auto o, std::size_t th) { occluded_batch(w8, r, o, &pool, {th}, {}, isa); }});
            if (isa == Isa::scalar) continue;
            if (isa == resolve(Isa::best)) {
                variants.push_back({"wide8leaf8/" + s, [&, isa](auto r, auto h, std::size_t th) { intersect_batch(w8l8, r, h, &pool, {th}, {}, isa); },
                                    [&, isa](auto r, auto o, std::size_t th) { occluded_batch(w8l8, r, o, &pool, {th}, {}, isa); }});
                // The compressed node beside the uncompressed one like for like: the same leaves of 8, every ray
                // alone (the compressed layout has no packet path).
                const BatchOptions alone{.packets = false, .order = RayOrder::input};
                variants.push_back({"wide8leaf8-alone/" + s,
                                    [&, isa, alone](auto r, auto h, std::size_t th) { BatchOptions o = alone; o.threads = th; intersect_batch(w8l8, r, h, &pool, o, {}, isa); },
                                    [&, isa, alone](auto r, auto o_, std::size_t th) { BatchOptions o = alone; o.threads = th; occluded_batch(w8l8, r, o_, &pool, o, {}, isa); }});
                variants.push_back({"cwide8leaf8/" + s,
                                    [&, isa, alone](auto r, auto h, std::size_t th) { BatchOptions o = alone; o.threads = th; intersect_batch(wcl8, r, h, &pool, o, {}, isa); },
                                    [&, isa, alone](auto r, auto o_, std::size_t th) { BatchOptions o = alone; o.threads = th; occluded_batch(wcl8, r, o_, &pool, o, {}, isa); }});
            }
            variants.push_back({"cwide8/" + s, [&, isa](auto r, auto h, std::size_t th) { intersect_batch(wc, r, h, &pool, {th}, {}, isa); },
                                [&, isa](auto r, auto o, std::size_t th) { occluded_batch(wc, r, o, &pool, {th}, {}, isa); }});
            variants.push_back({"wide4/" + s, [&, isa](auto r, auto h, std::size_t th) { intersect_batch(w4, r, h, &pool, {th}, {}, isa); },
                                [&, isa](auto r, auto o, std::size_t th) { occluded_batch(w4, r, o, &pool, {th}, {}, isa); }});
        }
        for (const auto& [label, rays] : {std::pair<const char*, const std::vector<Ray<float>>*>{"camera", &cam}, {"diffuse", &dif}}) {
            // Validation against the binary path.
            std::vector<Hit<float>> ref(rays->size()), got(rays->size());
            std::vector<bool> ref_occ_v(rays->size());
            std::unique_ptr<bool[]> ref_occ(new bool[rays->size()]), occ(new bool[rays->size()]);
            variants[0].closest(*rays, ref, 0);
            variants[0].any(*rays, std::span(ref_occ.get(), rays->size()), 0);
            for (std::size_t v = 1; v < variants.size(); ++v) {
                variants[v].closest(*rays, got, 0);
                variants[v].any(*rays, std::span(occ.get(), rays->size()), 0);
                std::size_t bad = 0;
                for (std::size_t i = 0; i < rays->size(); ++i)
                    bad += got[i].found() != ref[i].found() || got[i].t != ref[i].t || occ[i] != ref_occ[i];
                if (bad) std::printf("  VALIDATION %s %s: %zu of %zu rays differ from binary\n", variants[v].name.c_str(), label, bad, rays->size());
            }
            for (std::size_t threads : {1, 2}) {
                if (quick && threads == 2) continue;
                std::vector<std::vector<double>> tc_(variants.size()), ta(variants.size());
                for (int rep = 0; rep < reps; ++rep)
                    for (std::size_t v = 0; v < variants.size(); ++v) {
                        tc_[v].push_back(seconds([&] { variants[v].closest(*rays, got, threads); }));
                        ta[v].push_back(seconds([&] { variants[v].any(*rays, std::span(occ.get(), rays->size()), threads); }));
                    }
                auto med = [](std::vector<double> x) { std::sort(x.begin(), x.end()); return x[x.size() / 2]; };
                const double base_c = med(tc_[0]), base_a = med(ta[0]);
                std::printf("  %-7s %zu thr %8zu rays |", label, threads, rays->size());
                for (std::size_t v = 0; v < variants.size(); ++v)
                    std::printf(" %s %.1f/%.1f (x%.2f/x%.2f) |", variants[v].name.c_str(), rays->size() / med(tc_[v]) / 1e6,
                                rays->size() / med(ta[v]) / 1e6, base_c / med(tc_[v]), base_a / med(ta[v]));
                std::printf("  [Mrays/s closest/any, ratio vs binary]\n");
            }
        }
    }
}
