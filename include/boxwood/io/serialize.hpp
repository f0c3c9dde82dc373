#pragma once
// A versioned binary file for MeshBvh<T>: save a built tree, load it later (or in another process) and trace
// exactly as before.
//
// Layout (format version 1). All integers are in the writer's byte order, which the header records; a file
// from a machine of the other order is refused, not byte-swapped.
//
//   offset  field            type   meaning
//   0       magic            u8[8]  "BXWDBVH\0"
//   8       version          u32    format version (1)
//   12      header_bytes     u32    128
//   16      byte_order       u32    0x01020304 as the writer stored it
//   20      scalar           u32    1 = float32, 2 = float64 (the tree's T)
//   24      layout           u32    1 = BinaryNode<T> (lo, index, hi, prim_count; alignment padding zeroed)
//   28      node_bytes       u32    sizeof(BinaryNode<T>): 32 (float32) or 64 (float64)
//   32      triangle_bytes   u32    sizeof(Triangle<T>): 36 or 72
//   36      reserved         u32    0
//   40      node_count       u64
//   48      prim_id_count    u64    equals triangle_count (one triangle per reference: a spatial-split
//                                   tree lists some triangles more than once)
//   56      triangle_count   u64
//   64      nodes            u64+u64  offset and byte size of the node array
//   80      prim_ids         u64+u64  ... of the u32 primitive ids
//   96      triangles        u64+u64  ... of the leaf-ordered triangles
//   112     metadata         u64+u32  offset and byte size of an opaque blob the caller supplies (the Python
//                                     package keeps its build recipe there as JSON); not interpreted here
//   124     checksum         u32    CRC-32C (Castagnoli, as in iSCSI and ext4) of the whole file, these 4
//                                   bytes read as zero
//   128     the arrays, in the order above, each at a multiple of 64 bytes (zero bytes in between); the
//           file ends where the metadata ends, which is checked against its size
//
// Loading (deserialize_mesh_bvh, load_mesh_bvh) checks, in order: every header field as it is read (a file
// that ends inside one names it), magic, version, byte order, scalar type, layout and element sizes, the
// file size, the checksum, each array's place and size, and then the tree's structure (child and leaf
// ranges in bounds, every node reached once, depth <= max_tree_depth, prim_ids below prim_id_count), so that a
// file which passes can be traced without reading out of bounds. Every failure is a SerializeError naming
// the field. Arrays are copied out once each (from memory, or from a read-only memory map of the file:
// load_mesh_bvh maps it and copies each array into the MeshBvh's vectors; nothing refers to the file after).
#include <algorithm>
#include <array>
#include <bit>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <limits>
#include <span>
#include <stdexcept>
#include <string>
#include <string_view>
#include <type_traits>
#include <utility>
#include <vector>

#include "boxwood/build/config.hpp"
#include "boxwood/mesh_bvh.hpp"

#if defined(__unix__) || defined(__APPLE__)
#include <fcntl.h>
#include <sys/mman.h>
#include <sys/stat.h>
#include <unistd.h>
#define BOXWOOD_HAVE_MMAP 1
#endif

#if (defined(__GNUC__) || defined(__clang__)) && defined(__x86_64__)
#include <nmmintrin.h>
#define BOXWOOD_HAVE_CRC32_INSTRUCTION 1
#endif

namespace boxwood {

// A file that is not a valid boxwood BVH file. field() names the header field or array that failed.
class SerializeError : public std::invalid_argument {
public:
    SerializeError(std::string field, const std::string& what) : std::invalid_argument(what), field_(std::move(field)) {}
    [[nodiscard]] const std::string& field() const { return field_; }

private:
    std::string field_;
};

enum class ScalarType : std::uint32_t { float32 = 1, float64 = 2 };

template <class T>
inline constexpr ScalarType scalar_type_of = std::is_same_v<T, float> ? ScalarType::float32 : ScalarType::float64;

// What a file's header says, without the payload's checks (read_file_info) or with them (deserialize).
struct FileInfo {
    std::uint32_t version = 0;
    ScalarType scalar = ScalarType::float32;
    std::uint64_t node_count = 0, prim_id_count = 0, triangle_count = 0;
    std::uint64_t metadata_bytes = 0;
    std::uint64_t file_bytes = 0;
};

namespace serialize_detail {

inline constexpr std::array<char, 8> magic{'B', 'X', 'W', 'D', 'B', 'V', 'H', '\0'};
inline constexpr std::uint32_t format_version = 1;
inline constexpr std::uint32_t header_bytes = 128;
inline constexpr std::uint32_t byte_order_mark = 0x01020304u;
inline constexpr std::uint32_t layout_binary = 1;
inline constexpr std::size_t alignment = 64;
inline constexpr std::size_t checksum_offset = 124;

// The header's fields in file order: name, offset, size. Reading a field checks the file reaches past it.
struct Field {
    const char* name;
    std::size_t offset, size;
};
inline constexpr Field f_magic{"magic", 0, 8}, f_version{"version", 8, 4}, f_header_bytes{"header_bytes", 12, 4},
    f_byte_order{"byte_order", 16, 4}, f_scalar{"scalar", 20, 4}, f_layout{"layout", 24, 4},
    f_node_bytes{"node_bytes", 28, 4}, f_triangle_bytes{"triangle_bytes", 32, 4}, f_reserved{"reserved", 36, 4},
    f_node_count{"node_count", 40, 8}, f_prim_id_count{"prim_id_count", 48, 8},
    f_triangle_count{"triangle_count", 56, 8}, f_nodes_offset{"nodes.offset", 64, 8},
    f_nodes_bytes{"nodes.bytes", 72, 8}, f_prim_ids_offset{"prim_ids.offset", 80, 8},
    f_prim_ids_bytes{"prim_ids.bytes", 88, 8}, f_triangles_offset{"triangles.offset", 96, 8},
    f_triangles_bytes{"triangles.bytes", 104, 8}, f_metadata_offset{"metadata.offset", 112, 8},
    f_metadata_bytes{"metadata.bytes", 120, 4}, f_checksum{"checksum", checksum_offset, 4};
// (metadata.bytes is a u32: 4 GiB of metadata is far beyond what a recipe needs, and it leaves the checksum
// room inside the 128-byte header.)

constexpr std::uint32_t byteswap32(std::uint32_t x) {
    return (x >> 24) | ((x >> 8) & 0xFF00u) | ((x << 8) & 0xFF0000u) | (x << 24);
}

inline std::array<std::uint32_t, 8 * 256> make_crc_tables() {
    std::array<std::uint32_t, 8 * 256> t{};
    for (std::uint32_t i = 0; i < 256; ++i) {
        std::uint32_t c = i;
        for (int k = 0; k < 8; ++k) c = (c >> 1) ^ (0x82F63B78u & (0u - (c & 1u)));  // reflected Castagnoli
        t[i] = c;
    }
    for (std::size_t k = 1; k < 8; ++k)
        for (std::size_t i = 0; i < 256; ++i) t[k * 256 + i] = (t[(k - 1) * 256 + i] >> 8) ^ t[t[(k - 1) * 256 + i] & 0xFF];
    return t;
}

// Slicing-by-8 (Kounavis and Berry, "A Systematic Approach to Building High Performance Software-Based CRC
// Generators", ISCC 2005): eight table lookups per 8 bytes.
inline std::uint32_t crc32c_software(std::uint32_t crc, const std::uint8_t* p, std::size_t n) {
    static const std::array<std::uint32_t, 8 * 256> t = make_crc_tables();
    for (; n >= 8; n -= 8, p += 8) {
        std::uint32_t lo, hi;
        std::memcpy(&lo, p, 4);
        std::memcpy(&hi, p + 4, 4);
        if constexpr (std::endian::native == std::endian::big) {
            lo = byteswap32(lo);
            hi = byteswap32(hi);
        }
        lo ^= crc;
        crc = t[7 * 256 + (lo & 0xFF)] ^ t[6 * 256 + ((lo >> 8) & 0xFF)] ^ t[5 * 256 + ((lo >> 16) & 0xFF)] ^
              t[4 * 256 + (lo >> 24)] ^ t[3 * 256 + (hi & 0xFF)] ^ t[2 * 256 + ((hi >> 8) & 0xFF)] ^
              t[1 * 256 + ((hi >> 16) & 0xFF)] ^ t[hi >> 24];
    }
    for (; n > 0; --n, ++p) crc = (crc >> 8) ^ t[(crc ^ *p) & 0xFF];
    return crc;
}

#ifdef BOXWOOD_HAVE_CRC32_INSTRUCTION
// SSE4.2's crc32 instruction computes exactly CRC-32C; chosen at run time so a portable build still uses it.
__attribute__((target("sse4.2"))) inline std::uint32_t crc32c_hardware(std::uint32_t crc, const std::uint8_t* p,
                                                                       std::size_t n) {
    std::uint64_t c = crc;
    for (; n >= 8; n -= 8, p += 8) {
        std::uint64_t w;
        std::memcpy(&w, p, 8);
        c = _mm_crc32_u64(c, w);
    }
    auto c32 = static_cast<std::uint32_t>(c);
    for (; n > 0; --n, ++p) c32 = _mm_crc32_u8(c32, *p);
    return c32;
}
#endif

// Continues a CRC-32C (start with crc32c_init, finish with ~).
inline std::uint32_t crc32c_update(std::uint32_t crc, std::span<const std::byte> bytes) {
    const auto* p = reinterpret_cast<const std::uint8_t*>(bytes.data());
#ifdef BOXWOOD_HAVE_CRC32_INSTRUCTION
    static const bool hardware = __builtin_cpu_supports("sse4.2");
    if (hardware) return crc32c_hardware(crc, p, bytes.size());
#endif
    return crc32c_software(crc, p, bytes.size());
}
inline constexpr std::uint32_t crc32c_init = 0xFFFFFFFFu;

// The file's checksum: CRC-32C of all of it with the checksum field read as zero.
inline std::uint32_t file_checksum(std::span<const std::byte> file) {
    static constexpr std::array<std::byte, 4> zero{};
    std::uint32_t c = crc32c_update(crc32c_init, file.first(checksum_offset));
    c = crc32c_update(c, zero);
    c = crc32c_update(c, file.subspan(checksum_offset + 4));
    return ~c;
}

[[nodiscard]] constexpr std::uint64_t align_up(std::uint64_t x) { return (x + alignment - 1) / alignment * alignment; }

inline std::string num(std::uint64_t x) { return std::to_string(x); }

// Reads an unsigned field, reporting a file that ends inside it.
template <class U>
U read(std::span<const std::byte> file, const Field& f) {
    static_assert(sizeof(U) == 4 || sizeof(U) == 8);
    if (file.size() < f.offset + f.size)
        throw SerializeError(f.name, "truncated BVH file: it ends inside header field '" + std::string(f.name) +
                                         "' (bytes " + num(f.offset) + ".." + num(f.offset + f.size) + ", file has " +
                                         num(file.size()) + ")");
    U x = 0;
    std::memcpy(&x, file.data() + f.offset, f.size);
    return x;
}
template <class U>
void write(std::span<std::byte> file, const Field& f, U x) {
    static_assert(sizeof(U) == 4 || sizeof(U) == 8);
    std::memcpy(file.data() + f.offset, &x, sizeof(U));
}

[[noreturn]] inline void fail(const Field& f, const std::string& why) {
    throw SerializeError(f.name, "invalid BVH file: header field '" + std::string(f.name) + "' " + why);
}

template <class T>
constexpr std::uint32_t node_bytes = sizeof(BinaryNode<T>);
template <class T>
constexpr std::uint32_t triangle_bytes = sizeof(Triangle<T>);
// Layout 1 is the in-memory BinaryNode<T> with padding zeroed; pinned here so a compiler with another layout
// fails to build rather than writing an incompatible file.
static_assert(sizeof(Triangle<float>) == 36 && sizeof(Triangle<double>) == 72);
static_assert(sizeof(BinaryNode<float>) == 32 && sizeof(BinaryNode<double>) == 64);
static_assert(offsetof(BinaryNode<float>, index) == 12 && offsetof(BinaryNode<float>, hi) == 16 &&
              offsetof(BinaryNode<float>, prim_count) == 28);
static_assert(offsetof(BinaryNode<double>, index) == 24 && offsetof(BinaryNode<double>, hi) == 32 &&
              offsetof(BinaryNode<double>, prim_count) == 56);

// One array's place in the file: checked to lie inside it, aligned, after the previous one, and sized as the
// count says.
struct Section {
    std::uint64_t offset, bytes;
};
inline Section read_section(std::span<const std::byte> file, const Field& off, const Field& size,
                            std::uint64_t expected_bytes, std::uint64_t not_before, const char* what) {
    const Section s{read<std::uint64_t>(file, off),
                    size.size == 8 ? read<std::uint64_t>(file, size) : read<std::uint32_t>(file, size)};
    if (s.offset % alignment != 0) fail(off, "= " + num(s.offset) + " is not a multiple of 64");
    if (s.offset < not_before)
        fail(off, "= " + num(s.offset) + " overlaps the header or the previous array (must be >= " + num(not_before) + ")");
    if (s.bytes != expected_bytes)
        fail(size, "= " + num(s.bytes) + " does not match the " + what + " count (expected " + num(expected_bytes) + ")");
    if (s.offset > file.size() || s.bytes > file.size() - s.offset)
        throw SerializeError(off.name, "truncated BVH file: header field '" + std::string(off.name) + "' places the " + std::string(what) + " array at bytes " + num(s.offset) +
                                           ".." + num(s.offset + s.bytes) + ", past the end of the file (" +
                                           num(file.size()) + " bytes)");
    return s;
}

// Fixed-size header checks, in file order; returns the counts. Payload checks come after the checksum.
inline FileInfo read_header(std::span<const std::byte> file) {
    if (file.size() < f_magic.size || std::memcmp(file.data(), magic.data(), magic.size()) != 0) {
        if (file.size() < f_magic.size && (file.empty() || std::memcmp(file.data(), magic.data(), file.size()) == 0))
            read<std::uint64_t>(file, f_magic);  // a prefix of the magic: report the truncation
        throw SerializeError("magic", "not a boxwood BVH file: the first 8 bytes (magic) are not \"BXWDBVH\\0\"");
    }
    FileInfo info;
    info.version = read<std::uint32_t>(file, f_version);
    if (info.version != format_version)
        fail(f_version, "= " + num(info.version) + ": this boxwood reads format version " + num(format_version) +
                            (info.version > format_version ? " (the file is from a newer boxwood)" : ""));
    if (const auto h = read<std::uint32_t>(file, f_header_bytes); h != header_bytes)
        fail(f_header_bytes, "= " + num(h) + ", expected " + num(header_bytes));
    if (const auto b = read<std::uint32_t>(file, f_byte_order); b != byte_order_mark)
        fail(f_byte_order, b == byteswap32(byte_order_mark) ? "says the file was written on a machine of the other byte order"
                                                               : "is not the byte-order mark 0x01020304");
    const auto scalar = read<std::uint32_t>(file, f_scalar);
    if (scalar != 1 && scalar != 2) fail(f_scalar, "= " + num(scalar) + " (expected 1 = float32 or 2 = float64)");
    info.scalar = ScalarType(scalar);
    if (const auto l = read<std::uint32_t>(file, f_layout); l != layout_binary)
        fail(f_layout, "= " + num(l) + " (this boxwood knows layout 1, binary nodes)");
    const bool f32 = info.scalar == ScalarType::float32;
    if (const auto n = read<std::uint32_t>(file, f_node_bytes); n != (f32 ? node_bytes<float> : node_bytes<double>))
        fail(f_node_bytes, "= " + num(n) + " does not match the scalar type");
    if (const auto n = read<std::uint32_t>(file, f_triangle_bytes); n != (f32 ? triangle_bytes<float> : triangle_bytes<double>))
        fail(f_triangle_bytes, "= " + num(n) + " does not match the scalar type");
    if (const auto r = read<std::uint32_t>(file, f_reserved); r != 0) fail(f_reserved, "is not zero");
    info.node_count = read<std::uint64_t>(file, f_node_count);
    info.prim_id_count = read<std::uint64_t>(file, f_prim_id_count);
    info.triangle_count = read<std::uint64_t>(file, f_triangle_count);
    // Limits that keep every size computation below from overflowing and match what a Bvh can index.
    constexpr std::uint64_t max_prims = std::uint64_t{invalid_id} - 1;
    if (info.triangle_count > max_prims) fail(f_triangle_count, "= " + num(info.triangle_count) + " exceeds 2^32 - 2");
    if (info.prim_id_count != info.triangle_count)
        fail(f_prim_id_count, "= " + num(info.prim_id_count) + " differs from triangle_count = " + num(info.triangle_count));
    const std::uint64_t max_nodes = info.triangle_count == 0 ? 0 : 2 * info.triangle_count - 1;
    if (info.node_count > max_nodes || (info.node_count == 0) != (info.triangle_count == 0))
        fail(f_node_count, "= " + num(info.node_count) + " is impossible for " + num(info.triangle_count) +
                               " triangles (at most " + num(max_nodes) + ", and 0 only when there are none)");
    // The file must extend to the end of its last array (the metadata) before its checksum can be checked.
    for (const Field* f : {&f_nodes_offset, &f_nodes_bytes, &f_prim_ids_offset, &f_prim_ids_bytes,
                           &f_triangles_offset, &f_triangles_bytes, &f_metadata_offset})
        read<std::uint64_t>(file, *f);
    info.metadata_bytes = read<std::uint32_t>(file, f_metadata_bytes);
    read<std::uint32_t>(file, f_checksum);
    const std::uint64_t meta_offset = read<std::uint64_t>(file, f_metadata_offset);
    if (meta_offset > (std::uint64_t{1} << 62)) fail(f_metadata_offset, "= " + num(meta_offset) + " is impossibly large");
    info.file_bytes = meta_offset + info.metadata_bytes;
    return info;
}

// A structural check of a loaded tree (see the file comment): what traversal relies on.
template <class T>
void check_structure(const MeshBvh<T>& m) {
    const auto& nodes = m.bvh.nodes;
    const std::size_t n = nodes.size(), prims = m.bvh.prim_ids.size();
    if (n == 0) return;
    std::vector<std::uint8_t> seen(n, 0);
    struct Item {
        std::uint32_t node;
        std::uint32_t depth;
    };
    std::vector<Item> stack{{0, 0}};
    seen[0] = 1;
    std::size_t reached = 1;
    while (!stack.empty()) {
        const Item it = stack.back();
        stack.pop_back();
        const BinaryNode<T>& node = nodes[it.node];
        const std::string where = "nodes[" + std::to_string(it.node) + "]";
        if (node.is_leaf()) {
            if (std::uint64_t{node.index} + node.prim_count > prims)
                throw SerializeError("nodes", "invalid BVH file: array 'nodes': " + where + " is a leaf over primitives beyond prim_id_count");
            continue;
        }
        if (it.depth + 1 > max_tree_depth)
            throw SerializeError("nodes", "invalid BVH file: array 'nodes': the tree is deeper than " + std::to_string(max_tree_depth));
        if (node.index == 0 || std::uint64_t{node.index} + 1 >= n)
            throw SerializeError("nodes", "invalid BVH file: array 'nodes': " + where + " has children outside the node array");
        for (std::uint32_t c : {node.index, node.index + 1}) {
            if (seen[c]) throw SerializeError("nodes", "invalid BVH file: array 'nodes': nodes[" + std::to_string(c) + "] has two parents");
            seen[c] = 1;
            ++reached;
            stack.push_back({c, it.depth + 1});
        }
    }
    if (reached != n) throw SerializeError("nodes", "invalid BVH file: array 'nodes': some nodes are not reachable from the root");
    // Ids are what hits report; a spatial-split tree lists some triangles more than once, so repeats are fine.
    for (std::size_t i = 0; i < prims; ++i)
        if (m.bvh.prim_ids[i] >= prims)
            throw SerializeError("prim_ids", "invalid BVH file: array 'prim_ids': prim_ids[" + std::to_string(i) +
                                                 "] = " + std::to_string(m.bvh.prim_ids[i]) + " is out of range");
}

}  // namespace serialize_detail

// The header's counts and scalar type after the header checks (not the checksum): to choose T before
// deserializing.
[[nodiscard]] inline FileInfo read_file_info(std::span<const std::byte> file) { return serialize_detail::read_header(file); }

// The file's bytes for `mesh` and an opaque metadata blob (at most 4 GiB - 1).
template <class T>
[[nodiscard]] std::vector<std::byte> serialize_mesh_bvh(const MeshBvh<T>& mesh, std::string_view metadata = {}) {
    namespace d = serialize_detail;
    if (metadata.size() > std::numeric_limits<std::uint32_t>::max())
        throw std::invalid_argument("serialize_mesh_bvh: metadata is larger than 4 GiB");
    if (mesh.bvh.prim_ids.size() != mesh.triangles.size())
        throw std::invalid_argument("serialize_mesh_bvh: mesh.bvh.prim_ids and mesh.triangles differ in length");
    const std::uint64_t nb = mesh.bvh.nodes.size() * sizeof(BinaryNode<T>), pb = mesh.bvh.prim_ids.size() * 4,
                        tb = mesh.triangles.size() * sizeof(Triangle<T>), mb = metadata.size();
    const std::uint64_t nodes_at = d::align_up(d::header_bytes), prims_at = d::align_up(nodes_at + nb),
                        tris_at = d::align_up(prims_at + pb), meta_at = d::align_up(tris_at + tb);
    std::vector<std::byte> out(meta_at + mb, std::byte{0});
    const std::span<std::byte> file(out);
    std::memcpy(out.data(), d::magic.data(), d::magic.size());
    d::write<std::uint32_t>(file, d::f_version, d::format_version);
    d::write<std::uint32_t>(file, d::f_header_bytes, d::header_bytes);
    d::write<std::uint32_t>(file, d::f_byte_order, d::byte_order_mark);
    d::write<std::uint32_t>(file, d::f_scalar, std::uint32_t(scalar_type_of<T>));
    d::write<std::uint32_t>(file, d::f_layout, d::layout_binary);
    d::write<std::uint32_t>(file, d::f_node_bytes, d::node_bytes<T>);
    d::write<std::uint32_t>(file, d::f_triangle_bytes, d::triangle_bytes<T>);
    d::write<std::uint64_t>(file, d::f_node_count, mesh.bvh.nodes.size());
    d::write<std::uint64_t>(file, d::f_prim_id_count, mesh.bvh.prim_ids.size());
    d::write<std::uint64_t>(file, d::f_triangle_count, mesh.triangles.size());
    d::write<std::uint64_t>(file, d::f_nodes_offset, nodes_at);
    d::write<std::uint64_t>(file, d::f_nodes_bytes, nb);
    d::write<std::uint64_t>(file, d::f_prim_ids_offset, prims_at);
    d::write<std::uint64_t>(file, d::f_prim_ids_bytes, pb);
    d::write<std::uint64_t>(file, d::f_triangles_offset, tris_at);
    d::write<std::uint64_t>(file, d::f_triangles_bytes, tb);
    d::write<std::uint64_t>(file, d::f_metadata_offset, meta_at);
    d::write<std::uint32_t>(file, d::f_metadata_bytes, std::uint32_t(mb));
    // Field by field so the padding of BinaryNode<double> is written as zeros (identical trees, identical files).
    std::byte* p = out.data() + nodes_at;
    for (const BinaryNode<T>& node : mesh.bvh.nodes) {
        std::memcpy(p + offsetof(BinaryNode<T>, lo), &node.lo, sizeof node.lo);
        std::memcpy(p + offsetof(BinaryNode<T>, index), &node.index, sizeof node.index);
        std::memcpy(p + offsetof(BinaryNode<T>, hi), &node.hi, sizeof node.hi);
        std::memcpy(p + offsetof(BinaryNode<T>, prim_count), &node.prim_count, sizeof node.prim_count);
        p += sizeof(BinaryNode<T>);
    }
    if (pb) std::memcpy(out.data() + prims_at, mesh.bvh.prim_ids.data(), pb);
    if (tb) std::memcpy(out.data() + tris_at, mesh.triangles.data(), tb);
    if (mb) std::memcpy(out.data() + meta_at, metadata.data(), mb);
    d::write<std::uint32_t>(file, d::f_checksum, d::file_checksum(file));
    return out;
}

template <class T>
struct LoadedMeshBvh {
    MeshBvh<T> mesh;
    std::string metadata;
};

// Checks `file` (see the file comment) and copies its arrays out. Throws SerializeError naming the field.
template <class T>
[[nodiscard]] LoadedMeshBvh<T> deserialize_mesh_bvh(std::span<const std::byte> file) {
    namespace d = serialize_detail;
    const FileInfo info = d::read_header(file);
    if (info.scalar != scalar_type_of<T>)
        d::fail(d::f_scalar, std::string("says ") + (info.scalar == ScalarType::float32 ? "float32" : "float64") +
                                 ", but a " + (std::is_same_v<T, float> ? "float32" : "float64") + " tree was asked for");
    if (file.size() != info.file_bytes)
        throw SerializeError("file_bytes", (file.size() < info.file_bytes ? "truncated BVH file: " : "invalid BVH file: ") +
                                               std::string("it has ") + d::num(file.size()) + " bytes, its header says " +
                                               d::num(info.file_bytes) + " (file_bytes = metadata.offset + metadata.bytes)");
    if (const auto stored = d::read<std::uint32_t>(file, d::f_checksum); stored != d::file_checksum(file))
        throw SerializeError("checksum", "corrupted BVH file: the CRC-32C checksum does not match its contents");
    const d::Section nodes = d::read_section(file, d::f_nodes_offset, d::f_nodes_bytes,
                                             info.node_count * sizeof(BinaryNode<T>), d::header_bytes, "node");
    const d::Section prims = d::read_section(file, d::f_prim_ids_offset, d::f_prim_ids_bytes, info.prim_id_count * 4,
                                             nodes.offset + nodes.bytes, "prim_id");
    const d::Section tris = d::read_section(file, d::f_triangles_offset, d::f_triangles_bytes,
                                            info.triangle_count * sizeof(Triangle<T>), prims.offset + prims.bytes, "triangle");
    const d::Section meta = d::read_section(file, d::f_metadata_offset, d::f_metadata_bytes, info.metadata_bytes,
                                            tris.offset + tris.bytes, "metadata");
    LoadedMeshBvh<T> out;
    out.mesh.bvh.nodes.resize(info.node_count);
    out.mesh.bvh.prim_ids.resize(info.prim_id_count);
    out.mesh.triangles.resize(info.triangle_count);
    if (nodes.bytes) std::memcpy(out.mesh.bvh.nodes.data(), file.data() + nodes.offset, nodes.bytes);
    if (prims.bytes) std::memcpy(out.mesh.bvh.prim_ids.data(), file.data() + prims.offset, prims.bytes);
    if (tris.bytes) std::memcpy(out.mesh.triangles.data(), file.data() + tris.offset, tris.bytes);
    out.metadata.assign(reinterpret_cast<const char*>(file.data() + meta.offset), meta.bytes);
    d::check_structure(out.mesh);
    // The 8-wide form ray queries use is not stored: it is rebuilt from the checked tree (a fraction of a
    // build's time).
    refresh_wide(out.mesh);
    return out;
}

// A whole file read-only: memory-mapped where the platform has mmap, else read into memory.
class MappedFile {
public:
    explicit MappedFile(const std::filesystem::path& path) {
#ifdef BOXWOOD_HAVE_MMAP
        const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
        if (fd < 0) throw std::runtime_error("cannot open " + path.string());
        struct stat st {};
        if (::fstat(fd, &st) != 0 || !S_ISREG(st.st_mode)) {
            ::close(fd);
            throw std::runtime_error(path.string() + " is not a regular file");
        }
        size_ = static_cast<std::size_t>(st.st_size);
        if (size_ > 0) {
            void* p = ::mmap(nullptr, size_, PROT_READ, MAP_PRIVATE, fd, 0);
            if (p == MAP_FAILED) {
                ::close(fd);
                throw std::runtime_error("cannot map " + path.string());
            }
            map_ = p;
        }
        ::close(fd);
#else
        std::ifstream in(path, std::ios::binary);
        if (!in) throw std::runtime_error("cannot open " + path.string());
        in.seekg(0, std::ios::end);
        buffer_.resize(static_cast<std::size_t>(in.tellg()));
        in.seekg(0);
        in.read(reinterpret_cast<char*>(buffer_.data()), static_cast<std::streamsize>(buffer_.size()));
        size_ = buffer_.size();
#endif
    }
    MappedFile(const MappedFile&) = delete;
    MappedFile& operator=(const MappedFile&) = delete;
    ~MappedFile() {
#ifdef BOXWOOD_HAVE_MMAP
        if (map_) ::munmap(map_, size_);
#endif
    }
    [[nodiscard]] std::span<const std::byte> bytes() const {
#ifdef BOXWOOD_HAVE_MMAP
        return {static_cast<const std::byte*>(map_), size_};
#else
        return buffer_;
#endif
    }

private:
    std::size_t size_ = 0;
#ifdef BOXWOOD_HAVE_MMAP
    void* map_ = nullptr;
#else
    std::vector<std::byte> buffer_;
#endif
};

// Writes the file (to path + ".tmp", then renamed, so a reader never sees half a file).
template <class T>
void save_mesh_bvh(const std::filesystem::path& path, const MeshBvh<T>& mesh, std::string_view metadata = {}) {
    const std::vector<std::byte> bytes = serialize_mesh_bvh(mesh, metadata);
    std::filesystem::path tmp = path;
    tmp += ".tmp";
    {
        std::ofstream out(tmp, std::ios::binary | std::ios::trunc);
        if (!out) throw std::runtime_error("cannot write " + tmp.string());
        out.write(reinterpret_cast<const char*>(bytes.data()), static_cast<std::streamsize>(bytes.size()));
        if (!out) throw std::runtime_error("failed writing " + tmp.string());
    }
    std::filesystem::rename(tmp, path);
}

template <class T>
[[nodiscard]] LoadedMeshBvh<T> load_mesh_bvh(const std::filesystem::path& path) {
    const MappedFile file(path);
    return deserialize_mesh_bvh<T>(file.bytes());
}

}  // namespace boxwood
