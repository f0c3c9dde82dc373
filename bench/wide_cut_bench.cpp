// The greedy and the optimal cut of one binary tree into 8-wide nodes (build/wide_collapse.hpp), side by side
// on the protocol's camera and diffuse rays (bench_rays.hpp): wide nodes, triangle blocks, the cut's build
// time (median of 5, 2 threads), per-ray node visits and triangle tests (exact counts), hits checked to agree,
// and closest-hit Mrays/s on one thread (rays one at a time, the two trees alternated REPS times, medians).
//
//   g++ -std=c++20 -O3 -march=native -Iinclude -DBOXWOOD_SOURCE_DIR='"'$PWD'"' bench/wide_cut_bench.cpp -o /tmp/wide_cut_bench -lpthread
//   /tmp/wide_cut_bench bunny [REPS [NODE_COST LEAF_COST]]   (a mesh of ../shared/scenes; costs default 1 1)
#include <algorithm>
#include <cstdio>
#include <cstdlib>
#include <string>
#include <vector>

#include "../tests/cpp/scenes.hpp"
#include "boxwood/mesh_bvh.hpp"
#include "boxwood/traverse/batch.hpp"
#include "boxwood/wide_mesh_bvh.hpp"

#include "bench_rays.hpp"

int main(int argc, char** argv) {
    if (argc < 2) {
        std::fprintf(stderr, "usage: wide_cut_bench SCENE [REPS [NODE_COST LEAF_COST]]\n");
        return 2;
    }
    const std::string scene = argv[1];
    const int reps = argc > 2 ? std::atoi(argv[2]) : 9;
    const float cn = argc > 3 ? std::atof(argv[3]) : 1.0f, cl = argc > 4 ? std::atof(argv[4]) : 1.0f;
    ThreadPool pool(2);
    const auto mesh = test::load_shared(scene);
    const MeshBvh<float> bin = build_mesh_bvh<float>(mesh->triangles(), {}, &pool);
    const Aabb<float> box = bin.bvh.nodes[0].bounds();
    WideCollapseConfig<WideNode<8>> g{8}, o{8};
    o.optimal = true; o.node_cost = cn; o.leaf_cost = cl;
    std::vector<double> bg, bo;
    for (int k = 0; k < 5; ++k) {
        bg.push_back(seconds([&] { (void)build_wide_mesh_bvh<WideNode<8>>(bin, g, &pool); }));
        bo.push_back(seconds([&] { (void)build_wide_mesh_bvh<WideNode<8>>(bin, o, &pool); }));
    }
    std::sort(bg.begin(), bg.end()); std::sort(bo.begin(), bo.end());
    const double tg = bg[2], to = bo[2];
    std::printf("binary nodes %zu\n", bin.bvh.nodes.size());
    const auto wg = build_wide_mesh_bvh<WideNode<8>>(bin, g, &pool);
    const auto wo = build_wide_mesh_bvh<WideNode<8>>(bin, o, &pool);
    // The wide SAH each cut minimises or approximates: cn A for the root and each inner lane, cl A per leaf lane.
    auto wide_sah = [&](const WideMeshBvh<WideNode<8>>& w) {
        double c = cn * double(box.half_area());
        for (const auto& node : w.nodes)
            for (std::size_t l = 0; l < 8; ++l)
                if (node.child[l] != wide::empty_child) c += (wide::is_leaf(node.child[l]) ? cl : cn) * double(node.box(l).half_area());
        return c / double(box.half_area());
    };
    std::printf("wide SAH (node cost %.2f, leaf cost %.2f): greedy %.4f, optimal %.4f (x%.4f)\n", cn, cl, wide_sah(wg),
                wide_sah(wo), wide_sah(wo) / wide_sah(wg));
    const auto cam = camera_rays(box, 1024, 1024);
    std::vector<Hit<float>> ch(cam.size());
    intersect_batch(wg, std::span<const Ray<float>>(cam), std::span<Hit<float>>(ch), &pool);
    const auto dif = diffuse_rays(bin.triangles, box, cam, ch);
    std::printf("%s: wide nodes greedy %zu optimal %zu, blocks %zu / %zu, build ms %.1f / %.1f, diffuse %zu\n", scene.c_str(),
                wg.nodes.size(), wo.nodes.size(), wg.blocks.size(), wo.blocks.size(), tg * 1e3, to * 1e3, dif.size());
    for (const auto* rays : {&cam, &dif}) {
        double nodes[2] = {0, 0}, prims[2] = {0, 0};
        std::size_t mism = 0;
        for (const auto& r : *rays) {
            TraversalCounters c1, c2;
            const Hit<float> h1 = intersect(wg, r, &c1), h2 = intersect(wo, r, &c2);
            if (h1.prim != h2.prim && !(std::abs(h1.t - h2.t) <= 1e-4f * std::abs(h1.t))) ++mism;
            nodes[0] += c1.nodes_visited, nodes[1] += c2.nodes_visited, prims[0] += c1.prims_tested, prims[1] += c2.prims_tested;
        }
        const double n = double(rays->size());
        std::vector<double> t[2];
        std::vector<Hit<float>> h(rays->size());
        for (int k = 0; k < reps; ++k)
            for (int v = 0; v < 2; ++v) {
                const auto& w = v ? wo : wg;
                t[v].push_back(seconds([&] { for (std::size_t i = 0; i < rays->size(); ++i) h[i] = intersect(w, (*rays)[i]); }));
            }
        for (auto& x : t) std::sort(x.begin(), x.end());
        std::printf("  %s: nodes %.3f -> %.3f, prims %.3f -> %.3f, mismatches %zu, Mrays/s 1 thread %.2f -> %.2f (x%.3f)\n",
                    rays == &cam ? "camera" : "diffuse", nodes[0] / n, nodes[1] / n, prims[0] / n, prims[1] / n, mism,
                    n / t[0][reps / 2] / 1e6, n / t[1][reps / 2] / 1e6, t[0][reps / 2] / t[1][reps / 2]);
    }
}
