#pragma once
// Builders and optimizers chosen by name, and the quality presets that map to them.
//
// A BuildRecipe names one builder and at most one optimizer and carries every one's Config, so a caller
// can tune any knob and then switch builders without losing the settings. Builders that make leaves of
// one primitive (LBVH, HLBVH, PLOC) are followed by the SAH leaf collapse, so every recipe yields leaves
// that the SAH decided. The spatial split builder needs the triangles (it clips them), so only
// build_mesh_bvh (mesh_bvh.hpp) runs it; build_bvh over boxes refuses it.
#include <array>
#include <optional>
#include <span>
#include <stdexcept>
#include <string>
#include <string_view>

#include "boxwood/build/binned_sah.hpp"
#include "boxwood/build/collapse.hpp"
#include "boxwood/build/hlbvh.hpp"
#include "boxwood/build/lbvh.hpp"
#include "boxwood/build/ploc.hpp"
#include "boxwood/build/reinsertion.hpp"
#include "boxwood/build/spatial_split.hpp"
#include "boxwood/build/sweep_sah.hpp"
#include "boxwood/build/treelet.hpp"
#include "boxwood/bvh.hpp"
#include "boxwood/parallel/thread_pool.hpp"

namespace boxwood {

enum class BuilderKind { binned_sah, sweep_sah, lbvh, ploc, spatial_split, hlbvh };
enum class OptimizerKind { none, reinsertion, treelet };
enum class Quality { fast, balanced, high };
// How the 8-wide form is cut from the binary tree (build/wide_collapse.hpp): automatic is optimal_wide_cut's choice.
enum class WideCut { automatic, greedy, optimal };

inline constexpr std::array<std::pair<BuilderKind, std::string_view>, 6> builder_names{{
    {BuilderKind::binned_sah, "binned_sah"},
    {BuilderKind::sweep_sah, "sweep_sah"},
    {BuilderKind::lbvh, "lbvh"},
    {BuilderKind::ploc, "ploc"},
    {BuilderKind::spatial_split, "spatial_split"},
    {BuilderKind::hlbvh, "hlbvh"},
}};
inline constexpr std::array<std::pair<OptimizerKind, std::string_view>, 3> optimizer_names{{
    {OptimizerKind::none, "none"},
    {OptimizerKind::reinsertion, "reinsertion"},
    {OptimizerKind::treelet, "treelet"},
}};

inline constexpr std::array<std::pair<Quality, std::string_view>, 3> quality_names{{
    {Quality::fast, "fast"},
    {Quality::balanced, "balanced"},
    {Quality::high, "high"},
}};
[[nodiscard]] constexpr std::optional<Quality> parse_quality(std::string_view text) {
    for (const auto& [kind, name] : quality_names)
        if (name == text) return kind;
    return std::nullopt;
}

[[nodiscard]] constexpr std::string_view name(BuilderKind k) {
    for (const auto& [kind, text] : builder_names)
        if (kind == k) return text;
    return "?";
}
[[nodiscard]] constexpr std::string_view name(OptimizerKind k) {
    for (const auto& [kind, text] : optimizer_names)
        if (kind == k) return text;
    return "?";
}
[[nodiscard]] constexpr std::optional<BuilderKind> parse_builder(std::string_view text) {
    for (const auto& [kind, name] : builder_names)
        if (name == text) return kind;
    return std::nullopt;
}
[[nodiscard]] constexpr std::optional<OptimizerKind> parse_optimizer(std::string_view text) {
    for (const auto& [kind, name] : optimizer_names)
        if (name == text) return kind;
    return std::nullopt;
}

template <class T>
struct BuildRecipe {
    BuilderKind builder = BuilderKind::binned_sah;
    OptimizerKind optimizer = OptimizerKind::none;
    // Float meshes (build_mesh_bvh): also build the 8-wide SIMD layout that ray queries use. Off saves its
    // memory (about 1.5x the triangles') and build time when only non-ray queries are wanted.
    bool wide = true;
    WideCut wide_cut = WideCut::automatic;  // the wide form's cut (optimal_wide_cut)
    typename BinnedSahBuilder<T>::Config binned_sah{};
    typename SweepSahBuilder<T>::Config sweep_sah{};
    typename LbvhBuilder<T>::Config lbvh{};
    typename PlocBuilder<T>::Config ploc{};
    typename SpatialSplitBuilder<T>::Config spatial_split{};
    typename HlbvhBuilder<T>::Config hlbvh{};
    CollapseConfig collapse{};  // after lbvh, hlbvh and ploc, and after the treelet optimizer
    typename ReinsertionOptimizer<T>::Config reinsertion{};
    // Treelet restructuring; its own collapse field is ignored here: `collapse` above applies.
    typename TreeletOptimizer<T>::Config treelet{};

    BuildRecipe() = default;
    // A binned SAH build with these settings (the default builder's Config is the common case).
    BuildRecipe(const typename BinnedSahBuilder<T>::Config& config) : binned_sah(config) {}  // NOLINT: implicit
};

// Whether a recipe's wide form takes the optimal cut of its binary tree (mesh_bvh.hpp, refresh_wide): the
// recipe's wide_cut where it names one; automatically, for the top-down SAH builders and every optimized tree,
// built for the rays they will trace, and not after LBVH, HLBVH and PLOC alone, chosen for build speed (the
// cut's pass would add a sixth to an LBVH build of the dragon).
template <class T>
[[nodiscard]] bool optimal_wide_cut(const BuildRecipe<T>& recipe) {
    if (recipe.wide_cut != WideCut::automatic) return recipe.wide_cut == WideCut::optimal;
    const bool fast = recipe.builder == BuilderKind::lbvh || recipe.builder == BuilderKind::hlbvh ||
                      recipe.builder == BuilderKind::ploc;
    return !fast || recipe.optimizer != OptimizerKind::none;
}

// The presets (README, docs/building.md):
//   fast:     LBVH over 30-bit Morton codes + SAH leaf collapse: for rebuilds every frame.
//   balanced: binned SAH, 16 bins, leaves of 1-8 (the default).
//   high:     full-sweep SAH + reinsertion: for static scenes traced many times.
template <class T>
[[nodiscard]] BuildRecipe<T> preset(Quality quality) {
    BuildRecipe<T> r;
    switch (quality) {
        case Quality::fast: r.builder = BuilderKind::lbvh; break;
        case Quality::balanced: r.builder = BuilderKind::binned_sah; break;
        case Quality::high:
            r.builder = BuilderKind::sweep_sah;
            r.optimizer = OptimizerKind::reinsertion;
            break;
    }
    return r;
}

namespace detail {
// Whether the builder leaves one primitive per leaf for the SAH leaf collapse to decide.
[[nodiscard]] constexpr bool needs_collapse(BuilderKind k) {
    return k == BuilderKind::lbvh || k == BuilderKind::hlbvh || k == BuilderKind::ploc;
}
// Whether it can make the collapse's decisions as it builds (build_collapsed, the bytes of the separate pass).
[[nodiscard]] constexpr bool collapses_while_building(BuilderKind k) {
    return k == BuilderKind::lbvh || k == BuilderKind::ploc;
}

// The recipe's steps after the builder: the leaf collapse where the builder needs it, then the optimizer.
// The treelet optimizer ends with the collapse itself and works best on one-primitive leaves (Karras &
// Aila restructure before collapsing), so it takes such a builder's tree uncollapsed.
// `collapsed`: the builder has already applied recipe.collapse (collapses_while_building).
template <class T>
[[nodiscard]] BinaryBvh<T> finish_recipe(BinaryBvh<T> bvh, const BuildRecipe<T>& recipe, ThreadPool* pool,
                                         bool collapsed = false) {
    if (recipe.optimizer == OptimizerKind::treelet) {
        typename TreeletOptimizer<T>::Config treelet = recipe.treelet;
        treelet.collapse = recipe.collapse;
        return TreeletOptimizer<T>::optimize(bvh, treelet, pool);
    }
    if (needs_collapse(recipe.builder) && !collapsed) bvh = collapse_leaves(bvh, recipe.collapse, pool);
    if (recipe.optimizer == OptimizerKind::reinsertion)
        bvh = ReinsertionOptimizer<T>::optimize(bvh, recipe.reinsertion, pool);
    return bvh;
}
}  // namespace detail

// Builds over the primitives' boxes as the recipe says. Every builder but spatial_split (which needs
// triangles: build_mesh_bvh runs it) is available here.
template <class T>
[[nodiscard]] BinaryBvh<T> build_bvh(std::span<const Aabb<T>> boxes, const BuildRecipe<T>& recipe,
                                     ThreadPool* pool = nullptr) {
    BinaryBvh<T> bvh;
    // Those that can collapse as they build do, except for the treelet optimizer, which takes one-primitive
    // leaves (a leaf limit of 1 collapses nothing).
    const bool collapsed = detail::collapses_while_building(recipe.builder) && recipe.optimizer != OptimizerKind::treelet;
    const CollapseConfig collapse = collapsed ? recipe.collapse : CollapseConfig{.max_leaf_size = 1};
    switch (recipe.builder) {
        case BuilderKind::binned_sah: bvh = BinnedSahBuilder<T>::build(boxes, recipe.binned_sah, pool); break;
        case BuilderKind::sweep_sah: bvh = SweepSahBuilder<T>::build(boxes, recipe.sweep_sah, pool); break;
        case BuilderKind::lbvh: bvh = LbvhBuilder<T>::build_collapsed(boxes, recipe.lbvh, collapse, pool); break;
        case BuilderKind::ploc: bvh = PlocBuilder<T>::build_collapsed(boxes, recipe.ploc, collapse, pool); break;
        case BuilderKind::hlbvh: bvh = HlbvhBuilder<T>::build(boxes, recipe.hlbvh, pool); break;
        case BuilderKind::spatial_split:
            throw std::invalid_argument("builder spatial_split needs triangles: use build_mesh_bvh");
    }
    return detail::finish_recipe(std::move(bvh), recipe, pool, collapsed);
}

}  // namespace boxwood
