#pragma once
// Hierarchical LBVH (HLBVH): LBVH inside Morton clusters, binned SAH over the clusters.
//
// References: J. Pantaleoni, D. Luebke, "HLBVH: Hierarchical LBVH Construction for Real-Time Ray Tracing
// of Dynamic Geometry", HPG 2010 (primitives sorted by Morton code fall into clusters that share the
// code's high bits; each cluster gets an LBVH, and the top levels, where LBVH's midpoint splits cost most,
// are built with the SAH over the clusters); K. Garanzha, J. Pantaleoni, D. McAllister, "Simpler and
// Faster HLBVH with Work Queues", HPG 2011 (binned SAH over cluster boxes at the top).
//
// Here each cluster's LBVH is LbvhBuilder run on the cluster alone, so its Morton grid spans the cluster's
// own centres (finer cells than the global grid, which matters in clustered scenes), and the top is
// BinnedSahBuilder over the clusters' boxes, one cluster per leaf (each cluster counts as one primitive
// there, as in Garanzha et al.). Leaves hold one primitive, as with LBVH: the SAH leaf collapse
// (collapse.hpp) follows in build_bvh. Should a deep top leaf and a deep cluster together exceed
// max_tree_depth (only on contrived inputs), the whole build falls back to one LBVH, which is bounded.
#include <algorithm>
#include <cstddef>
#include <cstdint>
#include <memory>
#include <span>
#include <stdexcept>
#include <vector>

#include "boxwood/build/binned_sah.hpp"
#include "boxwood/build/config.hpp"
#include "boxwood/build/lbvh.hpp"
#include "boxwood/build/morton.hpp"
#include "boxwood/build/node_storage.hpp"
#include "boxwood/bvh.hpp"
#include "boxwood/parallel/thread_pool.hpp"

namespace boxwood {

template <class T>
class HlbvhBuilder {
public:
    struct Config {
        // The Morton code's high bits that name a cluster, 3..30: 15 (5 per axis, up to 32768 clusters) as
        // in Pantaleoni & Luebke. Fewer: a smaller SAH top over bigger clusters.
        unsigned top_bits = 15;
        typename LbvhBuilder<T>::Config lbvh{};  // inside each cluster (and the codes' length for clustering)
        std::size_t top_bin_count = 24;          // bins of the binned SAH over the clusters, 2..64
    };

    // Builds over the primitives' boxes. The result's prim_ids are indices into boxes; every leaf holds one
    // primitive. Threads: the pool's, or the caller's alone when pool is null; the result's bytes do not
    // depend on which.
    [[nodiscard]] static BinaryBvh<T> build(std::span<const Aabb<T>> boxes, const Config& config,
                                            ThreadPool* pool = nullptr) {
        if (config.top_bits < 3 || config.top_bits > 30) throw std::invalid_argument("top_bits must be in [3, 30]");
        if (config.top_bin_count < 2 || config.top_bin_count > BinnedSahBuilder<T>::max_bin_count)
            throw std::invalid_argument("top_bin_count must be in [2, 64]");
        if (config.lbvh.bits != MortonBits::b30 && config.lbvh.bits != MortonBits::b63)
            throw std::invalid_argument("lbvh.bits must be MortonBits::b30 or MortonBits::b63");
        if (boxes.size() >= (std::size_t{1} << 31)) throw std::invalid_argument("too many primitives");
        if (boxes.empty()) return {};
        return config.lbvh.bits == MortonBits::b30 ? run<std::uint32_t>(boxes, config, pool)
                                                   : run<std::uint64_t>(boxes, config, pool);
    }

private:
    struct Cluster {
        std::uint32_t begin, end;  // range of the Morton order
    };

    // Levels below the root of a tree (0 for a single leaf).
    static std::size_t height(const BinaryBvh<T>& t) {
        std::size_t h = 0;
        std::vector<std::pair<std::uint32_t, std::size_t>> stack{{0, 0}};
        while (!stack.empty()) {
            const auto [i, d] = stack.back();
            stack.pop_back();
            h = std::max(h, d);
            if (!t.nodes[i].is_leaf()) {
                stack.push_back({t.nodes[i].index, d + 1});
                stack.push_back({t.nodes[i].index + 1, d + 1});
            }
        }
        return h;
    }

    template <class Key>
    static BinaryBvh<T> run(std::span<const Aabb<T>> boxes, const Config& config, ThreadPool* pool) {
        const std::size_t n = boxes.size();
        const auto codes = ScratchArray<Key>(n);
        const auto key_scratch = ScratchArray<Key>(n);
        const auto id_scratch = ScratchArray<std::uint32_t>(n);
        std::vector<std::uint32_t> ids(n);
        morton_sort<Key, T>(boxes, {codes.get(), n}, ids, {key_scratch.get(), n}, {id_scratch.get(), n}, pool);

        const unsigned shift = morton_code_bits<Key> - config.top_bits;
        std::vector<Cluster> clusters;
        for (std::uint32_t i = 0; i < n;) {
            const Key top = codes[i] >> shift;
            std::uint32_t j = i + 1;
            while (j < n && (codes[j] >> shift) == top) ++j;
            clusters.push_back({i, j});
            i = j;
        }
        const std::size_t m = clusters.size();

        // Each cluster's LBVH, over its boxes in Morton order, and its box.
        std::vector<BinaryBvh<T>> sub(m);
        std::vector<Aabb<T>> cluster_boxes(m);
        std::vector<std::size_t> heights(m);
        parallel_for(pool, 0, m, 16, [&](std::size_t b, std::size_t e) {
            std::vector<Aabb<T>> local;
            for (std::size_t c = b; c < e; ++c) {
                local.clear();
                for (std::uint32_t k = clusters[c].begin; k < clusters[c].end; ++k) local.push_back(boxes[ids[k]]);
                sub[c] = LbvhBuilder<T>::build(local, config.lbvh, nullptr);
                cluster_boxes[c] = sub[c].nodes[0].bounds();
                heights[c] = height(sub[c]);
            }
        });

        typename BinnedSahBuilder<T>::Config top_config;
        top_config.bin_count = config.top_bin_count;
        top_config.min_leaf_size = top_config.max_leaf_size = 1;
        const BinaryBvh<T> top = BinnedSahBuilder<T>::build(cluster_boxes, top_config, pool);

        // Where each cluster's root goes (a top leaf) and how deep it is there.
        std::vector<std::uint32_t> slot(m);
        {
            std::vector<std::pair<std::uint32_t, std::size_t>> stack{{0, 0}};
            while (!stack.empty()) {
                const auto [i, d] = stack.back();
                stack.pop_back();
                const BinaryNode<T>& nd = top.nodes[i];
                if (nd.is_leaf()) {
                    const std::uint32_t c = top.prim_ids[nd.index];
                    if (d + heights[c] > max_tree_depth) return LbvhBuilder<T>::build(boxes, config.lbvh, pool);
                    slot[c] = i;
                    continue;
                }
                stack.push_back({nd.index, d + 1});
                stack.push_back({nd.index + 1, d + 1});
            }
        }

        // The top's nodes, then each cluster's nodes but its root (which replaces the cluster's top leaf);
        // prim_ids is the Morton order, which cluster ranges tile.
        std::vector<std::size_t> offset(m + 1);
        offset[0] = top.nodes.size();
        for (std::size_t c = 0; c < m; ++c) offset[c + 1] = offset[c] + sub[c].nodes.size() - 1;
        BinaryBvh<T> out;
        out.nodes.resize(offset[m]);
        std::copy(top.nodes.begin(), top.nodes.end(), out.nodes.begin());
        out.prim_ids.resize(n);
        parallel_for(pool, 0, m, 16, [&](std::size_t b, std::size_t e) {
            for (std::size_t c = b; c < e; ++c) {
                const BinaryBvh<T>& s = sub[c];
                const std::uint32_t begin = clusters[c].begin;
                auto place = [&](BinaryNode<T> nd) {
                    nd.index = nd.is_leaf() ? begin + nd.index : std::uint32_t(offset[c] + nd.index - 1);
                    return nd;
                };
                out.nodes[slot[c]] = place(s.nodes[0]);
                for (std::size_t k = 1; k < s.nodes.size(); ++k) out.nodes[offset[c] + k - 1] = place(s.nodes[k]);
                for (std::size_t k = 0; k < s.prim_ids.size(); ++k) out.prim_ids[begin + k] = ids[begin + s.prim_ids[k]];
            }
        });
        return out;
    }
};

}  // namespace boxwood
