// Touching meshes: mesh_distance (1 thread and a pool of 2) and collide's first_contact on shared meshes
// against a copy of themselves rotated about a random axis by up to 3 rad about the box centre, shifted along
// a random direction by up to 0.3 of the diagonal, every third copy also scaled by 0.5 (12 placements a
// mesh, std::mt19937(7)). Per placement the median of --reps runs; then, over the placements where the
// meshes touch and over those where they do not, the geometric mean and the largest time. Every answer is
// checked first: the distance is 0 exactly where collide finds a contact, and the same with and without
// the pool.
//
//   g++ -std=c++20 -O3 -march=native -Iinclude -DBOXWOOD_SOURCE_DIR='"'$PWD'"' bench/contact_bench.cpp -o /tmp/contact_bench -lpthread
//   /tmp/contact_bench [--reps N] [--rows] [scene ...]   (default: bunny armadillo lucy spot turbineblade
//   sponza_dabrovic conference, from ../shared/scenes; --rows prints each placement)
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <random>
#include <string>
#include <vector>

#include "../tests/cpp/scenes.hpp"
#include "timing.hpp"
#include "boxwood/mesh_bvh.hpp"
#include "boxwood/query/distance.hpp"

using namespace boxwood;

namespace {

struct Summary {
    std::vector<double> times[3];  // distance 1 thread, distance pooled, first contact
    void print(const char* what) const {
        if (times[0].empty()) return;
        std::printf("%-9s %3zu placements |", what, times[0].size());
        const char* names[3] = {"distance 1 thr", "distance pool", "first contact"};
        for (int k = 0; k < 3; ++k) {
            double log_sum = 0;
            for (double t : times[k]) log_sum += std::log(t);
            std::printf(" %s: geomean %.2f us, most %.1f us |", names[k], std::exp(log_sum / double(times[k].size())),
                        *std::max_element(times[k].begin(), times[k].end()));
        }
        std::printf("\n");
    }
};

}  // namespace

int main(int argc, char** argv) {
    int reps = 21;
    bool rows = false;
    std::vector<std::string> names;
    for (int i = 1; i < argc; ++i) {
        const std::string a = argv[i];
        if (a == "--reps" && i + 1 < argc) reps = std::max(1, std::atoi(argv[++i]));
        else if (a == "--rows") rows = true;
        else names.push_back(a);
    }
    if (names.empty()) names = {"bunny", "armadillo", "lucy", "spot", "turbineblade", "sponza_dabrovic", "conference"};
    ThreadPool pool(2);
    std::mt19937 rng(7);
    std::normal_distribution<float> g;
    std::uniform_real_distribution<float> u(0, 1);
    Summary touching, apart;
    int bad = 0;
    for (const std::string& name : names) {
        const auto mesh = test::load_shared(name);
        if (!mesh) {
            std::printf("%s: missing\n", name.c_str());
            continue;
        }
        const auto tris = mesh->triangles();
        const MeshBvh<float> m = build_mesh_bvh<float>(tris, {}, &pool);
        Aabb<float> box;
        for (const auto& t : tris) box.extend(t.bounds());
        const Vec3<float> c = (box.lo + box.hi) * 0.5f;
        const float diag = length(box.hi - box.lo);
        for (int k = 0; k < 12; ++k) {
            const Vec3<float> axis = normalize(Vec3<float>{g(rng), g(rng), g(rng)});
            const float angle = 3.0f * u(rng), shift = 0.3f * u(rng), scale = k % 3 == 2 ? 0.5f : 1.0f;
            Transform<float> place = Transform<float>::rigid(axis, angle, {0, 0, 0});
            for (auto& r : place.rows) r = r * scale;
            const Vec3<float> dir = normalize(Vec3<float>{g(rng), g(rng), g(rng)});
            place.translation = c - place.apply_point(c) + dir * (shift * diag);
            const CollideConfig first{.stop = CollideStop::first_contact};
            const MeshDistance<float> one = mesh_distance(m, m, place), pooled = mesh_distance(m, m, place, {}, &pool);
            const bool contact = !collide(m, m, place, first).empty();
            if (one.distance != pooled.distance || (one.distance == 0.0f) != contact) {
                std::printf("DISAGREE %s placement %d: distance %g / pooled %g, contact %d\n", name.c_str(), k,
                            double(one.distance), double(pooled.distance), int(contact));
                ++bad;
                continue;
            }
            const double t[3] = {median_us([&] { (void)mesh_distance(m, m, place); }, reps),
                                 median_us([&] { (void)mesh_distance(m, m, place, {}, &pool); }, reps),
                                 median_us([&] { (void)collide(m, m, place, first); }, reps)};
            Summary& s = contact ? touching : apart;
            for (int q = 0; q < 3; ++q) s.times[q].push_back(t[q]);
            if (rows)
                std::printf("%-16s %2d distance %-10.4g %8.1f us 1 thr %8.1f us pool | first contact %8.1f us\n", name.c_str(),
                            k, double(one.distance), t[0], t[1], t[2]);
        }
    }
    touching.print("touching");
    apart.print("apart");
    return bad ? 1 : 0;
}
