// io/serialize.hpp: round trips trace exactly like the original and give back the same 8-wide form byte for
// byte; version 1 files still load; truncated, corrupted, wrong-version and crafted files (binary and wide
// trees) are refused with a SerializeError naming the field, never a crash.
#include <gtest/gtest.h>

#include <cstdint>
#include <cstring>
#include <algorithm>
#include <filesystem>
#include <fstream>
#include <limits>
#include <optional>
#include <random>
#include <string>
#include <vector>

#include "boxwood/io/serialize.hpp"
#include "boxwood/traverse/batch.hpp"
#include "boxwood/extern_templates.hpp"
#include "oracle.hpp"
#include "scenes.hpp"
#include "tree_check.hpp"

namespace {

using namespace boxwood;
using namespace boxwood::test;
namespace d = boxwood::serialize_detail;

template <class T>
std::vector<Triangle<T>> soup_as(std::size_t n, std::uint32_t seed) {
    std::vector<Triangle<T>> out;
    for (const Triangle<float>& t : make_soup(n, seed))
        out.push_back({{T(t.p0.x), T(t.p0.y), T(t.p0.z)}, {T(t.p1.x), T(t.p1.y), T(t.p1.z)}, {T(t.p2.x), T(t.p2.y), T(t.p2.z)}});
    return out;
}

template <class T>
std::vector<Ray<T>> random_rays(std::size_t n, std::uint32_t seed) {
    std::mt19937 rng(seed);
    std::uniform_real_distribution<T> u(T(-20), T(120));
    std::vector<Ray<T>> rays(n);
    for (auto& r : rays) {
        r.org = {u(rng), u(rng), u(rng)};
        r.dir = Vec3<T>{u(rng), u(rng), u(rng)} - r.org + Vec3<T>{T(1e-3)};
    }
    return rays;
}

template <class T>
bool same_triangles(const std::vector<Triangle<T>>& a, const std::vector<Triangle<T>>& b) {
    return a.size() == b.size() && (a.empty() || std::memcmp(a.data(), b.data(), a.size() * sizeof(Triangle<T>)) == 0);
}

// Traces the same rays through both and requires bit-identical hits.
template <class T>
void expect_same_hits(const MeshBvh<T>& a, const MeshBvh<T>& b, std::size_t n = 2000) {
    const std::vector<Ray<T>> rays = random_rays<T>(n, 7);
    std::vector<Hit<T>> ha(n), hb(n);
    intersect_batch<T>(a.bvh, a.triangles, rays, ha, nullptr);
    intersect_batch<T>(b.bvh, b.triangles, rays, hb, nullptr);
    std::size_t hits = 0;
    for (std::size_t i = 0; i < n; ++i) {
        ASSERT_EQ(std::memcmp(&ha[i].t, &hb[i].t, sizeof(T)), 0) << i;
        ASSERT_EQ(ha[i].prim, hb[i].prim) << i;
        ASSERT_EQ(std::memcmp(&ha[i].u, &hb[i].u, sizeof(T)), 0) << i;
        hits += ha[i].found();
    }
    if (!a.triangles.empty()) {
        EXPECT_GT(hits, 0u);
    }
}

// Rewrites the checksum after a deliberate edit, so that the check under test is the one that fires.
void reseal(std::vector<std::byte>& file) {
    const std::uint32_t c = d::file_checksum(file);
    std::memcpy(file.data() + d::checksum_offset, &c, 4);
}
template <class U>
void put(std::vector<std::byte>& file, std::size_t offset, U value) {
    std::memcpy(file.data() + offset, &value, sizeof(U));
}

template <class T>
bool same_bytes(const std::vector<T>& a, const std::vector<T>& b) {
    return a.size() == b.size() && (a.empty() || std::memcmp(a.data(), b.data(), a.size() * sizeof(T)) == 0);
}
bool same_wide(const WideMeshBvh<WideNode<8>>& a, const WideMeshBvh<WideNode<8>>& b) {
    return same_bytes(a.nodes, b.nodes) && same_bytes(a.blocks, b.blocks);
}

// The loaded mesh's own ray queries (the wide kernels for float) give the original's hits, bit for bit.
void expect_same_mesh_hits(const MeshBvh<float>& a, const MeshBvh<float>& b, std::size_t n = 2000) {
    std::vector<Ray<float>> rays = random_rays<float>(n, 8);
    // Half of them aimed at a triangle's centre, so that meshes of any size and place are hit.
    for (std::size_t i = 0; i < rays.size() && !a.triangles.empty(); i += 2)
        rays[i].dir = a.triangles[(i * 7919) % a.triangles.size()].centroid() - rays[i].org;
    std::size_t hits = 0;
    for (const Ray<float>& r : rays) {
        const Hit<float> ha = intersect(a, r), hb = intersect(b, r);
        ASSERT_EQ(std::memcmp(&ha.t, &hb.t, sizeof(float)), 0);
        ASSERT_EQ(ha.prim, hb.prim);
        ASSERT_EQ(std::memcmp(&ha.u, &hb.u, sizeof(float)), 0);
        ASSERT_EQ(std::memcmp(&ha.v, &hb.v, sizeof(float)), 0);
        ASSERT_EQ(occluded(a, r), occluded(b, r));
        hits += ha.found();
    }
    if (!a.triangles.empty()) {
        EXPECT_GT(hits, 0u);
    }
}

// A version 1 file for `mesh`, written from the layout in io/serialize.hpp's comment (128-byte header, no wide
// arrays), as boxwood before format version 2 wrote it.
template <class T>
std::vector<std::byte> write_v1(const MeshBvh<T>& mesh, std::string_view metadata = {}) {
    const std::vector<std::byte> v2 = serialize_mesh_bvh(mesh);  // the binary arrays, already laid out
    auto section = [&](std::size_t field_offset) {
        std::uint64_t at = 0, bytes = 0;
        std::memcpy(&at, v2.data() + field_offset, 8);
        std::memcpy(&bytes, v2.data() + field_offset + 8, 8);
        return std::span<const std::byte>(v2).subspan(at, bytes);
    };
    const std::span<const std::byte> arrays[] = {section(64), section(80), section(96)};
    std::vector<std::byte> f(128, std::byte{0});
    std::memcpy(f.data(), v2.data(), 64);  // magic .. counts: the same fields
    put<std::uint32_t>(f, 8, 1);
    put<std::uint32_t>(f, 12, 128);
    for (std::size_t k = 0; k < 3; ++k) {
        f.resize((f.size() + 63) / 64 * 64, std::byte{0});
        put<std::uint64_t>(f, 64 + 16 * k, f.size());
        put<std::uint64_t>(f, 72 + 16 * k, arrays[k].size());
        f.insert(f.end(), arrays[k].begin(), arrays[k].end());
    }
    f.resize((f.size() + 63) / 64 * 64, std::byte{0});
    put<std::uint64_t>(f, 112, f.size());
    put<std::uint32_t>(f, 120, std::uint32_t(metadata.size()));
    for (char c : metadata) f.push_back(std::byte(c));
    reseal(f);
    return f;
}

// The error's field for loading `file` as T, or "" when it loads.
template <class T>
std::string failing_field(std::span<const std::byte> file) {
    try {
        (void)deserialize_mesh_bvh<T>(file);
        return "";
    } catch (const SerializeError& e) {
        EXPECT_NE(std::string(e.what()).find(e.field()), std::string::npos) << "message must name the field: " << e.what();
        return e.field();
    }
}

MeshBvh<float> small_mesh() { return build_mesh_bvh<float>(make_soup(300, 3)); }

template <class T>
class SerializeRoundTrip : public ::testing::Test {};
using Scalars = ::testing::Types<float, double>;
TYPED_TEST_SUITE(SerializeRoundTrip, Scalars);

TYPED_TEST(SerializeRoundTrip, EveryBuilderTracesExactlyLikeTheOriginal) {
    using T = TypeParam;
    const std::vector<Triangle<T>> tris = soup_as<T>(3000, 11);
    for (const auto& [kind, name] : builder_names) {
        BuildRecipe<T> recipe;
        recipe.builder = kind;
        const MeshBvh<T> mesh = build_mesh_bvh<T>(tris, recipe);
        const std::string meta = "{\"builder\": \"" + std::string(name) + "\"}";
        const std::vector<std::byte> file = serialize_mesh_bvh(mesh, meta);
        const LoadedMeshBvh<T> back = deserialize_mesh_bvh<T>(file);
        EXPECT_TRUE(same_tree(mesh.bvh, back.mesh.bvh)) << name;
        EXPECT_TRUE(same_triangles(mesh.triangles, back.mesh.triangles)) << name;
        EXPECT_EQ(back.metadata, meta);
        expect_same_hits(mesh, back.mesh);
        if constexpr (std::is_same_v<T, float>) {
            // The wide form comes back byte for byte, and is what refresh_wide makes of the loaded tree.
            ASSERT_FALSE(mesh.wide.empty());
            EXPECT_TRUE(same_wide(mesh.wide, back.mesh.wide)) << name;
            MeshBvh<float> fresh = back.mesh;
            refresh_wide(fresh, nullptr, true, optimal_wide_cut(recipe));
            EXPECT_TRUE(same_wide(fresh.wide, back.mesh.wide)) << name;
            expect_same_mesh_hits(mesh, back.mesh);
        } else {
            EXPECT_TRUE(back.mesh.wide.empty());
        }
        // Identical trees give identical files (the double node's padding is written as zeros).
        EXPECT_EQ(serialize_mesh_bvh(back.mesh, back.metadata), file) << name;
    }
}

// Trees rewritten by the optimizers round trip too.
TYPED_TEST(SerializeRoundTrip, OptimizedTreesRoundTrip) {
    using T = TypeParam;
    const std::vector<Triangle<T>> tris = soup_as<T>(3000, 12);
    for (const OptimizerKind opt : {OptimizerKind::reinsertion, OptimizerKind::treelet}) {
        BuildRecipe<T> recipe;
        recipe.optimizer = opt;
        const MeshBvh<T> mesh = build_mesh_bvh<T>(tris, recipe);
        const std::vector<std::byte> file = serialize_mesh_bvh(mesh);
        const LoadedMeshBvh<T> back = deserialize_mesh_bvh<T>(file);
        EXPECT_TRUE(same_tree(mesh.bvh, back.mesh.bvh));
        expect_same_hits(mesh, back.mesh);
        if constexpr (std::is_same_v<T, float>) {
            EXPECT_TRUE(same_wide(mesh.wide, back.mesh.wide));
            expect_same_mesh_hits(mesh, back.mesh);
        }
        EXPECT_EQ(serialize_mesh_bvh(back.mesh), file);
    }
}

TYPED_TEST(SerializeRoundTrip, HeaderAndAlignment) {
    using T = TypeParam;
    const MeshBvh<T> mesh = build_mesh_bvh<T>(soup_as<T>(100, 1));
    const std::vector<std::byte> file = serialize_mesh_bvh(mesh, "abc");
    const FileInfo info = read_file_info(file);
    EXPECT_EQ(info.version, 2u);
    EXPECT_EQ(info.scalar, scalar_type_of<T>);
    EXPECT_EQ(info.node_count, mesh.bvh.nodes.size());
    EXPECT_EQ(info.triangle_count, 100u);
    EXPECT_EQ(info.metadata_bytes, 3u);
    EXPECT_EQ(info.file_bytes, file.size());
    for (const d::Field* f : {&d::f_nodes_offset, &d::f_prim_ids_offset, &d::f_triangles_offset,
                              &d::f_wide_nodes_offset, &d::f_blocks_offset, &d::f_metadata_offset})
        EXPECT_EQ(d::read<std::uint64_t>(file, *f) % 64, 0u) << f->name;
    EXPECT_EQ(d::read<std::uint32_t>(file, d::f_header_bytes), 192u);
    // The wide form is stored for float trees only; double trees have a zero wide header.
    constexpr bool f32 = std::is_same_v<T, float>;
    EXPECT_EQ(info.wide_layout, f32 ? 1u : 0u);
    EXPECT_EQ(info.wide_node_count, mesh.wide.nodes.size());
    EXPECT_EQ(info.block_count, mesh.wide.blocks.size());
    EXPECT_EQ(d::read<std::uint32_t>(file, d::f_wide_node_bytes), f32 ? 224u : 0u);
    EXPECT_EQ(d::read<std::uint32_t>(file, d::f_block_bytes), f32 ? 160u : 0u);
    EXPECT_EQ(d::read<std::uint64_t>(file, d::f_wide_nodes_bytes), mesh.wide.nodes.size() * 224);
    EXPECT_EQ(d::read<std::uint64_t>(file, d::f_blocks_bytes), mesh.wide.blocks.size() * 160);
    if (f32) {
        EXPECT_GT(info.wide_node_count, 0u);
    }
    // A float32 file is not a float64 tree, and the other way round.
    using Other = std::conditional_t<std::is_same_v<T, float>, double, float>;
    EXPECT_EQ(failing_field<Other>(file), "scalar");
}

TYPED_TEST(SerializeRoundTrip, EmptyAndSingleTriangleMeshes) {
    using T = TypeParam;
    const MeshBvh<T> empty;
    const LoadedMeshBvh<T> e = deserialize_mesh_bvh<T>(serialize_mesh_bvh(empty));
    EXPECT_TRUE(e.mesh.bvh.empty() && e.mesh.triangles.empty() && e.metadata.empty());
    const std::vector<Triangle<T>> one{{{0, 0, 0}, {1, 0, 0}, {0, 1, 0}}};
    const MeshBvh<T> mesh = build_mesh_bvh<T>(one);
    const LoadedMeshBvh<T> back = deserialize_mesh_bvh<T>(serialize_mesh_bvh(mesh));
    EXPECT_TRUE(same_tree(mesh.bvh, back.mesh.bvh));
    EXPECT_TRUE(same_wide(mesh.wide, back.mesh.wide));
    EXPECT_EQ(back.mesh.wide.empty(), (!std::is_same_v<T, float>));
    Ray<T> r;
    r.org = {T(0.25), T(0.25), T(-1)};
    r.dir = {0, 0, 1};
    EXPECT_EQ(intersect<T>(back.mesh.bvh, back.mesh.triangles, r).prim, 0u);
    EXPECT_EQ(intersect<T>(back.mesh, r).prim, 0u);  // the wide path for float
}

TEST(Serialize, DegenerateTrianglesAndHugeTinyMixRoundTrip) {
    std::vector<Triangle<float>> tris = make_soup(200, 5);
    tris.push_back({{1, 1, 1}, {1, 1, 1}, {1, 1, 1}});        // a point
    tris.push_back({{0, 0, 0}, {1, 1, 1}, {2, 2, 2}});        // collinear
    tris.push_back({{-1e30f, 0, 0}, {1e30f, 0, 0}, {0, 1e30f, 0}});  // huge
    tris.push_back({{5, 5, 5}, {5.00001f, 5, 5}, {5, 5.00001f, 5}});  // tiny
    const MeshBvh<float> mesh = build_mesh_bvh<float>(tris);
    const LoadedMeshBvh<float> back = deserialize_mesh_bvh<float>(serialize_mesh_bvh(mesh));
    EXPECT_TRUE(same_tree(mesh.bvh, back.mesh.bvh));
    EXPECT_TRUE(same_wide(mesh.wide, back.mesh.wide));
    expect_same_hits(mesh, back.mesh);
    expect_same_mesh_hits(mesh, back.mesh);
}

TEST(Serialize, SharedMeshRoundTripsThroughAFile) {
    const auto shared = load_shared("spot");
    if (!shared) GTEST_SKIP() << "shared mesh spot not present";
    const MeshBvh<float> mesh = build_mesh_bvh<float>(shared->triangles());
    const std::filesystem::path path = std::filesystem::temp_directory_path() / ("boxwood_serialize_" + std::to_string(::getpid()) + ".bvh");
    save_mesh_bvh(path, mesh, "spot");
    const LoadedMeshBvh<float> back = load_mesh_bvh<float>(path);
    std::filesystem::remove(path);
    EXPECT_EQ(back.metadata, "spot");
    EXPECT_TRUE(same_tree(mesh.bvh, back.mesh.bvh));
    EXPECT_TRUE(same_wide(mesh.wide, back.mesh.wide));
    expect_same_hits(mesh, back.mesh);
    expect_same_mesh_hits(mesh, back.mesh);
    // The loaded tree still agrees with the oracle (not merely with the original), on both paths.
    const std::vector<Triangle<float>> caller_order = shared->triangles();
    for (const Ray<float>& r : random_rays<float>(50, 9)) {
        EXPECT_EQ(compare_with_oracle<float>(caller_order, r, intersect<float>(back.mesh.bvh, back.mesh.triangles, r)), "");
        EXPECT_EQ(compare_with_oracle<float>(caller_order, r, intersect(back.mesh, r)), "");
    }
}

TEST(Serialize, MissingFileIsAnOsError) {
    EXPECT_THROW((void)load_mesh_bvh<float>("/nonexistent/boxwood.bvh"), std::runtime_error);
}

TEST(Serialize, Crc32cMatchesTheStandardCheckValueInBothImplementations) {
    const std::string text = "123456789";
    const auto* p = reinterpret_cast<const std::uint8_t*>(text.data());
    EXPECT_EQ(~d::crc32c_software(d::crc32c_init, p, text.size()), 0xE3069283u);
    EXPECT_EQ(~d::crc32c_update(d::crc32c_init, std::as_bytes(std::span(text))), 0xE3069283u);
    std::vector<std::uint8_t> big(100003);
    std::mt19937 rng(4);
    for (auto& b : big) b = std::uint8_t(rng());
    EXPECT_EQ(d::crc32c_software(d::crc32c_init, big.data(), big.size()),
              d::crc32c_update(d::crc32c_init, std::as_bytes(std::span(big))));
    // The hardware path's three interleaved stripes: lengths about multiples of 3 * crc_stripe, odd starts,
    // and a running CRC continued across calls.
    for (const std::size_t n : {std::size_t{0}, std::size_t{7}, std::size_t{3 * 4096 - 1}, std::size_t{3 * 4096},
                                std::size_t{3 * 4096 + 1}, std::size_t{6 * 4096 + 13}, std::size_t{99991}})
        for (const std::size_t start : {0, 1, 5}) {
            const auto* q = big.data() + start;
            const std::uint32_t sw = d::crc32c_software(d::crc32c_init, q, n);
            EXPECT_EQ(sw, d::crc32c_update(d::crc32c_init, std::as_bytes(std::span(q, n)))) << n << " " << start;
            const std::size_t half = n / 3;
            const std::uint32_t two = d::crc32c_update(d::crc32c_update(d::crc32c_init, std::as_bytes(std::span(q, half))),
                                                       std::as_bytes(std::span(q + half, n - half)));
            EXPECT_EQ(sw, two) << n << " " << start;
        }
}

// ---- refusals ----

TEST(SerializeRefuses, TruncationInsideEveryHeaderFieldNamesThatField) {
    const std::vector<std::byte> file = serialize_mesh_bvh(small_mesh(), "meta");
    const d::Field fields[] = {d::f_magic, d::f_version, d::f_header_bytes, d::f_byte_order, d::f_scalar,
                               d::f_layout, d::f_node_bytes, d::f_triangle_bytes, d::f_reserved, d::f_node_count,
                               d::f_prim_id_count, d::f_triangle_count, d::f_nodes_offset, d::f_nodes_bytes,
                               d::f_prim_ids_offset, d::f_prim_ids_bytes, d::f_triangles_offset,
                               d::f_triangles_bytes, d::f_metadata_offset, d::f_metadata_bytes, d::f_checksum,
                               d::f_wide_layout, d::f_wide_node_bytes, d::f_block_bytes, d::f_wide_reserved,
                               d::f_wide_node_count, d::f_block_count, d::f_wide_nodes_offset, d::f_wide_nodes_bytes,
                               d::f_blocks_offset, d::f_blocks_bytes};
    std::size_t covered = 0;
    for (const d::Field& f : fields) {
        EXPECT_EQ(f.offset, covered) << f.name << ": fields must tile the header";
        covered = f.offset + f.size;
        for (std::size_t cut = f.offset; cut < f.offset + f.size; ++cut) {
            // A copy of exactly `cut` bytes, so ASan sees any read past the end.
            const std::vector<std::byte> part(file.begin(), file.begin() + std::ptrdiff_t(cut));
            EXPECT_EQ(failing_field<float>(part), f.name) << "cut at " << cut;
            if (cut >= 8) {
                EXPECT_THROW((void)read_file_info(part), SerializeError);
            }
        }
    }
    EXPECT_EQ(covered, std::size_t{d::header_bytes});
}

TEST(SerializeRefuses, TruncationAnywhereInThePayloadIsReported) {
    const std::vector<std::byte> file = serialize_mesh_bvh(small_mesh(), "meta");
    std::mt19937 rng(1);
    std::vector<std::size_t> cuts{d::header_bytes, file.size() - 1};
    for (int i = 0; i < 200; ++i) cuts.push_back(d::header_bytes + rng() % (file.size() - d::header_bytes));
    for (std::size_t cut : cuts) {
        const std::vector<std::byte> part(file.begin(), file.begin() + std::ptrdiff_t(cut));
        EXPECT_EQ(failing_field<float>(part), "file_bytes") << "cut at " << cut;
    }
    // Inside each array, the wide ones included: at its first byte, its middle and its last byte.
    for (const d::Field* f : {&d::f_nodes_offset, &d::f_prim_ids_offset, &d::f_triangles_offset,
                              &d::f_wide_nodes_offset, &d::f_blocks_offset, &d::f_metadata_offset}) {
        const std::uint64_t at = d::read<std::uint64_t>(file, *f);
        const std::uint64_t bytes = f == &d::f_metadata_offset ? d::read<std::uint32_t>(file, d::f_metadata_bytes)
                                                                : d::read<std::uint64_t>(file, d::Field{"", f->offset + 8, 8});
        ASSERT_GT(bytes, 1u) << f->name;
        for (const std::uint64_t cut : {at, at + bytes / 2, at + bytes - 1}) {
            const std::vector<std::byte> part(file.begin(), file.begin() + std::ptrdiff_t(cut));
            EXPECT_EQ(failing_field<float>(part), "file_bytes") << f->name << " cut at " << cut;
        }
    }
    std::vector<std::byte> longer = file;
    longer.push_back(std::byte{0});
    EXPECT_EQ(failing_field<float>(longer), "file_bytes");
}

TEST(SerializeRefuses, EveryRandomBitFlipIsCaught) {
    for (const bool f64 : {false, true}) {
        const std::vector<std::byte> file = f64 ? serialize_mesh_bvh(build_mesh_bvh<double>(soup_as<double>(200, 2)), "m")
                                                : serialize_mesh_bvh(small_mesh(), "m");
        std::mt19937 rng(f64 ? 2 : 3);
        for (int trial = 0; trial < 3000; ++trial) {
            std::vector<std::byte> bad = file;
            const std::size_t at = trial < int(d::header_bytes) * 8 ? std::size_t(trial / 8) : rng() % bad.size();  // every header byte, then anywhere
            bad[at] ^= std::byte(1u << (trial % 8));
            const std::string field = f64 ? failing_field<double>(bad) : failing_field<float>(bad);
            EXPECT_NE(field, "") << "flip at byte " << at << " went unnoticed";
        }
        // Two flips that cancel in a weak sum are still caught by the CRC.
        std::vector<std::byte> bad = file;
        bad[200] ^= std::byte{1};
        bad[201] ^= std::byte{1};
        EXPECT_EQ(f64 ? failing_field<double>(bad) : failing_field<float>(bad), "checksum");
    }
}

TEST(SerializeRefuses, WrongMagicVersionByteOrderAndScalarNameTheField) {
    const std::vector<std::byte> good = serialize_mesh_bvh(small_mesh());
    auto edited = [&](auto edit) {
        std::vector<std::byte> f = good;
        edit(f);
        reseal(f);
        return failing_field<float>(f);
    };
    EXPECT_EQ(edited([](auto& f) { f[0] = std::byte{'X'}; }), "magic");
    EXPECT_EQ(failing_field<float>(std::vector<std::byte>(3, std::byte{0})), "magic");       // not ours at all
    EXPECT_EQ(failing_field<float>(std::span<const std::byte>(good).first(3)), "magic");     // our magic, cut short
    EXPECT_EQ(failing_field<float>(std::span<const std::byte>{}), "magic");
    EXPECT_EQ(edited([](auto& f) { put<std::uint32_t>(f, 8, 3); }), "version");
    EXPECT_EQ(edited([](auto& f) { put<std::uint32_t>(f, 8, 1); }), "header_bytes");  // a version 1 header is 128 bytes
    EXPECT_EQ(edited([](auto& f) { put<std::uint32_t>(f, 8, 0); }), "version");
    EXPECT_EQ(edited([](auto& f) { put<std::uint32_t>(f, 12, 64); }), "header_bytes");
    EXPECT_EQ(edited([](auto& f) { put<std::uint32_t>(f, 16, 0x04030201u); }), "byte_order");
    EXPECT_EQ(edited([](auto& f) { put<std::uint32_t>(f, 20, 3); }), "scalar");
    EXPECT_EQ(edited([](auto& f) { put<std::uint32_t>(f, 20, 2); }), "node_bytes");  // claims double, sizes are float's
    EXPECT_EQ(edited([](auto& f) { put<std::uint32_t>(f, 24, 8); }), "layout");
    EXPECT_EQ(edited([](auto& f) { put<std::uint32_t>(f, 36, 1); }), "reserved");
    EXPECT_EQ(edited([](auto& f) { put<std::uint64_t>(f, 56, 1ull << 40); }), "triangle_count");
    EXPECT_EQ(edited([](auto& f) { put<std::uint64_t>(f, 48, 7); }), "prim_id_count");
    EXPECT_EQ(edited([](auto& f) { put<std::uint64_t>(f, 40, 100000); }), "node_count");
    EXPECT_EQ(edited([](auto& f) { put<std::uint64_t>(f, 40, 0); }), "node_count");
    EXPECT_EQ(edited([](auto& f) { put<std::uint64_t>(f, 64, 130); }), "nodes.offset");
    EXPECT_EQ(edited([](auto& f) { put<std::uint64_t>(f, 64, 0); }), "nodes.offset");
    EXPECT_EQ(edited([](auto& f) { put<std::uint64_t>(f, 72, 32); }), "nodes.bytes");
    EXPECT_EQ(edited([](auto& f) { put<std::uint64_t>(f, 80, 1ull << 61); }), "prim_ids.offset");
    EXPECT_EQ(edited([](auto& f) { put<std::uint64_t>(f, 112, ~0ull); }), "metadata.offset");
    // Version 2's wide header.
    EXPECT_EQ(edited([](auto& f) { put<std::uint32_t>(f, 128, 2); }), "wide_layout");
    EXPECT_EQ(edited([](auto& f) { put<std::uint32_t>(f, 132, 112); }), "wide_node_bytes");
    EXPECT_EQ(edited([](auto& f) { put<std::uint32_t>(f, 136, 0); }), "block_bytes");
    EXPECT_EQ(edited([](auto& f) { put<std::uint32_t>(f, 140, 1); }), "wide_reserved");
    EXPECT_EQ(edited([](auto& f) { put<std::uint64_t>(f, 144, 0); }), "wide_node_count");
    EXPECT_EQ(edited([](auto& f) { put<std::uint64_t>(f, 144, 1ull << 40); }), "wide_node_count");
    EXPECT_EQ(edited([](auto& f) { put<std::uint64_t>(f, 152, 0); }), "block_count");
    EXPECT_EQ(edited([](auto& f) { put<std::uint64_t>(f, 152, 301); }), "block_count");  // more blocks than triangles
    EXPECT_EQ(edited([](auto& f) { put<std::uint64_t>(f, 152, d::read<std::uint64_t>(f, d::f_block_count) - 1); }), "blocks.bytes");
    EXPECT_EQ(edited([](auto& f) { put<std::uint64_t>(f, 160, 136); }), "wide_nodes.offset");
    EXPECT_EQ(edited([](auto& f) { put<std::uint64_t>(f, 168, 224); }), "wide_nodes.bytes");
    EXPECT_EQ(edited([](auto& f) { put<std::uint64_t>(f, 176, 1ull << 40); }), "blocks.offset");
    EXPECT_EQ(edited([](auto& f) { put<std::uint64_t>(f, 176, d::read<std::uint64_t>(f, d::f_wide_nodes_offset)); }), "blocks.offset");
    // The checksum itself: a wrong value is a checksum error.
    std::vector<std::byte> f = good;
    f[d::checksum_offset] ^= std::byte{0x80};
    EXPECT_EQ(failing_field<float>(f), "checksum");
}

TEST(SerializeRefuses, CraftedTreesThatWouldReadOutOfBounds) {
    const MeshBvh<float> mesh = small_mesh();
    const std::size_t nodes_at = d::read<std::uint64_t>(serialize_mesh_bvh(mesh), d::f_nodes_offset);
    auto with = [&](auto edit) {
        MeshBvh<float> m = mesh;
        edit(m);
        // Serialize refuses nothing structural, so the crafted file is well formed but for the tree.
        std::vector<std::byte> f = serialize_mesh_bvh(m);
        return failing_field<float>(f);
    };
    ASSERT_FALSE(mesh.bvh.nodes[0].is_leaf());
    EXPECT_EQ(with([](MeshBvh<float>& m) { m.bvh.nodes[0].index = std::uint32_t(m.bvh.nodes.size() - 1); }), "nodes");
    EXPECT_EQ(with([](MeshBvh<float>& m) { m.bvh.nodes[0].index = 0; }), "nodes");  // the root as its own child
    EXPECT_EQ(with([](MeshBvh<float>& m) {
        for (auto& n : m.bvh.nodes)
            if (n.is_leaf()) { n.prim_count = 1000; break; }
    }), "nodes");
    EXPECT_EQ(with([](MeshBvh<float>& m) {  // two inner nodes sharing children: a DAG
        std::uint32_t first = 0;
        for (std::uint32_t i = 1; i < m.bvh.nodes.size(); ++i)
            if (!m.bvh.nodes[i].is_leaf()) {
                if (first == 0) first = i;
                else { m.bvh.nodes[i].index = m.bvh.nodes[first].index; break; }
            }
    }), "nodes");
    EXPECT_EQ(with([](MeshBvh<float>& m) { m.bvh.prim_ids[5] = 300; }), "prim_ids");
    EXPECT_EQ(with([](MeshBvh<float>& m) { m.bvh.prim_ids[5] = m.bvh.prim_ids[6]; }), "");  // repeats: spatial splits
    // A chain deeper than the traversal stack: leaves hang off a spine of 70 inner nodes.
    {
        MeshBvh<float> m;
        const std::size_t spine = 70;
        m.triangles.assign(spine + 1, Triangle<float>{{0, 0, 0}, {1, 0, 0}, {0, 1, 0}});
        for (std::uint32_t i = 0; i <= spine; ++i) m.bvh.prim_ids.push_back(i);
        m.bvh.nodes.resize(2 * spine + 1);
        // node 0 -> children 1 (leaf), 2 (inner) -> children 3 (leaf), 4 (inner) ...
        for (std::uint32_t i = 0, leaf = 0; i < spine; ++i) {
            const std::uint32_t at = i == 0 ? 0 : 2 * i;
            m.bvh.nodes[at].index = 2 * i + 1;
            m.bvh.nodes[2 * i + 1].index = leaf++;
            m.bvh.nodes[2 * i + 1].prim_count = 1;
            if (i + 1 == spine) {
                m.bvh.nodes[2 * i + 2].index = leaf;
                m.bvh.nodes[2 * i + 2].prim_count = 1;
            }
        }
        EXPECT_EQ(failing_field<float>(serialize_mesh_bvh(m)), "nodes");
    }
    (void)nodes_at;
}

// ---- version 1 files and trees without a stored wide form ----

TYPED_TEST(SerializeRoundTrip, VersionOneFilesStillLoad) {
    using T = TypeParam;
    const MeshBvh<T> mesh = build_mesh_bvh<T>(soup_as<T>(2000, 21));
    const std::vector<std::byte> v1 = write_v1(mesh, "old");
    ASSERT_EQ(read_file_info(v1).version, 1u);
    const LoadedMeshBvh<T> back = deserialize_mesh_bvh<T>(v1);
    EXPECT_EQ(back.metadata, "old");
    EXPECT_TRUE(same_tree(mesh.bvh, back.mesh.bvh));
    EXPECT_TRUE(same_triangles(mesh.triangles, back.mesh.triangles));
    EXPECT_TRUE(same_wide(mesh.wide, back.mesh.wide));  // rebuilt at load, the same as built (empty for double)
    expect_same_hits(mesh, back.mesh);
    if constexpr (std::is_same_v<T, float>) expect_same_mesh_hits(mesh, back.mesh);
    // Saving it again writes version 2, which loads to the same tree.
    const std::vector<std::byte> v2 = serialize_mesh_bvh(back.mesh, back.metadata);
    EXPECT_EQ(read_file_info(v2).version, 2u);
    EXPECT_EQ(v2, serialize_mesh_bvh(mesh, "old"));
}

TEST(SerializeVersionOne, TruncationAndDamageAreStillRefused) {
    const std::vector<std::byte> v1 = write_v1(small_mesh(), "meta");
    const d::Field fields[] = {d::f_magic, d::f_version, d::f_header_bytes, d::f_byte_order, d::f_scalar,
                               d::f_layout, d::f_node_bytes, d::f_triangle_bytes, d::f_reserved, d::f_node_count,
                               d::f_prim_id_count, d::f_triangle_count, d::f_nodes_offset, d::f_nodes_bytes,
                               d::f_prim_ids_offset, d::f_prim_ids_bytes, d::f_triangles_offset,
                               d::f_triangles_bytes, d::f_metadata_offset, d::f_metadata_bytes, d::f_checksum};
    for (const d::Field& f : fields)
        for (std::size_t cut = f.offset; cut < f.offset + f.size; ++cut) {
            const std::vector<std::byte> part(v1.begin(), v1.begin() + std::ptrdiff_t(cut));
            EXPECT_EQ(failing_field<float>(part), f.name) << "cut at " << cut;
        }
    EXPECT_EQ(failing_field<float>(std::span<const std::byte>(v1).first(v1.size() - 1)), "file_bytes");
    std::mt19937 rng(9);
    for (int trial = 0; trial < 500; ++trial) {
        std::vector<std::byte> bad = v1;
        bad[rng() % bad.size()] ^= std::byte(1u << (trial % 8));
        EXPECT_NE(failing_field<float>(bad), "");
    }
    std::vector<std::byte> wrong = v1;
    put<std::uint32_t>(wrong, 12, 192);  // a version 1 file with a version 2 header size
    reseal(wrong);
    EXPECT_EQ(failing_field<float>(wrong), "header_bytes");
}

TEST(Serialize, AFloatTreeWithoutItsWideFormGetsItRebuiltAtLoad) {
    BuildRecipe<float> recipe;
    recipe.wide = false;
    const MeshBvh<float> mesh = build_mesh_bvh<float>(make_soup(1000, 6), recipe);
    ASSERT_TRUE(mesh.wide.empty());
    const std::vector<std::byte> file = serialize_mesh_bvh(mesh);
    const FileInfo info = read_file_info(file);
    EXPECT_EQ(info.wide_layout, 0u);
    EXPECT_EQ(info.wide_node_count, 0u);
    EXPECT_EQ(info.block_count, 0u);
    const LoadedMeshBvh<float> back = deserialize_mesh_bvh<float>(file);
    MeshBvh<float> expected = mesh;
    refresh_wide(expected);
    EXPECT_FALSE(back.mesh.wide.empty());
    EXPECT_TRUE(same_wide(expected.wide, back.mesh.wide));
    expect_same_mesh_hits(expected, back.mesh);
}

TEST(Serialize, DoubleTreesStoreNoWideForm) {
    const MeshBvh<double> mesh = build_mesh_bvh<double>(soup_as<double>(500, 7));
    std::vector<std::byte> file = serialize_mesh_bvh(mesh, "d");
    for (const d::Field* f : {&d::f_wide_layout, &d::f_wide_node_bytes, &d::f_block_bytes, &d::f_wide_reserved})
        EXPECT_EQ(d::read<std::uint32_t>(file, *f), 0u) << f->name;
    for (const d::Field* f : {&d::f_wide_node_count, &d::f_block_count, &d::f_wide_nodes_bytes, &d::f_blocks_bytes})
        EXPECT_EQ(d::read<std::uint64_t>(file, *f), 0u) << f->name;
    const LoadedMeshBvh<double> back = deserialize_mesh_bvh<double>(file);
    EXPECT_TRUE(back.mesh.wide.empty());
    EXPECT_TRUE(same_tree(mesh.bvh, back.mesh.bvh));
    expect_same_hits(mesh, back.mesh);
    // A double file claiming a wide form is refused.
    put<std::uint32_t>(file, 128, 1);
    reseal(file);
    EXPECT_EQ(failing_field<double>(file), "wide_layout");
}

// ---- the stored wide form: damaged or crafted ----

// Flips in the wide arrays: without a new checksum every one is a checksum error; with one (a file damaged
// before it was sealed, or crafted) it loads or is refused with a SerializeError, never a crash (this test
// runs under ASan and UBSan too), and a file that loads can be traced.
TEST(SerializeRefuses, FlipsInTheWideArraysWithAndWithoutAValidChecksum) {
    const MeshBvh<float> mesh = small_mesh();
    const std::vector<std::byte> file = serialize_mesh_bvh(mesh);
    const std::uint64_t wide_at = d::read<std::uint64_t>(file, d::f_wide_nodes_offset);
    const std::uint64_t end = d::read<std::uint64_t>(file, d::f_blocks_offset) + d::read<std::uint64_t>(file, d::f_blocks_bytes);
    const std::vector<Ray<float>> rays = random_rays<float>(200, 3);
    std::mt19937 rng(11);
    std::size_t loaded = 0, refused = 0;
    for (int trial = 0; trial < 3000; ++trial) {
        std::vector<std::byte> bad = file;
        const std::size_t at = wide_at + rng() % (end - wide_at);
        bad[at] ^= std::byte(1u << (rng() % 8));
        if (trial < 300) {
            EXPECT_EQ(failing_field<float>(bad), "checksum") << "flip at " << at;
            continue;
        }
        reseal(bad);
        try {
            const LoadedMeshBvh<float> back = deserialize_mesh_bvh<float>(bad);
            ++loaded;
            for (const Ray<float>& r : rays) {
                const Hit<float> h = intersect(back.mesh, r);
                EXPECT_TRUE(!h.found() || h.prim < mesh.triangles.size());
                (void)occluded(back.mesh, r);
            }
        } catch (const SerializeError& e) {
            ++refused;
            EXPECT_TRUE(e.field() == "wide_nodes" || e.field() == "blocks") << e.what();
        }
    }
    EXPECT_GT(loaded, 0u);   // a flipped low bit of a box or vertex still makes a valid tree
    EXPECT_GT(refused, 0u);  // a flipped child word, count or id does not
}

// Every structural rule of the wide tree, broken one at a time on a valid tree (serialize refuses nothing
// structural, so the file is well formed and correctly checksummed but for the edit).
TEST(SerializeRefuses, CraftedWideTreesThatWouldReadOutOfBounds) {
    // The greedy cut, whose nodes below the root have empty lanes (the optimal one may fill every lane).
    MeshBvh<float> mesh = build_mesh_bvh<float>(make_soup(2000, 13));
    refresh_wide(mesh, nullptr, true, false);
    const auto& w = mesh.wide;
    ASSERT_GT(w.nodes.size(), 3u);
    auto with = [&](auto edit) {
        MeshBvh<float> m = mesh;
        edit(m.wide);
        return failing_field<float>(serialize_mesh_bvh(m));
    };
    // The lanes of each kind, found in the built tree.
    struct LaneAt {
        std::size_t node = 0, lane = 0;
    };
    std::optional<LaneAt> inner, leaf, empty;
    for (std::size_t i = 0; i < w.nodes.size(); ++i)
        for (std::size_t l = 0; l < 8; ++l) {
            const std::uint32_t c = w.nodes[i].child[l];
            if (c == wide::empty_child) { if (!empty) empty = LaneAt{i, l}; }
            else if (wide::is_leaf(c)) { if (!leaf) leaf = LaneAt{i, l}; }
            else if (!inner && i > 0) inner = LaneAt{i, l};
        }
    ASSERT_TRUE(inner && leaf && empty);
    const std::uint32_t n = std::uint32_t(w.nodes.size()), nb = std::uint32_t(w.blocks.size());
    auto child = [](WideMeshBvh<WideNode<8>>& x, const LaneAt& at) -> std::uint32_t& { return x.nodes[at.node].child[at.lane]; };

    EXPECT_EQ(with([](auto&) {}), "");
    // Inner child words.
    EXPECT_EQ(with([&](auto& x) { child(x, *inner) = n; }), "wide_nodes");                // past the array
    EXPECT_EQ(with([&](auto& x) { child(x, *inner) = 0x7FFFFFFFu; }), "wide_nodes");
    EXPECT_EQ(with([&](auto& x) { child(x, *inner) = 0; }), "wide_nodes");                // the root as a child
    EXPECT_EQ(with([&](auto& x) { child(x, *inner) = std::uint32_t(inner->node); }), "wide_nodes");  // itself
    EXPECT_EQ(with([&](auto& x) {                                                         // two parents
        for (std::size_t l = 0; l < 8; ++l)
            if (x.nodes[0].child[l] != child(x, *inner) && !wide::is_leaf(x.nodes[0].child[l])) {
                x.nodes[0].child[l] = child(x, *inner);
                return;
            }
        x.nodes[0].child[0] = child(x, *inner);
    }), "wide_nodes");
    EXPECT_EQ(with([&](auto& x) {  // a node nobody points to: its parent's lane emptied (box too)
        x.nodes[inner->node].clear(inner->lane);
    }), "wide_nodes");
    // Leaf words.
    EXPECT_EQ(with([&](auto& x) { child(x, *leaf) = wide::leaf_word(nb - 1, 2); }), "wide_nodes");   // past the blocks
    EXPECT_EQ(with([&](auto& x) { child(x, *leaf) = wide::leaf_word(wide::max_leaf_first, 16); }), "wide_nodes");
    EXPECT_EQ(with([&](auto& x) {  // two leaves over the same block
        const std::uint32_t word = child(x, *leaf);
        for (auto& node : x.nodes)
            for (std::uint32_t& c : node.child)
                if (c != word && c != wide::empty_child && wide::is_leaf(c)) {
                    c = word;
                    return;
                }
    }), "wide_nodes");
    EXPECT_EQ(with([&](auto& x) { x.nodes[leaf->node].clear(leaf->lane); }), "wide_nodes");  // blocks in no leaf
    // Empty lanes: the word is not a leaf traversal could read, so the box must keep rays out.
    EXPECT_EQ(with([&](auto& x) { x.nodes[empty->node].set_box(empty->lane, Aabb<float>{{0, 0, 0}, {1, 1, 1}}); }), "wide_nodes");
    EXPECT_EQ(with([&](auto& x) { x.nodes[empty->node].bounds[4][empty->lane] = std::numeric_limits<float>::quiet_NaN(); }), "wide_nodes");
    // Blocks.
    EXPECT_EQ(with([&](auto& x) { x.blocks[3].prim[1] = 2000; }), "blocks");              // beyond prim_id_count
    EXPECT_EQ(with([&](auto& x) { x.blocks[3].prim[0] = invalid_id; }), "blocks");        // lane 0 padding
    EXPECT_EQ(with([&](auto& x) {                                                         // padding that could hit
        for (auto& b : x.blocks)
            if (b.prim[3] == invalid_id) {
                b.p[1][0][3] += 1.0f;
                return;
            }
        FAIL() << "no padded block";
    }), "blocks");
    EXPECT_EQ(with([&](auto& x) { x.blocks[3].prim[1] = x.blocks[3].prim[2]; }), "");       // repeated ids: fine
}

// A chain of wide nodes deeper than the traversal stack allows, each holding one leaf and the next node.
TEST(SerializeRefuses, AWideTreeDeeperThanTheTraversalStack) {
    for (const std::size_t depth : {std::size_t{max_tree_depth}, std::size_t{max_tree_depth + 1}}) {
        const std::size_t n = depth + 1;  // nodes 0..depth, node k at depth k
        MeshBvh<float> m = build_mesh_bvh<float>(make_soup(n + 1, 17));
        m.wide.nodes.assign(n, WideNode<8>{});
        m.wide.blocks.resize(n + 1);
        for (std::size_t k = 0; k <= n; ++k) pack_triangle_blocks(std::span(&m.triangles[k], 1), std::span(&m.bvh.prim_ids[k], 1), &m.wide.blocks[k]);
        const Aabb<float> box{{-1000, -1000, -1000}, {1000, 1000, 1000}};
        for (std::size_t k = 0; k < n; ++k) {
            m.wide.nodes[k].set_box(0, box);
            m.wide.nodes[k].child[0] = wide::leaf_word(std::uint32_t(k), 1);
            m.wide.nodes[k].set_box(1, box);
            m.wide.nodes[k].child[1] = k + 1 < n ? std::uint32_t(k + 1) : wide::leaf_word(std::uint32_t(n), 1);
        }
        EXPECT_EQ(failing_field<float>(serialize_mesh_bvh(m)), depth > max_tree_depth ? "wide_nodes" : "") << depth;
    }
}

// Nodes stored children first (a valid tree the collapse does not write): the one-pass check cannot decide,
// the walk does, and the result traces the same; corrupted the same way, it is refused the same way.
TEST(Serialize, WideNodesInAnyOrderLoad) {
    const MeshBvh<float> mesh = build_mesh_bvh<float>(make_soup(2000, 14));
    MeshBvh<float> m = mesh;
    const std::size_t n = m.wide.nodes.size();
    // Node i moves to n - i for i > 0 (the root stays first): every child now precedes its parent.
    auto moved = [n](std::uint32_t i) { return i == 0 ? 0u : std::uint32_t(n - i); };
    std::vector<WideNode<8>> nodes(n);
    for (std::size_t i = 0; i < n; ++i) {
        WideNode<8> node = m.wide.nodes[i];
        for (std::uint32_t& c : node.child)
            if (c != wide::empty_child && !wide::is_leaf(c)) c = moved(c);
        nodes[moved(std::uint32_t(i))] = node;
    }
    m.wide.nodes = nodes;
    const LoadedMeshBvh<float> back = deserialize_mesh_bvh<float>(serialize_mesh_bvh(m));
    EXPECT_TRUE(same_wide(m.wide, back.mesh.wide));
    expect_same_mesh_hits(mesh, back.mesh);
    // A cycle away from the root that keeps every count right (one parent each, n - 1 child words): node a's
    // lane to b now goes to b's child c, and b's lane to c goes back to b. Only the walk sees b unreached, in
    // either storage order (the one-pass check gives up on the self-loop b -> b).
    for (const MeshBvh<float>* tree : {&std::as_const(m), &mesh}) {
        bool tried = false;
        for (std::size_t a = 0; a < n && !tried; ++a)
            for (std::size_t la = 0; la < 8 && !tried; ++la) {
                const std::uint32_t b = tree->wide.nodes[a].child[la];
                if (b == wide::empty_child || wide::is_leaf(b)) continue;
                for (std::size_t lb = 0; lb < 8 && !tried; ++lb) {
                    const std::uint32_t c = tree->wide.nodes[b].child[lb];
                    if (c == wide::empty_child || wide::is_leaf(c)) continue;
                    MeshBvh<float> bad = *tree;
                    bad.wide.nodes[a].child[la] = c;
                    bad.wide.nodes[b].child[lb] = b;
                    EXPECT_EQ(failing_field<float>(serialize_mesh_bvh(bad)), "wide_nodes");
                    tried = true;
                }
            }
        EXPECT_TRUE(tried);
    }
}

// Binary nodes stored children first (sibling pairs in reverse order): a valid tree that only the walk can
// prove so; it loads and traces the same.
TYPED_TEST(SerializeRoundTrip, BinaryNodesInAnyOrderLoad) {
    using T = TypeParam;
    const MeshBvh<T> mesh = build_mesh_bvh<T>(soup_as<T>(1500, 15));
    const auto& nodes = mesh.bvh.nodes;
    const std::size_t n = nodes.size(), pairs = (n - 1) / 2;
    // The pairs tile nodes 1..n-1; pair k (first node 1 + 2k) moves to 1 + 2 (pairs - 1 - k).
    auto moved = [&](std::uint32_t i) { return i == 0 ? 0u : std::uint32_t(1 + 2 * (pairs - 1 - (i - 1) / 2) + (i - 1) % 2); };
    MeshBvh<T> m = mesh;
    for (std::uint32_t i = 0; i < n; ++i) {
        BinaryNode<T> node = nodes[i];
        if (!node.is_leaf()) node.index = moved(node.index);
        m.bvh.nodes[moved(i)] = node;
    }
    const LoadedMeshBvh<T> back = deserialize_mesh_bvh<T>(serialize_mesh_bvh(m));
    EXPECT_TRUE(same_tree(m.bvh, back.mesh.bvh));
    expect_same_hits(mesh, back.mesh);
    if constexpr (std::is_same_v<T, float>) expect_same_mesh_hits(mesh, back.mesh);
}

// The binary tree's one-pass check and its walk: a cycle that keeps every count right is refused.
TEST(SerializeRefuses, ABinaryCycleAwayFromTheRoot) {
    const MeshBvh<float> mesh = small_mesh();
    MeshBvh<float> m = mesh;
    auto& nodes = m.bvh.nodes;
    // Parent p of inner node a (not the root), and a leaf below a.
    std::vector<std::uint32_t> parent(nodes.size(), 0);
    for (std::uint32_t i = 0; i < nodes.size(); ++i)
        if (!nodes[i].is_leaf()) parent[nodes[i].index] = parent[nodes[i].index + 1] = i;
    std::uint32_t a = 0;
    for (std::uint32_t i = 1; i < nodes.size() && a == 0; ++i)
        if (!nodes[i].is_leaf() && parent[i] != 0) a = i;
    ASSERT_NE(a, 0u);
    std::uint32_t leaf = a;
    while (!nodes[leaf].is_leaf()) leaf = nodes[leaf].index;
    const std::uint32_t a_pair = nodes[parent[a]].index;  // a and its sibling: the pair p points to
    // p becomes a leaf (over a valid range), the leaf below a becomes p's old pair's parent: a and its sibling
    // keep one parent each, but now inside a cycle the root does not reach.
    const std::uint32_t p = parent[a];
    nodes[p].index = 0;
    nodes[p].prim_count = 1;
    nodes[leaf].index = a_pair;
    nodes[leaf].prim_count = 0;
    EXPECT_EQ(failing_field<float>(serialize_mesh_bvh(m)), "nodes");
}

}  // namespace
