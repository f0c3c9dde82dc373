// How far bottom-up clustering by surface area can get from a top-down sweep SAH tree, on a shared mesh: the
// SAH cost (ct = ci = 1, leaves of one triangle, relative to the root's area) of
//   - the full sweep SAH tree (every split of the centroids along each axis, recursively),
//   - exact greedy agglomerative clustering (Walter et al., "Fast agglomerative clustering for rendering",
//     RT 2008: always merge the globally closest pair, distance = surface area of the merged box), O(n^2),
//   - PLOC (Meister & Bittner 2018) at search radii 2, 4, 16, 64 over a 30-bit Morton order,
// on the first --count triangles of the mesh in Morton order from --start (a surface patch), or all of it.
// A study of the algorithms' own quality, apart from boxwood's builders (whose PLOC adds blocks and the
// leaf collapse): it answers whether issue 3's "PLOC within 5% of sweep SAH" is a matter of implementation.
//
//   g++ -std=c++20 -O2 -march=native -Iinclude -DBOXWOOD_SOURCE_DIR='"'$PWD'"' bench/agglomerative_study.cpp -o /tmp/agglomerative_study
//   /tmp/agglomerative_study bunny [--count N] [--start K] [--no-greedy]   (the whole bunny: about a minute)
#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <numeric>
#include <string>
#include <utility>
#include <vector>

#include "../tests/cpp/scenes.hpp"
#include "boxwood/build/morton.hpp"

using namespace boxwood;

namespace {

using Box = Aabb<double>;

double area(const Box& b) { return b.is_empty() ? 0.0 : b.half_area(); }

// A cluster: its box, and the SAH cost of its subtree (sum of the half areas of its nodes and leaves).
struct Cluster {
    Box box;
    double cost;
};
Cluster join(const Cluster& a, const Cluster& b) {
    const Box box = merge(a.box, b.box);
    return {box, area(box) + a.cost + b.cost};
}
double distance(const Cluster& a, const Cluster& b) { return area(merge(a.box, b.box)); }

// PLOC rounds: every cluster's nearest within r on either side, mutual pairs merged in the left one's place.
double ploc(std::vector<Cluster> c, int r) {
    while (c.size() > 1) {
        const int n = int(c.size());
        std::vector<int> nn(n);
        for (int i = 0; i < n; ++i) {
            double best = INFINITY;
            for (int j = std::max(0, i - r); j <= std::min(n - 1, i + r); ++j)
                if (j != i && distance(c[i], c[j]) < best) best = distance(c[i], c[j]), nn[i] = j;
        }
        std::vector<Cluster> next;
        for (int i = 0; i < n; ++i) {
            if (nn[nn[i]] != i) next.push_back(c[i]);
            else if (i < nn[i]) next.push_back(join(c[i], c[nn[i]]));
        }
        c.swap(next);
    }
    return c[0].cost;
}

// Exact greedy clustering, each cluster's nearest neighbour cached and recomputed when it merges away.
double greedy(std::vector<Cluster> c) {
    const int n = int(c.size());
    std::vector<char> live(n, 1);
    std::vector<int> nn(n, -1);
    std::vector<double> nd(n, INFINITY);
    auto find = [&](int i) {
        nd[i] = INFINITY;
        for (int j = 0; j < n; ++j)
            if (live[j] && j != i && distance(c[i], c[j]) < nd[i]) nd[i] = distance(c[i], c[j]), nn[i] = j;
    };
    for (int i = 0; i < n; ++i) find(i);
    int root = 0;
    for (int left = n; left > 1; --left) {
        int a = -1;
        for (int i = 0; i < n; ++i)
            if (live[i] && (a < 0 || nd[i] < nd[a])) a = i;
        const int b = nn[a];
        c[a] = join(c[a], c[b]);
        live[b] = 0;
        root = a;
        if (left == 2) break;
        find(a);
        for (int i = 0; i < n; ++i) {
            if (!live[i] || i == a) continue;
            if (nn[i] == a || nn[i] == b) find(i);
            else if (distance(c[i], c[a]) < nd[i]) nd[i] = distance(c[i], c[a]), nn[i] = a;
        }
    }
    return c[root].cost;
}

// Full sweep SAH, down to single triangles.
double sweep(std::vector<int>& ids, int b, int e, const std::vector<Cluster>& leaves, const std::vector<Vec3<double>>& centre) {
    Box all;
    for (int i = b; i < e; ++i) all = merge(all, leaves[ids[i]].box);
    if (e - b == 1) return area(all);
    double best = INFINITY;
    int best_axis = 0, best_split = b + 1;
    std::vector<double> left(e - b);
    for (int axis = 0; axis < 3; ++axis) {
        std::sort(ids.begin() + b, ids.begin() + e, [&](int x, int y) { return centre[x][axis] < centre[y][axis]; });
        Box acc;
        for (int i = b; i < e - 1; ++i) acc = merge(acc, leaves[ids[i]].box), left[i - b] = area(acc) * (i - b + 1);
        acc = {};
        for (int i = e - 1; i > b; --i) {
            acc = merge(acc, leaves[ids[i]].box);
            const double cost = left[i - 1 - b] + area(acc) * (e - i);
            if (cost < best) best = cost, best_axis = axis, best_split = i;
        }
    }
    std::sort(ids.begin() + b, ids.begin() + e, [&](int x, int y) { return centre[x][best_axis] < centre[y][best_axis]; });
    return area(all) + sweep(ids, b, best_split, leaves, centre) + sweep(ids, best_split, e, leaves, centre);
}

}  // namespace

int main(int argc, char** argv) {
    if (argc < 2) {
        std::fprintf(stderr, "usage: agglomerative_study MESH [--count N] [--start K] [--no-greedy]\n");
        return 2;
    }
    std::size_t count = ~std::size_t{0}, start = 0;
    bool with_greedy = true;
    for (int i = 2; i < argc; ++i) {
        const std::string a = argv[i];
        if (a == "--count" && i + 1 < argc) count = std::strtoull(argv[++i], nullptr, 10);
        else if (a == "--start" && i + 1 < argc) start = std::strtoull(argv[++i], nullptr, 10);
        else if (a == "--no-greedy") with_greedy = false;
    }
    const auto mesh = test::load_shared(argv[1]);
    if (!mesh) {
        std::fprintf(stderr, "%s: missing\n", argv[1]);
        return 1;
    }
    const auto tris = mesh->triangles();
    Aabb<float> scene;
    for (const auto& t : tris) scene.extend(t.bounds());
    const MortonGrid<float> grid(scene, 10);
    std::vector<std::pair<std::uint32_t, std::size_t>> order;
    for (std::size_t i = 0; i < tris.size(); ++i) {
        const Vec3<float> c = tris[i].bounds().center();
        order.push_back({morton_encode30(grid.cell(c.x, 0), grid.cell(c.y, 1), grid.cell(c.z, 2)), i});
    }
    std::sort(order.begin(), order.end());
    std::vector<Cluster> leaves;
    std::vector<Vec3<double>> centre;
    for (std::size_t k = start; k < order.size() && k - start < count; ++k) {
        const Aabb<float> b = tris[order[k].second].bounds();
        const Box box{{b.lo.x, b.lo.y, b.lo.z}, {b.hi.x, b.hi.y, b.hi.z}};
        leaves.push_back({box, area(box)});
        centre.push_back(box.center());
    }
    Box all;
    for (const Cluster& c : leaves) all = merge(all, c.box);
    std::vector<int> ids(leaves.size());
    std::iota(ids.begin(), ids.end(), 0);
    const double reference = sweep(ids, 0, int(ids.size()), leaves, centre);
    std::printf("%s: %zu triangles; SAH cost relative to the root, sweep SAH %.3f; over sweep SAH's:", argv[1], leaves.size(),
                reference / area(all));
    if (with_greedy) std::printf(" greedy %.4f", greedy(leaves) / reference);
    for (int r : {2, 4, 16, 64}) std::printf(" | PLOC r=%d %.4f", r, ploc(leaves, r) / reference);
    std::printf("\n");
}
