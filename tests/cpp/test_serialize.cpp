// io/serialize.hpp: round trips trace exactly like the original; truncated, corrupted, wrong-version and
// crafted files are refused with a SerializeError naming the field, never a crash.
#include <gtest/gtest.h>

#include <cstdint>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <random>
#include <string>
#include <vector>

#include "boxwood/io/serialize.hpp"
#include "boxwood/traverse/batch.hpp"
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
        // Identical trees give identical files (the double node's padding is written as zeros).
        EXPECT_EQ(serialize_mesh_bvh(back.mesh, back.metadata), file) << name;
    }
}

TYPED_TEST(SerializeRoundTrip, HeaderAndAlignment) {
    using T = TypeParam;
    const MeshBvh<T> mesh = build_mesh_bvh<T>(soup_as<T>(100, 1));
    const std::vector<std::byte> file = serialize_mesh_bvh(mesh, "abc");
    const FileInfo info = read_file_info(file);
    EXPECT_EQ(info.version, 1u);
    EXPECT_EQ(info.scalar, scalar_type_of<T>);
    EXPECT_EQ(info.node_count, mesh.bvh.nodes.size());
    EXPECT_EQ(info.triangle_count, 100u);
    EXPECT_EQ(info.metadata_bytes, 3u);
    EXPECT_EQ(info.file_bytes, file.size());
    for (const d::Field* f : {&d::f_nodes_offset, &d::f_prim_ids_offset, &d::f_triangles_offset, &d::f_metadata_offset})
        EXPECT_EQ(d::read<std::uint64_t>(file, *f) % 64, 0u) << f->name;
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
    Ray<T> r;
    r.org = {T(0.25), T(0.25), T(-1)};
    r.dir = {0, 0, 1};
    EXPECT_EQ(intersect<T>(back.mesh.bvh, back.mesh.triangles, r).prim, 0u);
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
    expect_same_hits(mesh, back.mesh);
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
    expect_same_hits(mesh, back.mesh);
    // The loaded tree still agrees with the oracle (not merely with the original).
    const std::vector<Triangle<float>> caller_order = shared->triangles();
    for (const Ray<float>& r : random_rays<float>(50, 9)) {
        const Hit<float> got = intersect<float>(back.mesh.bvh, back.mesh.triangles, r);
        EXPECT_EQ(compare_with_oracle<float>(caller_order, r, got), "");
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
}

// ---- refusals ----

TEST(SerializeRefuses, TruncationInsideEveryHeaderFieldNamesThatField) {
    const std::vector<std::byte> file = serialize_mesh_bvh(small_mesh(), "meta");
    const d::Field fields[] = {d::f_magic, d::f_version, d::f_header_bytes, d::f_byte_order, d::f_scalar,
                               d::f_layout, d::f_node_bytes, d::f_triangle_bytes, d::f_reserved, d::f_node_count,
                               d::f_prim_id_count, d::f_triangle_count, d::f_nodes_offset, d::f_nodes_bytes,
                               d::f_prim_ids_offset, d::f_prim_ids_bytes, d::f_triangles_offset,
                               d::f_triangles_bytes, d::f_metadata_offset, d::f_metadata_bytes, d::f_checksum};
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
    std::vector<std::byte> longer = file;
    longer.push_back(std::byte{0});
    EXPECT_EQ(failing_field<float>(longer), "file_bytes");
}

TEST(SerializeRefuses, EveryRandomBitFlipIsCaught) {
    for (const bool f64 : {false, true}) {
        const std::vector<std::byte> file = f64 ? serialize_mesh_bvh(build_mesh_bvh<double>(soup_as<double>(200, 2)), "m")
                                                : serialize_mesh_bvh(small_mesh(), "m");
        std::mt19937 rng(f64 ? 2 : 3);
        for (int trial = 0; trial < 1500; ++trial) {
            std::vector<std::byte> bad = file;
            const std::size_t at = trial < 128 * 8 ? std::size_t(trial / 8) : rng() % bad.size();  // every header byte, then anywhere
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
    EXPECT_EQ(edited([](auto& f) { put<std::uint32_t>(f, 8, 2); }), "version");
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

}  // namespace
