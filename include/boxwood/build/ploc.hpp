#pragma once
// PLOC builder: bottom-up agglomerative clustering of primitives in Morton order.
//
// Reference: D. Meister, J. Bittner, "Parallel Locally-Ordered Clustering for Bounding Volume Hierarchy
// Construction", IEEE TVCG 24(3), 2018 (algorithm 1). Clusters start as the primitives, sorted along the
// Morton curve. Each iteration, every cluster finds its nearest neighbour among the `search_radius`
// clusters on either side (the one whose merged box has the smallest surface area), clusters that are each
// other's nearest neighbours merge (the merged cluster takes the left one's place), and a prefix sum
// compacts the array; until one cluster is left. Every step is a parallel pass over the clusters.
//
// Inputs of 65,536 primitives or more first run those rounds inside blocks of 4096 clusters in Morton order,
// each in cache on its own, until each block is down to an eighth (see merge_blocks); the rounds over the
// whole array start from there. The blocks are fixed by the input, not by the threads.
//
// Ties in distance go to the lower index, which orders all candidate pairs totally: the cheapest pair
// overall is then mutual, so every iteration merges at least once, and the tree is the same on any number
// of threads. The result is written in the tree contract's layout (siblings adjacent, depth first, as
// BinnedSahBuilder leaves it).
//
// Depth: agglomerative trees over degenerate inputs can be deeper than max_tree_depth. A node is kept only
// if its children can still be finished within the limit (depth + ceil(log2 primitives) <= max_tree_depth);
// otherwise its subtree is rebuilt by splitting its primitives, in Morton order, at the middle, which halves
// them and so always fits. Only subtrees near the limit are affected.
//
// build leaves one primitive per leaf; build_collapsed gives the leaves the SAH leaf collapse chooses.
#include <algorithm>
#include <bit>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <memory>
#include <span>
#include <type_traits>
#include <stdexcept>
#include <vector>

#include "boxwood/build/collapse.hpp"
#include "boxwood/build/config.hpp"
#include "boxwood/build/morton.hpp"
#include "boxwood/build/node_storage.hpp"
#include "boxwood/bvh.hpp"
#include "boxwood/parallel/thread_pool.hpp"

namespace boxwood {

template <class T>
class PlocBuilder {
public:
    struct Config {
        // Clusters searched on either side for a nearest neighbour, 1..max_search_radius. Larger: better
        // trees (lower SAH cost), slower builds; the paper finds 16 to be near the best trade-off, and
        // gains beyond it small.
        std::size_t search_radius = 16;
        // Code length of the initial order (see MortonBits): b63 for big or strongly clustered scenes.
        MortonBits bits = MortonBits::b30;
    };
    static constexpr std::size_t max_search_radius = 256;

    // Builds over the primitives' boxes. Threads: the pool's, or the caller's alone when pool is null. The
    // result's prim_ids are indices into boxes; every leaf holds one primitive.
    [[nodiscard]] static BinaryBvh<T> build(std::span<const Aabb<T>> boxes, const Config& config,
                                            ThreadPool* pool = nullptr) {
        return build_collapsed(boxes, config, CollapseConfig{.max_leaf_size = 1}, pool);
    }

    // The same tree with the SAH leaf collapse applied: the bytes of collapse_leaves(build(boxes, config,
    // pool), collapse). The clustering, which makes every node after its children, makes the collapse's
    // decisions as it merges, so the tree is written once, already collapsed.
    [[nodiscard]] static BinaryBvh<T> build_collapsed(std::span<const Aabb<T>> boxes, const Config& config,
                                                      const CollapseConfig& collapse, ThreadPool* pool = nullptr) {
        if (config.search_radius < 1 || config.search_radius > max_search_radius)
            throw std::invalid_argument("search_radius must be in [1, 256]");
        if (config.bits != MortonBits::b30 && config.bits != MortonBits::b63)
            throw std::invalid_argument("bits must be MortonBits::b30 or MortonBits::b63");
        if (boxes.size() >= (std::size_t{1} << 31)) throw std::invalid_argument("too many primitives");
        detail::check_collapse_config(collapse);
        PlocBuilder builder(boxes, config, collapse, pool);
        BinaryBvh<T> bvh = builder.run();
        // Only a tree deeper than the limit (degenerate input) is reshaped while it is written; its
        // collapse then runs as the separate pass, over the reshaped tree.
        if (builder.guarded_ && collapse.max_leaf_size > 1) bvh = collapse_leaves(bvh, collapse, pool);
        return bvh;
    }

private:
    // The clustering's per-cluster arrays (boxes, ids, stats, nearest neighbours: 21 arrays, rewritten every
    // round) are on ordinary pages, not huge ones. The dragon (871k triangles), `bench/builder_loop.cpp`, 10
    // builds in a row, two sittings, AMD EPYC Zen 5 VM: huge pages gave 1-thread medians of 317-327 ms
    // (minima 193-197: the builds that found their pages mapped still), ordinary ones 187-211 ms (minima
    // 183-198); 2 threads 108-138 against 115-127. The tree's node records and the Morton arrays keep huge
    // pages (ordinary pages for those too: 1 thread 241-254 ms, 2 threads 153-154).
    static constexpr bool cluster_huge_pages = false;

    // Cluster boxes, one array per coordinate, so that the distance loop over neighbours vectorises (read and
    // written through Clusters).
    struct Boxes {
        ScratchArray<T> c[6];  // lo x, y, z, hi x, y, z
        explicit Boxes(std::size_t n) {
            for (auto& a : c) a = ScratchArray<T>(n, cluster_huge_pages);
        }
    };

    // The clustering's tree, one record per node so that the relayout's walk misses the cache once per node.
    struct Node {
        Aabb<T> box;
        std::uint32_t child[2];  // merged nodes only
        std::uint32_t size;      // primitives below
        std::uint32_t out_nodes; // output nodes of its subtree after the collapse (1 for a merge: collapsed)
    };
    // What a merge needs of a cluster, kept in cluster order beside its box.
    struct Stats {
        double cost;             // SAH cost after collapsing below, unnormalised (as collapse_leaves)
        std::uint32_t size, out_nodes, height;  // height: levels below it (a primitive: 0)
    };
    // A set of cluster arrays: boxes (one array per coordinate), clustering node ids, stats.
    struct Clusters {
        T* c[6];
        std::uint32_t* id;
        Stats* st;

        void set(std::size_t i, const Aabb<T>& b) const {
            c[0][i] = b.lo.x; c[1][i] = b.lo.y; c[2][i] = b.lo.z;
            c[3][i] = b.hi.x; c[4][i] = b.hi.y; c[5][i] = b.hi.z;
        }
        [[nodiscard]] Aabb<T> get(std::size_t i) const {
            return {{c[0][i], c[1][i], c[2][i]}, {c[3][i], c[4][i], c[5][i]}};
        }
        void copy(std::size_t to, const Clusters& from, std::size_t i) const {
            for (int a = 0; a < 6; ++a) c[a][to] = from.c[a][i];
            id[to] = from.id[i];
            st[to] = from.st[i];
        }
    };
    [[nodiscard]] static Clusters view(const Boxes& b, const ScratchArray<std::uint32_t>& id, const ScratchArray<Stats>& st) {
        return {{b.c[0].get(), b.c[1].get(), b.c[2].get(), b.c[3].get(), b.c[4].get(), b.c[5].get()}, id.get(), st.get()};
    }
    // Clusters in vectors, for a block's phase in cache.
    struct LocalClusters {
        std::vector<T> c[6];
        std::vector<std::uint32_t> id;
        std::vector<Stats> st;
        explicit LocalClusters(std::size_t n) : id(n), st(n) {
            for (auto& a : c) a.resize(n);
        }
        [[nodiscard]] Clusters view() {
            return {{c[0].data(), c[1].data(), c[2].data(), c[3].data(), c[4].data(), c[5].data()}, id.data(), st.data()};
        }
    };
    PlocBuilder(std::span<const Aabb<T>> boxes, const Config& config, const CollapseConfig& collapse, ThreadPool* pool)
        : boxes_(boxes), config_(config), pool_(pool), n_(boxes.size()), ct_(double(collapse.sah.traversal_cost)),
          ci_(double(collapse.sah.intersection_cost)), max_leaf_(std::uint32_t(collapse.max_leaf_size)) {}

    BinaryBvh<T> run() {
        BinaryBvh<T> bvh;
        if (n_ == 0) return bvh;
        resize_huge(bvh.prim_ids, n_);
        // Nodes: ids [0, n) are the primitives in Morton order, then the merges in the order made ([n, 2n - 1)
        // without the blocks' phase; with it, each block's range, partly used, then the global rounds' at
        // most n / 8 + blocks merges). Unused ids are never touched.
        nodes_ = ScratchArray<Node>(blocks_first(n_) ? n_ + block_count(n_) * local_block + n_ / 8 : 2 * n_ - 1);
        morton_ids_ = ScratchArray<std::uint32_t>(n_);
        if (config_.bits == MortonBits::b30)
            sort<std::uint32_t>();
        else
            sort<std::uint64_t>();
        cluster();
        emit_all(bvh);
        return bvh;
    }

    template <class Key>
    void sort() {
        const auto codes = ScratchArray<Key>(n_);
        const auto key_scratch = ScratchArray<Key>(n_);
        const auto id_scratch = ScratchArray<std::uint32_t>(n_);
        morton_sort<Key, T>(boxes_, {codes.get(), n_}, {morton_ids_.get(), n_}, {key_scratch.get(), n_},
                            {id_scratch.get(), n_}, pool_);
    }

    void cluster() {
        constexpr std::size_t grain = 4096;
        std::size_t count = n_;
        Boxes cur(n_), next(n_);
        auto ids = ScratchArray<std::uint32_t>(n_, cluster_huge_pages);
        auto next_ids = ScratchArray<std::uint32_t>(n_, cluster_huge_pages);
        auto stats = ScratchArray<Stats>(n_, cluster_huge_pages);  // per cluster, in cluster order
        auto next_stats = ScratchArray<Stats>(n_, cluster_huge_pages);
        const auto nn = ScratchArray<std::uint32_t>(n_, cluster_huge_pages);
        // Merged nodes get ids from n on: the blocks' phase gives block q the range from n + q (block - 1)
        // (at most block - 1 merges each), the global rounds the ids after all those ranges.
        std::uint32_t next_node = std::uint32_t(n_);
        const std::size_t r = config_.search_radius;
        if (blocks_first(n_)) {
            count = merge_blocks(view(cur, ids, stats), view(next, next_ids, next_stats), nn.get());
            next_node = std::uint32_t(n_ + block_count(n_) * (local_block - 1));
        } else {
            const Clusters all = view(cur, ids, stats);
            parallel_for(pool_, 0, n_, grain, [&](std::size_t b, std::size_t e) {
                for (std::size_t i = b; i < e; ++i) leaf(i, all, i);
            });
        }
        // Per chunk: merges made (first) and clusters kept (second), then their exclusive prefix sums.
        std::vector<std::pair<std::uint32_t, std::uint32_t>> counts((n_ + grain - 1) / grain);
        while (count > 1) {
            parallel_for(pool_, 0, count, nearest_grain, [&](std::size_t b, std::size_t e) {
                nearest(view(cur, ids, stats), count, b, e, r, nn.get());
            });
            const std::size_t chunks = (count + grain - 1) / grain;
            parallel_for(pool_, 0, count, grain, [&](std::size_t b, std::size_t e) {
                std::uint32_t merges = 0, kept = 0;
                for (std::size_t i = b; i < e; ++i) {  // (& and |, not && and ||: no branches)
                    const bool mutual = nn[nn[i]] == i, first = i < nn[i];
                    merges += mutual & first;
                    kept += !mutual | first;
                }
                counts[b / grain] = {merges, kept};
            });
            std::uint32_t merges = 0, kept = 0;
            for (std::size_t c = 0; c < chunks; ++c) {
                const auto [m, k] = counts[c];
                counts[c] = {merges, kept};
                merges += m;
                kept += k;
            }
            const Clusters from = view(cur, ids, stats), to = view(next, next_ids, next_stats);
            parallel_for(pool_, 0, count, grain, [&](std::size_t b, std::size_t e) {
                merge_range(from, nn.get(), b, e, to, counts[b / grain].second, next_node + counts[b / grain].first);
            });
            next_node += merges;
            count = kept;
            std::swap(cur, next);
            std::swap(ids, next_ids);
            std::swap(stats, next_stats);
        }
        root_ = ids[0];
        // A tree no higher than the limit never meets the depth guard: at depth d, a child's subtree is at
        // most max_tree_depth - d - 1 high, so it holds at most 2^that primitives.
        guarded_ = stats[0].height > max_tree_depth;
    }

    // Clusters [b, e) of `from` to `to` from slot k on: each cluster that is not its nearest neighbour's
    // nearest is copied, each mutual pair becomes one cluster in the left one's place, with the clustering
    // node `node` (then node + 1, ...). Returns the slot after the last written.
    std::size_t merge_range(const Clusters& from, const std::uint32_t* nn, std::size_t b, std::size_t e,
                            const Clusters& to, std::size_t k, std::uint32_t node) const {
        for (std::size_t i = b; i < e; ++i) {
            const std::size_t j = nn[i];
            const bool mutual = nn[j] == i;
            if (mutual && i > j) continue;  // merged into j
            if (!mutual) {
                to.copy(k++, from, i);
                continue;
            }
            const Aabb<T> box = merge(from.get(i), from.get(j));
            const Stats made = merged(box, from.st[i], from.st[j]);
            nodes_[node] = {box, {from.id[i], from.id[j]}, made.size, made.out_nodes};
            to.set(k, box);
            to.st[k] = made;
            to.id[k++] = node++;
        }
        return k;
    }

    // The blocks' phase (for inputs of at least min_blocks_input primitives): the clustering's first
    // rounds run inside blocks of local_block clusters in Morton order, each on its own in cache, until it
    // is down to an eighth; the global rounds then start from what the blocks leave. A cluster at a block's
    // edge sees neighbours on one side only. It saves the rounds' passes over the whole arrays, which
    // stream from memory (the merge pass was a quarter of a build).
    static constexpr std::size_t local_block = 4096;
    static constexpr std::size_t min_blocks_input = 16 * local_block;
    [[nodiscard]] static bool blocks_first(std::size_t n) { return n >= min_blocks_input && n < (std::size_t{1} << 30); }
    [[nodiscard]] static std::size_t block_count(std::size_t n) { return (n + local_block - 1) / local_block; }

    // Primitive i in Morton order as clustering node i and as cluster `slot` of `to`.
    void leaf(std::size_t i, const Clusters& to, std::size_t slot) const {
        const Aabb<T>& box = boxes_[morton_ids_[i]];
        nodes_[i] = {box, {0, 0}, 1, 1};
        to.set(slot, box);
        to.id[slot] = static_cast<std::uint32_t>(i);
        to.st[slot] = {ci_ * double(box.half_area()), 1, 1, 0};
    }

    // Runs the blocks' phase on the n primitives, each block reading its own, and leaves the remaining
    // clusters, in order, at the front of `all` (`spare`: as large, written); returns their count.
    std::size_t merge_blocks(const Clusters& all, const Clusters& spare, std::uint32_t* nn) const {
        const std::size_t blocks = block_count(n_), r = config_.search_radius;
        std::vector<std::size_t> left(blocks + 1, 0);
        parallel_for(pool_, 0, blocks, 1, [&](std::size_t qb, std::size_t qe) {
            LocalClusters a(local_block), b(local_block);
            for (std::size_t q = qb; q < qe; ++q) {
                const std::size_t first = q * local_block, size = std::min(local_block, n_ - first);
                Clusters cur = a.view(), next = b.view();
                for (std::size_t i = 0; i < size; ++i) leaf(first + i, cur, i);
                std::uint32_t* const local_nn = nn + first;
                std::uint32_t node = std::uint32_t(n_ + q * (local_block - 1));
                std::size_t count = size;
                const std::size_t stop = std::max<std::size_t>(size / 8, 1);
                while (count > stop) {
                    for (std::size_t s = 0; s < count; s += nearest_grain)
                        nearest(cur, count, s, std::min(count, s + nearest_grain), r, local_nn);
                    const std::size_t kept = merge_range(cur, local_nn, 0, count, next, 0, node);
                    node += std::uint32_t(count - kept);
                    count = kept;
                    std::swap(cur, next);
                }
                for (std::size_t i = 0; i < count; ++i) spare.copy(first + i, cur, i);
                left[q + 1] = count;
            }
        });
        for (std::size_t q = 0; q < blocks; ++q) left[q + 1] += left[q];
        parallel_for(pool_, 0, blocks, 1, [&](std::size_t qb, std::size_t qe) {
            for (std::size_t q = qb; q < qe; ++q)
                for (std::size_t i = 0; i < left[q + 1] - left[q]; ++i) all.copy(left[q] + i, spare, q * local_block + i);
        });
        return left[blocks];
    }

    // The cluster that merges a (left) and b into `box`, with the SAH leaf collapse's decision for it
    // (detail::collapse_choice, that of collapse_leaves, so that the bytes are that pass's).
    [[nodiscard]] Stats merged(const Aabb<T>& box, const Stats& a, const Stats& b) const {
        const std::uint32_t size = a.size + b.size;
        const detail::CollapseChoice choice =
            detail::collapse_choice(ct_, ci_, max_leaf_, double(box.half_area()), size, a.cost, b.cost);
        return {choice.cost, size, choice.leaf ? 1 : 1 + a.out_nodes + b.out_nodes, std::max(a.height, b.height) + 1};
    }

    static constexpr std::size_t nearest_grain = 1024;

    // The nearest neighbour of each cluster i in [b, e) among [i - r, i + r]: smallest merged surface area;
    // between equal areas the nearer in index, and between the two at one distance d the pair (i - d, i) or
    // (i, i + d) whose lower index is even, or when both are, the lower. That is the order of the pairs
    // (a, b), a < b, by (area, b - a, a odd, a), the same from both ends of a pair, so the least pair is
    // always mutual; and where many areas tie (boxes whose centroids coincide) it pairs the clusters off,
    // (0, 1), (2, 3)..., instead of chaining each to its left neighbour, one merge an iteration. Each pair's distance is computed once and offered to both clusters (Meister
    // & Bittner keep the same distances in shared memory). The loops run offset by offset: for offset k,
    // the pairs (i, i + k) of the whole window, so each pass reads the boxes at i and at i + k in order and
    // keeps the best so far from the right (for i) and from the left (for i + k) in arrays the vector
    // lanes update in place, and no pass reads back what the one before it is still storing. The window
    // starts r clusters before b so that the first clusters see their left neighbours. Ties: a cluster's
    // right and left candidates both come nearest first and keep the first of equals; then left and right
    // are weighed as above.
    static void nearest(const Clusters& boxes, std::size_t count, std::size_t b, std::size_t e, std::size_t r,
                        std::uint32_t* nn) {
        const T *lo_x = boxes.c[0], *lo_y = boxes.c[1], *lo_z = boxes.c[2];
        const T *hi_x = boxes.c[3], *hi_y = boxes.c[4], *hi_z = boxes.c[5];
        const std::size_t base = b >= r ? b - r : 0, end = std::min(count, e + r), size = end - base;
        constexpr std::size_t window = nearest_grain + 2 * max_search_radius;
        // Index w of these arrays is cluster base + w.
        alignas(64) T right_area[window], left_area[window];
        alignas(64) std::uint32_t right_id[window], left_id[window];
        std::fill(right_area, right_area + size, std::numeric_limits<T>::infinity());
        std::fill(left_area, left_area + size, std::numeric_limits<T>::infinity());
        // Until a pass offers better, each cluster's nearest are its neighbours, so that areas that
        // overflow to infinity or NaN (boxes near the float limit) still name a neighbour, never the cluster.
        for (std::size_t w = 0; w < size; ++w) {
            right_id[w] = std::uint32_t(base + w + 1);
            left_id[w] = std::uint32_t(base + w - 1);
        }
        const std::size_t first = e - base;  // pairs (w, w + k) with w < first: the right ends reach e + r
        for (std::size_t k = 1; k <= r && k < size; ++k) {
            const std::size_t last = std::min(first, size - k);
            const T *alx = lo_x + base, *aly = lo_y + base, *alz = lo_z + base;
            const T *ahx = hi_x + base, *ahy = hi_y + base, *ahz = hi_z + base;
            const T *blx = alx + k, *bly = aly + k, *blz = alz + k, *bhx = ahx + k, *bhy = ahy + k, *bhz = ahz + k;
            T* la = left_area + k;
            std::uint32_t* li = left_id + k;
            const std::uint32_t left_of = std::uint32_t(base), right_of = std::uint32_t(base + k);
            // The updates are selects written as masks: GCC turns `x = c ? y : x` into a conditional
            // store, and masked vector stores are slow.
            for (std::uint32_t w = 0; w < std::uint32_t(last); ++w) {
                const T ex = std::max(ahx[w], bhx[w]) - std::min(alx[w], blx[w]);
                const T ey = std::max(ahy[w], bhy[w]) - std::min(aly[w], bly[w]);
                const T ez = std::max(ahz[w], bhz[w]) - std::min(alz[w], blz[w]);
                const T area = ex * ey + ey * ez + ez * ex;
                const std::uint32_t to_right = -std::uint32_t(area < right_area[w]);
                const std::uint32_t to_left = -std::uint32_t(area < la[w]);
                right_area[w] = std::min(area, right_area[w]);
                right_id[w] ^= (right_id[w] ^ (right_of + w)) & to_right;
                la[w] = std::min(area, la[w]);
                li[w] ^= (li[w] ^ (left_of + w)) & to_left;
            }
        }
        // Written with & and | on 32-bit values and the choice as a mask: with && and || (and ?:, which GCC
        // made a branch) it mispredicted on every other cluster, and this loop took half of this function's
        // time (the dragon, perf: the function 33% of a 1-thread build before, 22% after).
        const std::uint32_t last_cluster = std::uint32_t(count - 1);
        for (std::uint32_t i = std::uint32_t(b); i < std::uint32_t(e); ++i) {
            const std::uint32_t w = i - std::uint32_t(base);
            const std::uint32_t dl = i - left_id[w], dr = right_id[w] - i;  // (dl unused for cluster 0)
            const T la = left_area[w], ra = right_area[w];
            // At one distance d, the pairs' lower ends are i - d and i: for odd d the even one, for even d
            // the lower (left).
            const bool left_pair_first = (dl < dr) | ((dl == dr) & (((dl & 1u) == 0) | ((i & 1u) == 1)));
            const bool take_left = (i > 0) & ((i == last_cluster) | (la < ra) | (!(ra < la) & left_pair_first));
            nn[i] = right_id[w] ^ ((left_id[w] ^ right_id[w]) & -std::uint32_t(take_left));
        }
    }

    // A subtree to write: its clustering node, its output slot, where its children's pair goes (its other
    // nodes follow the pair, the left child's first), the slot of its first primitive, its depth.
    struct Sub {
        std::uint32_t node, slot, pair, first, depth;
    };

    // Output nodes of v's subtree and whether v becomes a leaf: the collapse's, or none when guarded (the
    // tree is then written whole, 2 size - 1 nodes per subtree, and collapsed afterwards).
    [[nodiscard]] std::uint32_t out_nodes(std::uint32_t v) const { return guarded_ ? 2 * nodes_[v].size - 1 : nodes_[v].out_nodes; }
    [[nodiscard]] bool collapsed(std::uint32_t v) const { return !guarded_ && v >= n_ && nodes_[v].out_nodes == 1; }

    void emit_all(BinaryBvh<T>& bvh) {
        allocate_nodes(bvh.nodes, out_nodes(root_));
        out_ = bvh.nodes.data();
        prim_ids_ = bvh.prim_ids.data();
        // The top of the tree is written here; the subtrees below it in parallel.
        const std::size_t threads = pool_ ? pool_->size() : 1;
        const std::size_t grain = threads > 1 ? std::max<std::size_t>(n_ / (threads * 8), 4096) : n_;
        std::vector<Sub> frontier, stack{{root_, 0, 1, 0, 0}};
        while (!stack.empty()) {
            const Sub s = stack.back();
            stack.pop_back();
            Sub c[2];
            if (nodes_[s.node].size <= grain || collapsed(s.node) || !children(s, c)) {
                frontier.push_back(s);
                continue;
            }
            out_[s.slot].set_bounds(nodes_[s.node].box);
            out_[s.slot].index = s.pair;
            out_[s.slot].prim_count = 0;
            stack.push_back(c[1]);
            stack.push_back(c[0]);
        }
        parallel_for(pool_, 0, frontier.size(), 1, [&](std::size_t b, std::size_t e) {
            std::vector<std::uint32_t> scratch;
            for (std::size_t k = b; k < e; ++k) emit(frontier[k], scratch);
        });
    }

    // The children of inner node s, or false when they could not be finished within the depth limit.
    bool children(const Sub& s, Sub c[2]) const {
        const std::uint32_t l = nodes_[s.node].child[0], r = nodes_[s.node].child[1];
        const std::uint32_t nl = nodes_[l].size, nr = nodes_[r].size;
        if (s.depth + 1 + std::bit_width(std::max(nl, nr) - 1) > max_tree_depth) return false;
        c[0] = {l, s.pair, s.pair + 2, s.first, s.depth + 1};
        c[1] = {r, s.pair + 1, s.pair + 1 + out_nodes(l), s.first + nl, s.depth + 1};
        // The grandchildren's records, which the walk reads next: nodes made in different rounds lie far
        // apart, and the walk's time was in these misses.
        for (const std::uint32_t v : {l, r})
            if (v >= n_) {
                __builtin_prefetch(&nodes_[nodes_[v].child[0]]);
                __builtin_prefetch(&nodes_[nodes_[v].child[1]]);
            }
        return true;
    }

    void emit(const Sub& s, std::vector<std::uint32_t>& scratch) const {
        BinaryNode<T>& node = out_[s.slot];
        node.set_bounds(nodes_[s.node].box);
        if (s.node < n_ || collapsed(s.node)) {
            node.index = s.first;
            node.prim_count = nodes_[s.node].size;
            gather(s.node, prim_ids_ + s.first);
            return;
        }
        Sub c[2];
        if (!children(s, c)) {
            rebuild(s, scratch);
            return;
        }
        node.index = s.pair;
        node.prim_count = 0;
        emit(c[0], scratch);
        emit(c[1], scratch);
    }

    // The primitives below v, left to right (a collapsed subtree holds at most max_leaf_size of them, and
    // this walk's stack at most that many entries).
    void gather(std::uint32_t v, std::uint32_t* out) const {
        if (v < n_) {
            *out = morton_ids_[v];
            return;
        }
        std::uint32_t small[64];
        std::vector<std::uint32_t> large(nodes_[v].size > 64 ? nodes_[v].size : 0);
        std::uint32_t* stack = nodes_[v].size > 64 ? large.data() : small;
        std::size_t size = 0;
        stack[size++] = v;
        while (size != 0) {
            const std::uint32_t u = stack[--size];
            if (u < n_) {
                *out++ = morton_ids_[u];
                continue;
            }
            stack[size++] = nodes_[u].child[1];
            stack[size++] = nodes_[u].child[0];
        }
    }

    // The depth guard's rebuild: s's primitives in Morton order, split at the middle all the way down.
    void rebuild(const Sub& s, std::vector<std::uint32_t>& leaves) const {
        leaves.clear();
        std::vector<std::uint32_t> stack{s.node};
        while (!stack.empty()) {
            const std::uint32_t v = stack.back();
            stack.pop_back();
            if (v < n_) {
                leaves.push_back(v);
            } else {
                stack.push_back(nodes_[v].child[0]);
                stack.push_back(nodes_[v].child[1]);
            }
        }
        std::sort(leaves.begin(), leaves.end());  // leaf ids are Morton ranks
        balanced(leaves.data(), 0, std::uint32_t(leaves.size() - 1), s.slot, s.pair, s.first);
    }

    // Writes the balanced tree over leaves[a..b] at nodes[slot], its children's pair at `pair`, and returns
    // its box.
    Aabb<T> balanced(const std::uint32_t* leaves, std::uint32_t a, std::uint32_t b, std::uint32_t slot,
                     std::uint32_t pair, std::uint32_t first) const {
        BinaryNode<T>& node = out_[slot];
        if (a == b) {
            const Aabb<T>& box = nodes_[leaves[a]].box;
            node.set_bounds(box);
            node.index = first;
            node.prim_count = 1;
            prim_ids_[first] = morton_ids_[leaves[a]];
            return box;
        }
        const std::uint32_t mid = a + (b - a) / 2, nl = mid - a + 1;
        const Aabb<T> box = merge(balanced(leaves, a, mid, pair, pair + 2, first),
                                  balanced(leaves, mid + 1, b, pair + 1, pair + 2 * nl, first + nl));
        node.set_bounds(box);
        node.index = pair;
        node.prim_count = 0;
        return box;
    }

    std::span<const Aabb<T>> boxes_;
    Config config_;
    ThreadPool* pool_;
    std::size_t n_;
    ScratchArray<Node> nodes_;
    ScratchArray<std::uint32_t> morton_ids_;  // primitive id of Morton rank k
    std::uint32_t root_ = 0;
    double ct_, ci_;
    std::uint32_t max_leaf_;
    bool guarded_ = false;  // the tree is deeper than max_tree_depth: the depth guard reshapes some subtrees
    BinaryNode<T>* out_ = nullptr;
    std::uint32_t* prim_ids_ = nullptr;
};

}  // namespace boxwood
