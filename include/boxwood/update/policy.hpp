#pragma once
// What to do when a mesh moves: refit, rebuild the subtrees that went bad, or rebuild everything,
// chosen by how much the SAH cost grew since the last build.
//
// Refitting keeps the topology, so its cost is only the box pass, but the tree degrades as primitives
// move away from the neighbours they were grouped with; the SAH cost (MacDonald & Booth 1990) measures
// how much. The policy follows the usual refit-until-degraded scheme (Lauterbach, Yoon, Manocha, Tuft,
// "RT-DEFORM: Interactive Ray Tracing of Dynamic Scenes using BVHs", IEEE RT 2006: refit, and rebuild when
// a cost measure has grown past a threshold since the last build) with a middle step in the manner of
// Kopta, Ize, Spjut, Brunvand, Davis, Kensler, "Fast, Effective BVH Updates for Animated Scenes", I3D 2012
// (repair only where the tree got worse): when the growth is concentrated in a few subtrees, those are
// rebuilt in place with the binned SAH builder over their own primitives.
//
// Where the growth is: each node's term of the SAH sum (Ct A for an inner node, Ci N A for a leaf) is
// compared with its term at the last build. Rebuilding a subtree cannot change its root's box (the union
// of its primitives), nor anything above it, so what a rebuild of subtree r can win back is the growth of
// r's proper descendants; subtrees are picked greedily by that growth, largest first (a best-first descent
// from the root that steps into a child holding nearly all of its parent's growth), within a budget of
// primitives, and of all the selections that hold at least partial_min_share of the growth below the root
// the one with the fewest primitives is rebuilt. If none does, the growth is spread out (an explosion) and
// the whole tree is rebuilt with the caller's recipe. A search that finds nothing is not free (36 ms on an
// exploding 0.9M-triangle dragon, a third of the rebuild that follows), and motion that spreads the growth
// once tends to go on spreading it, so after a failed search the next ones are skipped with a doubling
// backoff (1, 2, 4... rebuild decisions, up to Config::partial_max_backoff), reset by a search that succeeds.
//
// With the caller's ray time per frame (Config::ray_ms), the refit threshold is replaced by what the growth
// costs: the ray time lost since the last rebuild, the sum over frames of ray_ms (cost_after_refit /
// cost_before - 1) (ray time taken as proportional to SAH cost, the SAH's own model), is weighed against the
// time a rebuild takes (the last one measured), and the tree is rebuilt once the loss reaches it. This is the
// rent-or-buy rule (2-competitive whatever the motion; for a loss growing linearly with the frames since the
// rebuild it picks the period that minimises rebuild plus loss per frame). Until a rebuild has been timed, the
// thresholds decide.
//
// Two recipes (Config::quality_rebuild, e.g. the builder that made the tree, beside the fast Config::rebuild):
// a fast rebuild of a tree first built by a slower, better builder can cost more than the refitted tree (a
// twisting armadillo: LBVH's tree 2-6% above the refitted binned SAH tree, binned SAH's 10-20% below it).
// Each recipe r has its price (its last rebuild's time) and an expected cost: the cost of the last rebuild,
// scaled by the measured ratio rho = cost(fast tree) / cost(quality tree) when the last rebuild used the
// other recipe. The loss is kept against each (ray_ms (cost_after_refit / expected_r - 1), summed since the
// last rebuild), and a recipe is bought once its loss reaches its price; the quality recipe only while the
// last fast rebuild was discarded (below), so it is tried first. The quality recipe is kept for the case
// where the fast one cannot help: on an exploding dragon the binned SAH trees were 8-10% below LBVH's in SAH
// cost but traced no faster, and weighing that SAH gain against the price bought them at a loss.
//
// A full rebuild whose tree costs more than the refitted one is discarded (Config::discard_worse_rebuilds):
// the refitted tree stays, and the rebuilt tree's cost becomes the reference, since it is what a rebuild
// gives on this geometry.
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <optional>
#include <queue>
#include <span>
#include <stdexcept>
#include <string>
#include <vector>

#include "boxwood/build/binned_sah.hpp"
#include "boxwood/build/builder.hpp"
#include "boxwood/build/config.hpp"
#include "boxwood/build/layout.hpp"
#include "boxwood/build/relayout.hpp"
#include "boxwood/mesh_bvh.hpp"
#include "boxwood/metrics.hpp"
#include "boxwood/parallel/thread_pool.hpp"
#include "boxwood/update/refit.hpp"

namespace boxwood {

enum class UpdateAction { refit, partial_rebuild, full_rebuild };

struct UpdateReport {
    UpdateAction action = UpdateAction::refit;
    double cost_before = 0;       // SAH cost recorded at the last build (or partial rebuild)
    double cost_after_refit = 0;  // SAH cost of the refitted tree
    double cost_after = 0;        // SAH cost of the tree update() leaves
    double refit_ms = 0, measure_ms = 0, rebuild_ms = 0;  // wall time per phase
    std::size_t rebuilt_subtrees = 0, rebuilt_primitives = 0;  // partial: what was rebuilt
    // A rebuild whose growth allowed a partial one, but whose search for subtrees was skipped by the backoff
    // after earlier searches failed (Config::partial_max_backoff).
    bool partial_skipped = false;
    // With Config::ray_ms: the ray time lost to the refitted tree since the last rebuild, this frame included
    // (0 after a rebuild), and the rebuild time it was weighed against (0 while none has been timed).
    double lost_ray_ms = 0, expected_rebuild_ms = 0;
    // A full rebuild: whether it used Config::quality_rebuild, the cost of the tree it built, and whether
    // that tree was discarded for costing more than the refitted one (action is then refit).
    bool rebuilt_with_quality = false, rebuild_discarded = false;
    double rebuilt_cost = 0;
};

template <class T>
class UpdatePolicy {
public:
    struct Config {
        // Keep the refit while cost_after_refit <= refit_threshold * cost_before (>= 1; 1.2: 20% growth).
        double refit_threshold = 1.2;
        // From rebuild_threshold * cost_before up (>= refit_threshold), rebuild all without trying a partial.
        double rebuild_threshold = 3.0;
        // A partial rebuild covers at most this share of the primitives, in [0, 1] (0: never partial).
        double partial_max_fraction = 0.25;
        // ... and must hold at least this share of the cost growth below the root, in (0, 1].
        double partial_min_share = 0.6;
        // Descend from a subtree into its child when the child holds at least this share of the growth the
        // subtree's rebuild could win back, in (0, 1] (1: only when all of it).
        double partial_descend_share = 0.9;
        // At most this many subtrees are rebuilt by one partial rebuild (>= 1).
        std::size_t partial_max_subtrees = 64;
        // After a search for subtrees that found none, skip the next 1, 2, 4... searches (doubling after each
        // failure, at most this many; 0: search every time). See the header comment.
        std::size_t partial_max_backoff = 16;
        BuildRecipe<T> rebuild = preset<T>(Quality::fast);  // full rebuilds (default: LBVH + leaf collapse)
        typename BinnedSahBuilder<T>::Config partial{};     // subtree rebuilds
        SahCost sah{};                                      // the cost model that is measured
        // The caller's ray work per frame in ms, on a tree as good as the last build (>= 0; 0: not given, the
        // thresholds decide). See the header comment; set_ray_ms changes it between frames.
        double ray_ms = 0;
        // The expected rebuild time in ms before update() has timed one (0: unknown, thresholds until then).
        double rebuild_ms = 0;
        // With ray_ms: a slower recipe giving better trees, weighed against `rebuild` (see the header
        // comment). The tree given to the constructor is taken to be this recipe's. Unset: `rebuild` only.
        std::optional<BuildRecipe<T>> quality_rebuild;
        double quality_rebuild_ms = 0;  // its expected time before one is timed (e.g. the first build's)
        // Keep the refitted tree when a full rebuild's costs more (see the header comment).
        bool discard_worse_rebuilds = true;
    };

    // Which recipe a full rebuild uses.
    enum class Recipe { fast, quality };

    // Records `mesh` as just built: its cost is the reference that growth is measured against.
    explicit UpdatePolicy(const MeshBvh<T>& mesh, const Config& config = {}) : config_(config) {
        if (!(config.refit_threshold >= 1.0)) throw std::invalid_argument("refit_threshold must be >= 1");
        if (!(config.rebuild_threshold >= config.refit_threshold))
            throw std::invalid_argument("rebuild_threshold must be >= refit_threshold");
        if (!(config.partial_max_fraction >= 0.0 && config.partial_max_fraction <= 1.0))
            throw std::invalid_argument("partial_max_fraction must be in [0, 1]");
        if (!(config.partial_min_share > 0.0 && config.partial_min_share <= 1.0))
            throw std::invalid_argument("partial_min_share must be in (0, 1]");
        if (!(config.partial_descend_share > 0.0 && config.partial_descend_share <= 1.0))
            throw std::invalid_argument("partial_descend_share must be in (0, 1]");
        if (config.partial_max_subtrees < 1) throw std::invalid_argument("partial_max_subtrees must be >= 1");
        check_ms(config.ray_ms, "ray_ms");
        check_ms(config.rebuild_ms, "rebuild_ms");
        check_ms(config.quality_rebuild_ms, "quality_rebuild_ms");
        rebuild_ms_ = config.rebuild_ms;
        quality_ms_ = config.quality_rebuild_ms;
        reference_quality_ = config.quality_rebuild.has_value();
        record(mesh.bvh);
    }

    // Takes bvh's current state as the reference (update() calls this after every rebuild).
    void record(const BinaryBvh<T>& bvh, ThreadPool* pool = nullptr) {
        terms_.resize(bvh.nodes.size());
        cost_ = measure(bvh, terms_, pool);
        lost_ray_ms_ = lost_quality_ms_ = 0;
    }
    // The same with bvh's node terms and cost already measured (`cost` may also be a reference cost other
    // than the tree's own: a discarded rebuild's).
    void record(std::vector<double>&& terms, double cost) {
        terms_ = std::move(terms);
        cost_ = cost;
        lost_ray_ms_ = lost_quality_ms_ = 0;
    }

    // The caller's ray time per frame from now on (ms, >= 0; 0: back to the thresholds). Keeps the reference.
    void set_ray_ms(double ray_ms) {
        check_ms(ray_ms, "ray_ms");
        config_.ray_ms = ray_ms;
    }
    // Ray-time mode (see the header comment): adds this frame's loss for a refitted tree of cost `cost` and
    // says whether to rebuild, and with which recipe (`rebuild` empty: refit only); by_thresholds when the
    // thresholds decide instead (no ray time given, or no rebuild time known yet).
    struct Decision {
        bool by_thresholds = false;
        std::optional<Recipe> rebuild;
    };
    [[nodiscard]] Decision weigh(double cost, UpdateReport& report) {
        const double ray = config_.ray_ms;
        const bool two = config_.quality_rebuild.has_value();
        if (ray <= 0 || (rebuild_ms_ <= 0 && (!two || quality_ms_ <= 0))) return {true, std::nullopt};
        // Expected costs of a fresh tree by each recipe (with rho unknown, taken as the reference's).
        const double r = rho_ > 0 ? rho_ : 1.0;
        const double fast = reference_quality_ ? cost_ * r : cost_, quality = reference_quality_ ? cost_ : cost_ / r;
        auto loss = [&](double expected) { return expected > 0 ? ray * std::max(0.0, cost / expected - 1.0) : 0.0; };
        lost_ray_ms_ += loss(fast);
        report.lost_ray_ms = lost_ray_ms_;
        report.expected_rebuild_ms = rebuild_ms_;
        if (!two) return {false, lost_ray_ms_ >= rebuild_ms_ ? std::optional<Recipe>(Recipe::fast) : std::nullopt};
        lost_quality_ms_ += loss(quality);
        const bool fast_due = rebuild_ms_ > 0 && lost_ray_ms_ >= rebuild_ms_;
        const bool quality_due = quality_ms_ > 0 && lost_quality_ms_ >= quality_ms_;
        if (fast_due) return {false, Recipe::fast};
        if (!quality_due) return {};
        report.expected_rebuild_ms = quality_ms_;
        // What the fast recipe gives is learnt first; the quality one is bought once the fast tree was no better.
        if (rebuild_ms_ <= 0 || rho_ <= 0) return {false, Recipe::fast};
        return fast_helps_ ? Decision{} : Decision{false, Recipe::quality};
    }
    [[nodiscard]] const BuildRecipe<T>& recipe(Recipe r) const {
        return r == Recipe::quality ? *config_.quality_rebuild : config_.rebuild;
    }
    // A full rebuild with recipe r took `ms` and built a tree of cost `cost`: its time is the next one's
    // expected time, and with the reference made by the other recipe, the two costs give rho.
    void timed_rebuild(Recipe r, double ms, double cost) {
        (r == Recipe::quality ? quality_ms_ : rebuild_ms_) = ms;
        if (!config_.quality_rebuild || !(cost > 0) || !(cost_ > 0)) return;
        if (r == Recipe::fast && reference_quality_) rho_ = cost / cost_;
        if (r == Recipe::quality && !reference_quality_) rho_ = cost_ / cost;
    }
    // The tree now recorded was built by r (or, for a discarded rebuild, its cost is r's).
    void reference_from(Recipe r, bool discarded) {
        reference_quality_ = r == Recipe::quality;
        if (r == Recipe::fast) fast_helps_ = !discarded;
    }
    // Measured cost of a fast tree over a quality tree (0: not yet measured).
    [[nodiscard]] double cost_ratio() const { return rho_; }

    [[nodiscard]] double build_cost() const { return cost_; }
    [[nodiscard]] const Config& config() const { return config_; }

    // SAH cost of bvh (as compute_metrics reports it), computed as a flat parallel sum over the nodes;
    // terms[i] receives node i's unnormalised term.
    [[nodiscard]] double measure(const BinaryBvh<T>& bvh, std::span<double> terms, ThreadPool* pool) const {
        if (bvh.nodes.empty()) return 0;
        const double ct = config_.sah.traversal_cost, ci = config_.sah.intersection_cost;
        constexpr std::size_t grain = 1 << 15;
        const std::size_t n = bvh.nodes.size();
        std::vector<double> partial((n + grain - 1) / grain, 0.0);
        std::vector<std::uint32_t> inner((n + grain - 1) / grain, 0);
        parallel_for(pool, 0, n, grain, [&](std::size_t b, std::size_t e) {
            double sum = 0;
            std::uint32_t count = 0;
            for (std::size_t i = b; i < e; ++i) {
                const BinaryNode<T>& node = bvh.nodes[i];
                const double a = double(node.bounds().half_area());
                terms[i] = node.is_leaf() ? ci * double(node.prim_count) * a : ct * a;
                sum += terms[i];
                count += node.is_leaf() ? 0 : 1;
            }
            partial[b / grain] = sum;
            inner[b / grain] = count;
        });
        double sum = 0, inner_count = 0;
        for (std::size_t k = 0; k < partial.size(); ++k) { sum += partial[k]; inner_count += inner[k]; }
        const double root = double(bvh.nodes[0].bounds().half_area());
        return root > 0 ? sum / root : ct * inner_count + ci * double(bvh.prim_ids.size());
    }

    // Node terms at the last record(), indexed like that tree's nodes.
    [[nodiscard]] std::span<const double> recorded_terms() const { return terms_; }

    // Whether a rebuild decision may search for subtrees (false while the backoff after failed searches
    // runs: each call counts one decision), and the outcome of a search (see the header comment).
    [[nodiscard]] bool partial_search_due() {
        if (partial_wait_ == 0) return true;
        --partial_wait_;
        return false;
    }
    void partial_searched(bool found) {
        if (found) {
            partial_backoff_ = partial_wait_ = 0;
            return;
        }
        partial_backoff_ = std::min(partial_backoff_ ? 2 * partial_backoff_ : std::size_t{1}, config_.partial_max_backoff);
        partial_wait_ = partial_backoff_;
    }

private:
    static void check_ms(double ms, const char* name) {
        if (!(ms >= 0.0 && std::isfinite(ms))) throw std::invalid_argument(std::string(name) + " must be finite and >= 0");
    }

    Config config_;
    double cost_ = 0;
    std::vector<double> terms_;
    double lost_ray_ms_ = 0;      // since the last record(), against the fast recipe's expected cost
    double lost_quality_ms_ = 0;  // ... and against the quality recipe's
    double rebuild_ms_ = 0;   // the last fast rebuild's time (or Config::rebuild_ms before one)
    double quality_ms_ = 0;   // the last quality rebuild's time (or Config::quality_rebuild_ms)
    double rho_ = 0;          // cost of a fast tree over a quality tree (0: not measured)
    bool reference_quality_ = false;  // the recorded cost is a quality tree's
    bool fast_helps_ = true;  // no fast rebuild yet, or the last one's tree beat the refitted tree
    std::size_t partial_backoff_ = 0, partial_wait_ = 0;  // searches to skip after the last failure, and left
};

namespace detail {

// The partial rebuild: picks subtrees (see the header comment), rebuilds each with the binned SAH builder
// over its own primitives, splices them in and lays the tree out again in the contract's order. Returns
// false, leaving `mesh` unchanged, when no set of subtrees qualifies or the result would be too deep.
template <class T>
bool partial_rebuild(MeshBvh<T>& mesh, std::span<const Triangle<T>> tris, const UpdatePolicy<T>& policy,
                     std::span<const double> terms, UpdateReport& report, ThreadPool* pool) {
    using Cfg = typename UpdatePolicy<T>::Config;
    const Cfg& config = policy.config();
    BinaryBvh<T>& bvh = mesh.bvh;
    const std::size_t n = bvh.nodes.size(), prims = bvh.prim_ids.size();
    const std::span<const double> before = policy.recorded_terms();
    if (before.size() != n || config.partial_max_fraction == 0.0) return false;

    // Per subtree: growth of its nodes, primitives, first slot, node count; whether its slots are contiguous.
    std::vector<double> growth(n);
    std::vector<std::uint32_t> count(n), first(n), size(n);
    std::vector<std::uint8_t> contiguous(n);
    const BinaryNode<T>* nodes = bvh.nodes.data();
    auto children = [nodes](std::uint32_t i, std::uint32_t out[2]) {
        if (nodes[i].is_leaf()) return false;
        out[0] = nodes[i].index;
        out[1] = nodes[i].index + 1;
        return true;
    };
    bottom_up(0, children, [&](std::uint32_t i) {
        const BinaryNode<T>& node = nodes[i];
        const double own = terms[i] - before[i];
        if (node.is_leaf()) {
            growth[i] = own;
            count[i] = node.prim_count;
            first[i] = node.index;
            size[i] = 1;
            contiguous[i] = 1;
            return;
        }
        const std::uint32_t l = node.index, r = node.index + 1;
        growth[i] = own + growth[l] + growth[r];
        count[i] = count[l] + count[r];
        first[i] = std::min(first[l], first[r]);
        size[i] = 1 + size[l] + size[r];
        contiguous[i] = contiguous[l] && contiguous[r] &&
                        (first[r] == first[l] + count[l] || first[l] == first[r] + count[r]);
    }, pool);

    // Growth below the root that a rebuild could act on: the positive terms of every proper descendant.
    double total = 0;
    for (std::size_t i = 1; i < n; ++i) total += std::max(0.0, terms[i] - before[i]);
    if (!(total > 0)) return false;

    // Best-first by what a rebuild of the subtree can win back: the growth of its proper descendants. A
    // subtree is taken whole when it has at most `cap` primitives and no child holds nearly all of that
    // growth (then the growth lies in the child, and descending costs fewer primitives). A big cap takes
    // big subtrees that hold everything; a small one finds the damaged cores below them, but loses what
    // lies between; so caps from the whole budget down are tried, and the selection with the fewest
    // primitives that still holds partial_min_share of the growth wins.
    struct Candidate {
        double gain;
        std::uint32_t node, depth;
        bool operator<(const Candidate& o) const { return gain < o.gain; }
    };
    auto gain_of = [&](std::uint32_t i) { return growth[i] - (terms[i] - before[i]); };
    const double wanted = config.partial_min_share * total;
    // Each selection looks at a bounded number of nodes: where growth is spread over the whole tree (an
    // explosion) the budget runs out early and the search would otherwise walk every node, once per cap,
    // for a partial rebuild that cannot qualify (seconds on a million triangles). The bound is far above
    // what a qualifying selection needs (at most partial_max_subtrees picks, each at most a path deep).
    const std::size_t max_pops = 4 * config.partial_max_subtrees * (max_tree_depth + 1);
    auto select = [&](std::size_t cap, std::size_t budget, std::vector<Candidate>& picked) {
        std::priority_queue<Candidate> queue;
        queue.push({gain_of(0), 0, 0});
        double covered = 0;
        std::size_t used = 0, pops = 0;
        picked.clear();
        while (!queue.empty() && picked.size() < config.partial_max_subtrees && covered < wanted && pops++ < max_pops) {
            const Candidate c = queue.top();
            queue.pop();
            const BinaryNode<T>& node = nodes[c.node];
            if (node.is_leaf() || !(c.gain > 0)) continue;
            const std::uint32_t l = node.index, r = node.index + 1;
            const bool concentrated = std::max(gain_of(l), gain_of(r)) >= config.partial_descend_share * c.gain;
            if (count[c.node] <= cap && used + count[c.node] <= budget && contiguous[c.node] && !concentrated) {
                picked.push_back(c);
                used += count[c.node];
                covered += c.gain;
                continue;
            }
            queue.push({gain_of(l), l, c.depth + 1});
            queue.push({gain_of(r), r, c.depth + 1});
        }
        return covered >= wanted ? used : std::size_t(0);
    };
    const auto budget = static_cast<std::size_t>(config.partial_max_fraction * double(prims));
    std::vector<Candidate> picked, trial;
    std::size_t best = 0;
    for (std::size_t cap = budget; cap >= 2; cap /= 2) {
        const std::size_t used = select(cap, budget, trial);
        if (used != 0 && (best == 0 || used < best)) {
            best = used;
            picked.swap(trial);
        }
    }
    if (best == 0) return false;

    // Rebuild each picked subtree over its slots' boxes and splice it in: its root replaces the old root
    // in place, its other nodes are appended (the old ones become unreachable and are dropped by the
    // relayout); its primitive ids are rewritten within the subtree's own slot range.
    std::vector<BinaryBvh<T>> subs(picked.size());
    std::vector<Aabb<T>> boxes;
    for (std::size_t s = 0; s < picked.size(); ++s) {
        const Candidate& c = picked[s];
        boxes.resize(count[c.node]);
        triangle_bounds<T>(std::span<const Triangle<T>>(mesh.triangles).subspan(first[c.node], count[c.node]), boxes,
                           pool);
        subs[s] = BinnedSahBuilder<T>::build(boxes, config.partial, pool);
        if (c.depth + compute_metrics(subs[s]).max_depth > max_tree_depth) return false;
    }
    std::vector<BinaryNode<T>> all = bvh.nodes;
    std::size_t reachable = n;
    std::vector<std::uint32_t> ids;
    for (std::size_t s = 0; s < picked.size(); ++s) {
        const std::uint32_t node = picked[s].node, f = first[node], k = count[node];
        const BinaryBvh<T>& sub = subs[s];
        const std::uint32_t base = static_cast<std::uint32_t>(all.size());
        auto relink = [&](BinaryNode<T> b) {
            b.index = b.is_leaf() ? f + b.index : base + b.index - 1;
            return b;
        };
        for (std::size_t j = 1; j < sub.nodes.size(); ++j) all.push_back(relink(sub.nodes[j]));
        all[node] = relink(sub.nodes[0]);
        ids.resize(k);
        for (std::uint32_t j = 0; j < k; ++j) ids[j] = bvh.prim_ids[f + sub.prim_ids[j]];
        std::copy(ids.begin(), ids.end(), bvh.prim_ids.begin() + f);
        for (std::uint32_t j = 0; j < k; ++j) mesh.triangles[f + j] = tris[ids[j]];
        reachable = reachable - size[node] + sub.nodes.size();
        ++report.rebuilt_subtrees;
        report.rebuilt_primitives += k;
    }
    // depth_first_order writes the reachable nodes to [0, reachable) and leaves the rest default.
    bvh.nodes = depth_first_order(all);
    bvh.nodes.resize(reachable);
    return true;
}

}  // namespace detail

namespace detail {
// update's body: refit_mesh() moves both forms of the mesh; moved() returns the moved triangles in the caller's
// order (a span), called only when a rebuild needs them.
template <class T, class Refit, class Moved>
UpdateReport update_with(MeshBvh<T>& mesh, Refit&& refit_mesh, Moved&& moved, UpdatePolicy<T>& policy,
                         ThreadPool* pool) {
    using clock = std::chrono::steady_clock;
    auto ms = [](clock::time_point a, clock::time_point b) {
        return std::chrono::duration<double, std::milli>(b - a).count();
    };
    UpdateReport report;
    report.cost_before = policy.build_cost();
    const auto t0 = clock::now();
    refit_mesh();
    const auto t1 = clock::now();
    std::vector<double> terms(mesh.bvh.nodes.size());
    report.cost_after_refit = report.cost_after = policy.measure(mesh.bvh, terms, pool);
    const auto t2 = clock::now();
    report.refit_ms = ms(t0, t1);
    report.measure_ms = ms(t1, t2);
    using Recipe = typename UpdatePolicy<T>::Recipe;
    const auto& config = policy.config();
    const double growth = report.cost_before > 0 ? report.cost_after_refit / report.cost_before : 1.0;
    const typename UpdatePolicy<T>::Decision decision = policy.weigh(report.cost_after_refit, report);
    Recipe recipe = Recipe::fast;
    if (!decision.by_thresholds) {
        if (!decision.rebuild) return report;
        recipe = *decision.rebuild;
    } else if (growth <= config.refit_threshold) {
        return report;
    }

    const std::span<const Triangle<T>> tris = moved();
    bool partial = false;
    if (growth < config.rebuild_threshold && config.partial_max_fraction > 0.0) {
        if (policy.partial_search_due()) {
            partial = partial_rebuild(mesh, tris, policy, terms, report, pool);
            policy.partial_searched(partial);
        } else {
            report.partial_skipped = true;
        }
    }
    MeshBvh<T> rebuilt;
    if (partial) {
        report.action = UpdateAction::partial_rebuild;
        // New subtrees: the wide form (refit above with the old topology) is collapsed again, greedily (a
        // partial rebuild is chosen for its speed).
        refresh_wide(mesh, pool, !mesh.wide.empty(), false);
    } else {
        report.action = UpdateAction::full_rebuild;
        report.rebuilt_with_quality = recipe == Recipe::quality;
        rebuilt = build_mesh_bvh<T>(tris, policy.recipe(recipe), pool);
    }
    const auto t3 = clock::now();
    report.rebuild_ms = ms(t2, t3);
    if (partial) {
        policy.record(mesh.bvh, pool);
    } else {
        std::vector<double> rebuilt_terms(rebuilt.bvh.nodes.size());
        report.rebuilt_cost = policy.measure(rebuilt.bvh, rebuilt_terms, pool);
        policy.timed_rebuild(recipe, report.rebuild_ms, report.rebuilt_cost);
        if (config.discard_worse_rebuilds && !(report.rebuilt_cost < report.cost_after_refit)) {
            // The refitted tree stays; a rebuild gives no better here, so its cost is the reference.
            report.action = UpdateAction::refit;
            report.rebuild_discarded = true;
            policy.record(std::move(terms), report.rebuilt_cost);
        } else {
            mesh = std::move(rebuilt);
            policy.record(std::move(rebuilt_terms), report.rebuilt_cost);
        }
        policy.reference_from(recipe, report.rebuild_discarded);
    }
    if (!report.rebuild_discarded) report.cost_after = policy.build_cost();
    report.measure_ms += ms(t3, clock::now());
    return report;
}
}  // namespace detail

// Moves `mesh` to `tris` (the new triangles, in the caller's order, as refit takes them) and repairs the
// tree as `policy` decides (see the header comment); after a rebuild, policy records the new tree.
// Threads: the pool's, or the caller's alone when pool is null.
template <class T>
UpdateReport update(MeshBvh<T>& mesh, std::span<const Triangle<T>> tris, UpdatePolicy<T>& policy,
                    ThreadPool* pool = nullptr) {
    return detail::update_with(mesh, [&] { refit<T>(mesh, tris, pool); }, [&] { return tris; }, policy, pool);
}

}  // namespace boxwood
