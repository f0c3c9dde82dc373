#pragma once
// A versioned binary file for MeshBvh<T>: save a built tree, load it later (or in another process) and trace
// exactly as before, without rebuilding anything.
//
// Layout (format version 2). All integers are in the writer's byte order, which the header records; a file
// from a machine of the other order is refused, not byte-swapped.
//
//   offset  field            type   meaning
//   0       magic            u8[8]  "BXWDBVH\0"
//   8       version          u32    format version (2; version 1 files still load, see below)
//   12      header_bytes     u32    192 (128 in version 1)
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
//   --- version 2 only ---
//   128     wide_layout      u32    0 = no wide form stored (float64 trees, and float32 trees built without
//                                   it); 1 = MeshBvh<float>::wide: WideNode<8> over TriangleBlock
//   132     wide_node_bytes  u32    sizeof(WideNode<8>) = 224 (bounds[6][8] f32, then child[8] u32; no
//                                   padding), 0 when wide_layout = 0
//   136     block_bytes      u32    sizeof(TriangleBlock) = 160 (p[3][3][4] f32, then prim[4] u32; no
//                                   padding), 0 when wide_layout = 0
//   140     wide_reserved    u32    0
//   144     wide_node_count  u64    0 when wide_layout = 0
//   152     block_count      u64    0 when wide_layout = 0
//   160     wide_nodes       u64+u64  offset and byte size of the wide node array (byte size 0: none)
//   176     blocks           u64+u64  ... of the triangle blocks
//   192     the arrays, in the order nodes, prim_ids, triangles, wide_nodes, blocks, metadata, each at a
//           multiple of 64 bytes (zero bytes in between); the file ends where the metadata ends, which is
//           checked against its size. Neither wide type has padding bytes, so identical trees give
//           identical files.
//
// Loading (deserialize_mesh_bvh, load_mesh_bvh) checks, in order: every header field as it is read (a file
// that ends inside one names it), magic, version, byte order, scalar type, layouts and element sizes, counts,
// the file size, each array's place and size, the checksum (reported first when it fails, as the likelier
// cause of a bad field), and then the structure of both trees, so that a file which passes can be traced
// without reading out of bounds:
//   binary: child and leaf ranges in bounds, every node reached once, depth <= max_tree_depth, prim_ids
//           below prim_id_count;
//   wide:   inner child words below wide_node_count, every wide node reached once from the root, depth
//           <= max_tree_depth (what the traversal stack is sized by), leaf words' block ranges inside the
//           block array with every block in exactly one leaf, each empty lane's box the empty box
//           (lo = +inf, hi = -inf, which the slab test rejects), each block's lane 0 a triangle and each of
//           its ids below prim_id_count or invalid_id for padding, padding lanes a single point (so they
//           never hit).
// Every failure is a SerializeError naming the field. The arrays are copied out once each, in the same
// pass over the file that computes its checksum and makes the structural checks that need no walk of a
// tree (from memory, or from a read-only memory map of the file: load_mesh_bvh maps it; nothing refers to
// the file after); for trees stored parents before children, as every builder and the collapse write them,
// that pass proves the structure too, and only other trees are walked (see BinaryCheck). A file with no wide form (version 1, or
// wide_layout 0) gets MeshBvh<float>::wide rebuilt from the checked binary tree by refresh_wide, as a
// version 1 load always did.
#include <algorithm>
#include <array>
#include <bit>
#include <compare>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <limits>
#include <optional>
#include <span>
#include <stdexcept>
#include <string>
#include <string_view>
#include <type_traits>
#include <utility>
#include <vector>

#include "boxwood/build/config.hpp"
#include "boxwood/mesh_bvh.hpp"
#include "boxwood/node/wide.hpp"
#include "boxwood/primitive/triangle_block.hpp"
#include "boxwood/wide_mesh_bvh.hpp"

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
    // The stored 8-wide form (version 2, float32 trees): wide_layout 1 with its counts, or 0 and none.
    std::uint32_t wide_layout = 0;
    std::uint64_t wide_node_count = 0, block_count = 0;
};

namespace serialize_detail {

inline constexpr std::array<char, 8> magic{'B', 'X', 'W', 'D', 'B', 'V', 'H', '\0'};
inline constexpr std::uint32_t format_version = 2;
inline constexpr std::uint32_t header_bytes = 192;     // version 2
inline constexpr std::uint32_t header_bytes_v1 = 128;  // version 1
inline constexpr std::uint32_t byte_order_mark = 0x01020304u;
inline constexpr std::uint32_t layout_binary = 1;
inline constexpr std::uint32_t wide_layout_none = 0, wide_layout_wide8 = 1;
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
// room inside the first 128 bytes, where version 1 has it too.)
// Version 2's fields, after the checksum.
inline constexpr Field f_wide_layout{"wide_layout", 128, 4}, f_wide_node_bytes{"wide_node_bytes", 132, 4},
    f_block_bytes{"block_bytes", 136, 4}, f_wide_reserved{"wide_reserved", 140, 4},
    f_wide_node_count{"wide_node_count", 144, 8}, f_block_count{"block_count", 152, 8},
    f_wide_nodes_offset{"wide_nodes.offset", 160, 8}, f_wide_nodes_bytes{"wide_nodes.bytes", 168, 8},
    f_blocks_offset{"blocks.offset", 176, 8}, f_blocks_bytes{"blocks.bytes", 184, 8};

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

// Bytes per stream of the hardware CRC's three (see crc32c_hardware).
inline constexpr std::size_t crc_stripe = 4096;

#ifdef BOXWOOD_HAVE_CRC32_INSTRUCTION
// SSE4.2's crc32 instruction computes exactly CRC-32C; chosen at run time so a portable build still uses it.
// One instruction has a latency of three cycles but issues every cycle, so long inputs run as three
// interleaved streams over adjacent stripes, joined by the CRC's linearity (as in Gopal et al., "Fast CRC
// Computation for iSCSI Polynomial Using CRC32 Instruction", Intel white paper, 2011): the register after
// stripes A B C from register r is Z(Z(crc(r, A)) ^ crc(0, B)) ^ crc(0, C), where Z(x) is the register after
// one stripe of zero bytes from x, a linear map of x's 32 bits (a 4 x 256 table).
struct CrcZeros {
    std::array<std::uint32_t, 4 * 256> t;
    [[nodiscard]] std::uint32_t operator()(std::uint32_t x) const {
        return t[x & 0xFF] ^ t[256 + ((x >> 8) & 0xFF)] ^ t[512 + ((x >> 16) & 0xFF)] ^ t[768 + (x >> 24)];
    }
};

__attribute__((target("sse4.2"))) inline CrcZeros make_crc_zeros() {
    std::uint32_t basis[32];  // Z of each single bit
    for (int i = 0; i < 32; ++i) {
        std::uint64_t c = std::uint64_t{1} << i;
        for (std::size_t k = 0; k < crc_stripe / 8; ++k) c = _mm_crc32_u64(c, 0);
        basis[i] = static_cast<std::uint32_t>(c);
    }
    CrcZeros z{};
    for (std::size_t byte = 0; byte < 4; ++byte)
        for (std::uint32_t v = 0; v < 256; ++v) {
            std::uint32_t x = 0;
            for (std::size_t bit = 0; bit < 8; ++bit)
                if (v >> bit & 1u) x ^= basis[8 * byte + bit];
            z.t[256 * byte + v] = x;
        }
    return z;
}

__attribute__((target("sse4.2"))) inline std::uint32_t crc32c_hardware(std::uint32_t crc, const std::uint8_t* p,
                                                                       std::size_t n) {
    std::uint64_t c = crc;
    if (n >= 3 * crc_stripe) {
        static const CrcZeros zeros = make_crc_zeros();
        for (; n >= 3 * crc_stripe; n -= 3 * crc_stripe, p += 3 * crc_stripe) {
            std::uint64_t c1 = 0, c2 = 0;
            for (std::size_t i = 0; i < crc_stripe; i += 8) {
                std::uint64_t w0, w1, w2;
                std::memcpy(&w0, p + i, 8);
                std::memcpy(&w1, p + crc_stripe + i, 8);
                std::memcpy(&w2, p + 2 * crc_stripe + i, 8);
                c = _mm_crc32_u64(c, w0);
                c1 = _mm_crc32_u64(c1, w1);
                c2 = _mm_crc32_u64(c2, w2);
            }
            c = zeros(zeros(static_cast<std::uint32_t>(c)) ^ static_cast<std::uint32_t>(c1)) ^ static_cast<std::uint32_t>(c2);
        }
    }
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
// An array whose contents break the tree's structure.
[[noreturn]] inline void fail_array(const char* array, const std::string& why) {
    throw SerializeError(array, "invalid BVH file: array '" + std::string(array) + "': " + why);
}

template <class T>
constexpr std::uint32_t node_bytes = sizeof(BinaryNode<T>);
template <class T>
constexpr std::uint32_t triangle_bytes = sizeof(Triangle<T>);
inline constexpr std::uint32_t wide_node_bytes = sizeof(WideNode<8>);
inline constexpr std::uint32_t block_bytes = sizeof(TriangleBlock);
// Layout 1 is the in-memory BinaryNode<T> with padding zeroed, and wide layout 1 the in-memory WideNode<8>
// and TriangleBlock (no padding at all); pinned here so a compiler with another layout fails to build
// rather than writing an incompatible file.
static_assert(sizeof(Triangle<float>) == 36 && sizeof(Triangle<double>) == 72);
static_assert(sizeof(BinaryNode<float>) == 32 && sizeof(BinaryNode<double>) == 64);
static_assert(offsetof(BinaryNode<float>, index) == 12 && offsetof(BinaryNode<float>, hi) == 16 &&
              offsetof(BinaryNode<float>, prim_count) == 28);
static_assert(offsetof(BinaryNode<double>, index) == 24 && offsetof(BinaryNode<double>, hi) == 32 &&
              offsetof(BinaryNode<double>, prim_count) == 56);
static_assert(sizeof(WideNode<8>) == 224 && offsetof(WideNode<8>, bounds) == 0 && offsetof(WideNode<8>, child) == 192);
static_assert(sizeof(TriangleBlock) == 160 && offsetof(TriangleBlock, p) == 0 && offsetof(TriangleBlock, prim) == 144);
static_assert(std::is_trivially_copyable_v<WideNode<8>> && std::is_trivially_copyable_v<TriangleBlock> &&
              std::is_trivially_copyable_v<BinaryNode<float>> && std::is_trivially_copyable_v<Triangle<double>>);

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

// Fixed-size header checks, in file order; returns the counts. Payload checks come after.
inline FileInfo read_header(std::span<const std::byte> file) {
    if (file.size() < f_magic.size || std::memcmp(file.data(), magic.data(), magic.size()) != 0) {
        if (file.size() < f_magic.size && (file.empty() || std::memcmp(file.data(), magic.data(), file.size()) == 0))
            read<std::uint64_t>(file, f_magic);  // a prefix of the magic: report the truncation
        throw SerializeError("magic", "not a boxwood BVH file: the first 8 bytes (magic) are not \"BXWDBVH\\0\"");
    }
    FileInfo info;
    info.version = read<std::uint32_t>(file, f_version);
    if (info.version != format_version && info.version != 1)
        fail(f_version, "= " + num(info.version) + ": this boxwood reads format versions 1 and " + num(format_version) +
                            (info.version > format_version ? " (the file is from a newer boxwood)" : ""));
    const bool v2 = info.version == 2;
    if (const auto h = read<std::uint32_t>(file, f_header_bytes); h != (v2 ? header_bytes : header_bytes_v1))
        fail(f_header_bytes, "= " + num(h) + ", expected " + num(v2 ? header_bytes : header_bytes_v1) +
                                 " for version " + num(info.version));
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
    if (v2) {
        info.wide_layout = read<std::uint32_t>(file, f_wide_layout);
        if (info.wide_layout != wide_layout_none && info.wide_layout != wide_layout_wide8)
            fail(f_wide_layout, "= " + num(info.wide_layout) + " (this boxwood knows 0 = none and 1 = 8-wide nodes over triangle blocks)");
        const bool wide = info.wide_layout == wide_layout_wide8;
        if (wide && !f32) fail(f_wide_layout, "= 1, but a float64 tree has no wide form");
        if (wide && info.triangle_count == 0) fail(f_wide_layout, "= 1, but an empty tree has no wide form");
        if (const auto n = read<std::uint32_t>(file, f_wide_node_bytes); n != (wide ? wide_node_bytes : 0))
            fail(f_wide_node_bytes, "= " + num(n) + ", expected " + num(wide ? wide_node_bytes : 0) + " for wide_layout " + num(info.wide_layout));
        if (const auto n = read<std::uint32_t>(file, f_block_bytes); n != (wide ? block_bytes : 0))
            fail(f_block_bytes, "= " + num(n) + ", expected " + num(wide ? block_bytes : 0) + " for wide_layout " + num(info.wide_layout));
        if (const auto r = read<std::uint32_t>(file, f_wide_reserved); r != 0) fail(f_wide_reserved, "is not zero");
        // Loose bounds of a valid tree, which keep the sizes below from overflowing: every block holds at
        // least one of the triangle_count slots, and there are fewer wide nodes than binary ones could be.
        info.wide_node_count = read<std::uint64_t>(file, f_wide_node_count);
        if (wide ? (info.wide_node_count == 0 || info.wide_node_count > 2 * info.triangle_count) : info.wide_node_count != 0)
            fail(f_wide_node_count, "= " + num(info.wide_node_count) + " is impossible for wide_layout " + num(info.wide_layout) +
                                        " and " + num(info.triangle_count) + " triangles");
        info.block_count = read<std::uint64_t>(file, f_block_count);
        if (wide ? (info.block_count == 0 || info.block_count > info.triangle_count) : info.block_count != 0)
            fail(f_block_count, "= " + num(info.block_count) + " is impossible for wide_layout " + num(info.wide_layout) +
                                    " and " + num(info.triangle_count) + " triangles");
        for (const Field* f : {&f_wide_nodes_offset, &f_wide_nodes_bytes, &f_blocks_offset, &f_blocks_bytes})
            read<std::uint64_t>(file, *f);
    }
    const std::uint64_t meta_offset = read<std::uint64_t>(file, f_metadata_offset);
    if (meta_offset > (std::uint64_t{1} << 62)) fail(f_metadata_offset, "= " + num(meta_offset) + " is impossibly large");
    info.file_bytes = meta_offset + info.metadata_bytes;
    return info;
}

// Where each array lies (all checked by read_section); wide_nodes and blocks are empty without a wide form.
template <class T>
struct Sections {
    Section nodes, prims, tris, wide_nodes, blocks, meta;
};
template <class T>
Sections<T> read_sections(std::span<const std::byte> file, const FileInfo& info) {
    Sections<T> s{};
    s.nodes = read_section(file, f_nodes_offset, f_nodes_bytes, info.node_count * sizeof(BinaryNode<T>),
                           info.version == 1 ? header_bytes_v1 : header_bytes, "node");
    s.prims = read_section(file, f_prim_ids_offset, f_prim_ids_bytes, info.prim_id_count * 4, s.nodes.offset + s.nodes.bytes, "prim_id");
    s.tris = read_section(file, f_triangles_offset, f_triangles_bytes, info.triangle_count * sizeof(Triangle<T>),
                          s.prims.offset + s.prims.bytes, "triangle");
    std::uint64_t end = s.tris.offset + s.tris.bytes;
    if (info.version >= 2) {
        s.wide_nodes = read_section(file, f_wide_nodes_offset, f_wide_nodes_bytes, info.wide_node_count * wide_node_bytes, end, "wide node");
        s.blocks = read_section(file, f_blocks_offset, f_blocks_bytes, info.block_count * block_bytes,
                                s.wide_nodes.offset + s.wide_nodes.bytes, "block");
        end = s.blocks.offset + s.blocks.bytes;
    }
    s.meta = read_section(file, f_metadata_offset, f_metadata_bytes, info.metadata_bytes, end, "metadata");
    return s;
}

// Element by element over an array of T stored in the file at any alignment, by value: what lets a vector
// be filled from the file in one copy, without first value-initializing it (resize) and then overwriting it.
template <class T>
class FileElements {
public:
    using iterator_category = std::random_access_iterator_tag;
    using value_type = T;
    using difference_type = std::ptrdiff_t;
    using pointer = const T*;
    using reference = T;

    FileElements() = default;
    explicit FileElements(const std::byte* p) : p_(p) {}
    T operator*() const {
        T x;
        std::memcpy(static_cast<void*>(&x), p_, sizeof(T));
        return x;
    }
    T operator[](difference_type i) const { return *(*this + i); }
    FileElements& operator++() { p_ += sizeof(T); return *this; }
    FileElements operator++(int) { FileElements r = *this; ++*this; return r; }
    FileElements& operator--() { p_ -= sizeof(T); return *this; }
    FileElements operator--(int) { FileElements r = *this; --*this; return r; }
    FileElements& operator+=(difference_type n) { p_ += n * difference_type(sizeof(T)); return *this; }
    FileElements& operator-=(difference_type n) { p_ -= n * difference_type(sizeof(T)); return *this; }
    friend FileElements operator+(FileElements a, difference_type n) { return a += n; }
    friend FileElements operator+(difference_type n, FileElements a) { return a += n; }
    friend FileElements operator-(FileElements a, difference_type n) { return a -= n; }
    friend difference_type operator-(FileElements a, FileElements b) { return (a.p_ - b.p_) / difference_type(sizeof(T)); }
    friend bool operator==(FileElements a, FileElements b) { return a.p_ == b.p_; }
    friend auto operator<=>(FileElements a, FileElements b) { return a.p_ <=> b.p_; }

private:
    const std::byte* p_ = nullptr;
};

// Asks for 2 MiB pages under a fresh, untouched allocation of `bytes` (Linux; a hint, nothing else changes):
// copying into new memory faults it in a page at a time, and with 4 KiB pages those faults, not the copy,
// were most of a load (128 MB copied into fresh memory: ~190 ms with 4 KiB pages, ~50 ms with 2 MiB pages,
// on the 2-core VM of docs/BENCHMARKS.md).
inline void advise_huge_pages([[maybe_unused]] void* data, [[maybe_unused]] std::size_t bytes) {
#if defined(BOXWOOD_HAVE_MMAP) && defined(MADV_HUGEPAGE)
    constexpr std::uintptr_t page = 4096, huge = std::uintptr_t{2} << 20;
    if (bytes < 2 * huge) return;
    const auto begin = (reinterpret_cast<std::uintptr_t>(data) + page - 1) & ~(page - 1);
    const auto end = (reinterpret_cast<std::uintptr_t>(data) + bytes) & ~(page - 1);
    if (end > begin) (void)::madvise(reinterpret_cast<void*>(begin), end - begin, MADV_HUGEPAGE);
#endif
}

// One pass over the file that computes its checksum and copies the arrays out: the bytes are fed to the CRC
// in file order, a chunk at a time, and each chunk of an array is copied while it is still in cache, so the
// file is read from memory once.
class ChecksummedReader {
public:
    explicit ChecksummedReader(std::span<const std::byte> file) : file_(file) {
        static constexpr std::array<std::byte, 4> zero{};
        crc_ = crc32c_update(crc32c_init, file.first(checksum_offset));
        crc_ = crc32c_update(crc_, zero);
        at_ = checksum_offset + 4;
    }
    // The array at `s` as count elements of T (the bytes between the previous array and this one go to the
    // CRC only); check(chunk, index of its first element) sees each chunk of the copy while it is in cache.
    template <class T, class Check>
    std::vector<T> array(const Section& s, Check&& check) {
        skip_to(s.offset);
        const std::size_t count = s.bytes / sizeof(T);
        std::vector<T> out;
        out.reserve(count);
        advise_huge_pages(out.data(), count * sizeof(T));
        // About 36 KiB (in L1/L2 for the copy), and at least three whole groups of three CRC stripes.
        constexpr std::size_t chunk = (9 * crc_stripe + sizeof(T) - 1) / sizeof(T);
        const std::byte* p = file_.data() + s.offset;
        for (std::size_t done = 0; done < count;) {
            const std::size_t k = std::min(chunk, count - done);
            crc_ = crc32c_update(crc_, {p, k * sizeof(T)});
            out.insert(out.end(), FileElements<T>(p), FileElements<T>(p + k * sizeof(T)));
            check(std::span<const T>(out.data() + done, k), done);
            p += k * sizeof(T);
            done += k;
        }
        at_ = s.offset + s.bytes;
        return out;
    }
    std::string text(const Section& s) {
        skip_to(s.offset);
        crc_ = crc32c_update(crc_, file_.subspan(s.offset, s.bytes));
        at_ = s.offset + s.bytes;
        return {reinterpret_cast<const char*>(file_.data() + s.offset), s.bytes};
    }
    // The CRC of the whole file (with the checksum field as zero), once every array has been read.
    [[nodiscard]] std::uint32_t checksum() {
        skip_to(file_.size());
        return ~crc_;
    }

private:
    void skip_to(std::uint64_t offset) {
        crc_ = crc32c_update(crc_, file_.subspan(at_, offset - at_));
        at_ = offset;
    }
    std::span<const std::byte> file_;
    std::uint32_t crc_;
    std::uint64_t at_;
};

[[noreturn]] inline void fail_checksum() {
    throw SerializeError("checksum", "corrupted BVH file: the CRC-32C checksum does not match its contents");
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
    auto where = [](std::uint32_t i) { return "nodes[" + std::to_string(i) + "]"; };
    while (!stack.empty()) {
        const Item it = stack.back();
        stack.pop_back();
        const BinaryNode<T>& node = nodes[it.node];
        if (node.is_leaf()) {
            if (std::uint64_t{node.index} + node.prim_count > prims)
                fail_array("nodes", where(it.node) + " is a leaf over primitives beyond prim_id_count");
            continue;
        }
        if (it.depth + 1 > max_tree_depth) fail_array("nodes", "the tree is deeper than " + std::to_string(max_tree_depth));
        if (node.index == 0 || std::uint64_t{node.index} + 1 >= n)
            fail_array("nodes", where(it.node) + " has children outside the node array");
        for (std::uint32_t c : {node.index, node.index + 1}) {
            if (seen[c]) fail_array("nodes", where(c) + " has two parents");
            seen[c] = 1;
            ++reached;
            stack.push_back({c, it.depth + 1});
        }
    }
    if (reached != n) fail_array("nodes", "some nodes are not reachable from the root");
    // Ids are what hits report; a spatial-split tree lists some triangles more than once, so repeats are fine.
    for (std::size_t i = 0; i < prims; ++i)
        if (m.bvh.prim_ids[i] >= prims)
            fail_array("prim_ids", "prim_ids[" + std::to_string(i) + "] = " + std::to_string(m.bvh.prim_ids[i]) + " is out of range");
}

// The same for the stored wide form (see the file comment): what traverse/wide_kernel.inl and refit_wide
// rely on. `prims` is prim_id_count. (Declared here, defined after WideCheck, whose lane checks it shares.)
inline void check_wide_structure(const WideMeshBvh<WideNode<8>>& w, std::size_t prims);

// The same checks made in the loading pass itself, a chunk at a time while the chunk is in cache, without a
// depth-first walk (whose random reads of a large tree cost more than the rest of a load). Every builder and
// the collapse store children after their parents; for such a tree ("ordered": each inner child's index is
// larger than its parent's) one pass in index order finds every node's depth from its parent's, and the
// parent counts prove every node reached once (each non-root node has one parent, of a smaller index, so
// following parents ends at the root). finish() says whether that held; if not, the full walk above
// (check_structure, check_wide_structure) decides. Failures that do not depend on the order (ranges, a
// second parent, a depth that is already too large) are reported at once, with the same fields.
template <class T>
class BinaryCheck {
public:
    BinaryCheck(std::size_t nodes, std::size_t prims) : n_(nodes), prims_(prims), depth_(nodes, 0) {}

    void nodes(std::span<const BinaryNode<T>> chunk, std::size_t first) {
        for (std::size_t k = 0; k < chunk.size(); ++k) {
            const BinaryNode<T>& node = chunk[k];
            const std::size_t i = first + k;
            if (node.is_leaf()) {
                if (std::uint64_t{node.index} + node.prim_count > prims_)
                    fail_array("nodes", "nodes[" + num(i) + "] is a leaf over primitives beyond prim_id_count");
                continue;
            }
            const std::uint32_t c = node.index;
            if (c == 0 || std::uint64_t{c} + 1 >= n_) fail_array("nodes", "nodes[" + num(i) + "] has children outside the node array");
            if (depth_[c] != 0 || depth_[c + 1] != 0) fail_array("nodes", "nodes[" + num(depth_[c] ? c : c + 1) + "] has two parents");
            ordered_ = ordered_ && c > i && (i == 0 || depth_[i] != 0);
            const std::uint32_t d = std::uint32_t(depth_[i]) + 1;  // exact when ordered, else at most the depth
            if (d > max_tree_depth) fail_array("nodes", "the tree is deeper than " + num(max_tree_depth));
            depth_[c] = depth_[c + 1] = std::uint8_t(d);
            children_ += 2;
        }
    }
    void prim_ids(std::span<const std::uint32_t> chunk, std::size_t first) const {
        for (std::size_t k = 0; k < chunk.size(); ++k)
            if (chunk[k] >= prims_)
                fail_array("prim_ids", "prim_ids[" + num(first + k) + "] = " + num(chunk[k]) + " is out of range");
    }
    // True when the checks are complete; false when the tree is not ordered and needs check_structure.
    [[nodiscard]] bool finish() const {
        if (!ordered_) return false;
        if (n_ != 0 && children_ != n_ - 1) fail_array("nodes", "some nodes are not reachable from the root");
        return true;
    }

private:
    std::size_t n_, prims_, children_ = 0;
    std::vector<std::uint8_t> depth_;  // 0: no parent seen (yet); else the depth (<= max_tree_depth)
    bool ordered_ = true;
};
static_assert(max_tree_depth < 255);

class WideCheck {
public:
    WideCheck(std::size_t nodes, std::size_t blocks, std::size_t prims)
        : n_(nodes), nb_(blocks), prims_(prims), depth_(nodes, 0), in_leaf_(blocks, 0) {}

    void nodes(std::span<const WideNode<8>> chunk, std::size_t first) {
        for (std::size_t k = 0; k < chunk.size(); ++k) {
            const WideNode<8>& node = chunk[k];
            const std::size_t i = first + k;
            for (std::size_t l = 0; l < 8; ++l) {
                const std::uint32_t c = node.child[l];
                if (c == wide::empty_child) {
                    check_empty_lane(node, i, l);
                    continue;
                }
                if (wide::is_leaf(c)) {
                    leaf(c, i, l);
                    continue;
                }
                if (c >= n_) fail_array("wide_nodes", lane(i, l) + " has a child outside the wide node array");
                if (c == 0 || depth_[c] != 0) fail_array("wide_nodes", "wide_nodes[" + num(c) + "] has two parents");
                ordered_ = ordered_ && c > i && (i == 0 || depth_[i] != 0);
                const std::uint32_t d = std::uint32_t(depth_[i]) + 1;
                if (d > max_tree_depth) fail_array("wide_nodes", "the wide tree is deeper than " + num(max_tree_depth));
                depth_[c] = std::uint8_t(d);
                ++children_;
            }
        }
    }
    void blocks(std::span<const TriangleBlock> chunk, std::size_t first) const {
        for (std::size_t k = 0; k < chunk.size(); ++k) check_block(chunk[k], first + k, prims_);
    }
    [[nodiscard]] bool finish() const {
        if (covered_ != nb_) fail_array("wide_nodes", "some blocks are in no leaf");
        if (!ordered_) return false;
        if (children_ != n_ - 1) fail_array("wide_nodes", "some wide nodes are not reachable from the root");
        return true;
    }

    static std::string lane(std::size_t node, std::size_t l) { return "wide_nodes[" + num(node) + "] lane " + num(l); }
    // Only the box keeps traversal out of an empty lane (its word is not a valid leaf).
    static void check_empty_lane(const WideNode<8>& node, std::size_t i, std::size_t l) {
        constexpr float inf = std::numeric_limits<float>::infinity();
        if (!(node.bounds[0][l] == inf && node.bounds[1][l] == inf && node.bounds[2][l] == inf &&
              node.bounds[3][l] == -inf && node.bounds[4][l] == -inf && node.bounds[5][l] == -inf))
            fail_array("wide_nodes", lane(i, l) + " is empty but its box is not");
    }
    // Lane 0 holds a triangle (refit_wide pads from it), ids are in range, padding lanes are one point.
    static void check_block(const TriangleBlock& b, std::size_t i, std::size_t prims) {
        if (b.prim[0] == invalid_id) fail_array("blocks", "blocks[" + num(i) + "] lane 0 is padding");
        for (std::size_t l = 0; l < TriangleBlock::lanes; ++l) {
            if (b.prim[l] != invalid_id) {
                if (b.prim[l] >= prims)
                    fail_array("blocks", "blocks[" + num(i) + "] lane " + num(l) + " has prim id " + num(b.prim[l]) + ", out of range");
                continue;
            }
            for (std::size_t a = 0; a < 3; ++a) {
                const auto p0 = std::bit_cast<std::uint32_t>(b.p[0][a][l]);
                if (std::bit_cast<std::uint32_t>(b.p[1][a][l]) != p0 || std::bit_cast<std::uint32_t>(b.p[2][a][l]) != p0)
                    fail_array("blocks", "blocks[" + num(i) + "] lane " + num(l) + " is padding but not a single point");
            }
        }
    }

private:
    void leaf(std::uint32_t word, std::size_t i, std::size_t l) {
        const std::uint64_t first = wide::leaf_first(word), end = first + wide::leaf_count(word);
        if (end > nb_)
            fail_array("wide_nodes", lane(i, l) + " is a leaf over blocks " + num(first) + ".." + num(end) +
                                         ", beyond block_count = " + num(nb_));
        for (std::uint64_t b = first; b < end; ++b) {
            if (in_leaf_[b]) fail_array("wide_nodes", "blocks[" + num(b) + "] is in two leaves");
            in_leaf_[b] = 1;
        }
        covered_ += end - first;
    }
    std::size_t n_, nb_, prims_, children_ = 0, covered_ = 0;
    std::vector<std::uint8_t> depth_, in_leaf_;
    bool ordered_ = true;
};


inline void check_wide_structure(const WideMeshBvh<WideNode<8>>& w, std::size_t prims) {
    const std::size_t n = w.nodes.size(), nb = w.blocks.size();
    std::vector<std::uint8_t> seen(n, 0), in_leaf(nb, 0);
    struct Item {
        std::uint32_t node;
        std::uint32_t depth;
    };
    std::vector<Item> stack{{0, 0}};
    seen[0] = 1;
    std::size_t reached = 1, covered = 0;
    while (!stack.empty()) {
        const Item it = stack.back();
        stack.pop_back();
        const WideNode<8>& node = w.nodes[it.node];
        for (std::size_t l = 0; l < 8; ++l) {
            const std::uint32_t c = node.child[l];
            if (c == wide::empty_child) {
                WideCheck::check_empty_lane(node, it.node, l);
                continue;
            }
            if (wide::is_leaf(c)) {
                const std::uint64_t first = wide::leaf_first(c), end = first + wide::leaf_count(c);
                if (end > nb)
                    fail_array("wide_nodes", WideCheck::lane(it.node, l) + " is a leaf over blocks " + num(first) + ".." +
                                                 num(end) + ", beyond block_count = " + num(nb));
                for (std::uint64_t b = first; b < end; ++b) {
                    if (in_leaf[b]) fail_array("wide_nodes", "blocks[" + num(b) + "] is in two leaves");
                    in_leaf[b] = 1;
                }
                covered += end - first;
                continue;
            }
            if (c >= n) fail_array("wide_nodes", WideCheck::lane(it.node, l) + " has a child outside the wide node array");
            if (seen[c]) fail_array("wide_nodes", "wide_nodes[" + num(c) + "] has two parents");
            if (it.depth + 1 > max_tree_depth) fail_array("wide_nodes", "the wide tree is deeper than " + num(max_tree_depth));
            seen[c] = 1;
            ++reached;
            stack.push_back({c, it.depth + 1});
        }
    }
    if (reached != n) fail_array("wide_nodes", "some wide nodes are not reachable from the root");
    if (covered != nb) fail_array("wide_nodes", "some blocks are in no leaf");
    for (std::size_t i = 0; i < nb; ++i) WideCheck::check_block(w.blocks[i], i, prims);
}

}  // namespace serialize_detail

// The header's counts and scalar type after the header checks (not the checksum): to choose T before
// deserializing.
[[nodiscard]] inline FileInfo read_file_info(std::span<const std::byte> file) { return serialize_detail::read_header(file); }

// The file's bytes (format version 2) for `mesh` and an opaque metadata blob (at most 4 GiB - 1). A float
// mesh's wide form is stored when it has one.
template <class T>
[[nodiscard]] std::vector<std::byte> serialize_mesh_bvh(const MeshBvh<T>& mesh, std::string_view metadata = {}) {
    namespace d = serialize_detail;
    if (metadata.size() > std::numeric_limits<std::uint32_t>::max())
        throw std::invalid_argument("serialize_mesh_bvh: metadata is larger than 4 GiB");
    if (mesh.bvh.prim_ids.size() != mesh.triangles.size())
        throw std::invalid_argument("serialize_mesh_bvh: mesh.bvh.prim_ids and mesh.triangles differ in length");
    const bool wide = !mesh.wide.empty();
    const std::uint64_t nb = mesh.bvh.nodes.size() * sizeof(BinaryNode<T>), pb = mesh.bvh.prim_ids.size() * 4,
                        tb = mesh.triangles.size() * sizeof(Triangle<T>),
                        wb = mesh.wide.nodes.size() * sizeof(WideNode<8>),
                        bb = mesh.wide.blocks.size() * sizeof(TriangleBlock), mb = metadata.size();
    const std::uint64_t nodes_at = d::align_up(d::header_bytes), prims_at = d::align_up(nodes_at + nb),
                        tris_at = d::align_up(prims_at + pb), wide_at = d::align_up(tris_at + tb),
                        blocks_at = d::align_up(wide_at + wb), meta_at = d::align_up(blocks_at + bb);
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
    d::write<std::uint32_t>(file, d::f_wide_layout, wide ? d::wide_layout_wide8 : d::wide_layout_none);
    d::write<std::uint32_t>(file, d::f_wide_node_bytes, wide ? d::wide_node_bytes : 0);
    d::write<std::uint32_t>(file, d::f_block_bytes, wide ? d::block_bytes : 0);
    d::write<std::uint64_t>(file, d::f_wide_node_count, mesh.wide.nodes.size());
    d::write<std::uint64_t>(file, d::f_block_count, mesh.wide.blocks.size());
    d::write<std::uint64_t>(file, d::f_wide_nodes_offset, wide_at);
    d::write<std::uint64_t>(file, d::f_wide_nodes_bytes, wb);
    d::write<std::uint64_t>(file, d::f_blocks_offset, blocks_at);
    d::write<std::uint64_t>(file, d::f_blocks_bytes, bb);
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
    if (wb) std::memcpy(out.data() + wide_at, mesh.wide.nodes.data(), wb);  // no padding bytes (see the static_asserts)
    if (bb) std::memcpy(out.data() + blocks_at, mesh.wide.blocks.data(), bb);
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
    const std::uint32_t stored = d::read<std::uint32_t>(file, d::f_checksum);
    // The arrays' places are needed before the one pass that checks the checksum; a file whose places are
    // wrong reports its checksum first when that fails too (a damaged file, not a crafted one).
    d::Sections<T> s;
    try {
        s = d::read_sections<T>(file, info);
    } catch (const SerializeError&) {
        if (stored != d::file_checksum(file)) d::fail_checksum();
        throw;
    }
    // One pass: the checksum, the copies, and the checks that need no walk of the trees (see BinaryCheck).
    // A structural failure found before the checksum is known is reported as the checksum's when that
    // fails too.
    LoadedMeshBvh<T> out;
    d::BinaryCheck<T> binary(info.node_count, info.prim_id_count);
    std::optional<d::WideCheck> wide;
    if (info.wide_layout == d::wide_layout_wide8) wide.emplace(info.wide_node_count, info.block_count, info.prim_id_count);
    try {
        d::ChecksummedReader reader(file);
        out.mesh.bvh.nodes = reader.array<BinaryNode<T>>(s.nodes, [&](auto chunk, std::size_t at) { binary.nodes(chunk, at); });
        out.mesh.bvh.prim_ids = reader.array<std::uint32_t>(s.prims, [&](auto chunk, std::size_t at) { binary.prim_ids(chunk, at); });
        out.mesh.triangles = reader.array<Triangle<T>>(s.tris, [](auto, std::size_t) {});
        if constexpr (std::is_same_v<T, float>) {
            if (wide) {
                out.mesh.wide.nodes = reader.array<WideNode<8>>(s.wide_nodes, [&](auto chunk, std::size_t at) { wide->nodes(chunk, at); });
                out.mesh.wide.blocks = reader.array<TriangleBlock>(s.blocks, [&](auto chunk, std::size_t at) { wide->blocks(chunk, at); });
            }
        }
        out.metadata = reader.text(s.meta);
        if (reader.checksum() != stored) d::fail_checksum();
    } catch (const SerializeError& e) {
        if (e.field() != "checksum" && stored != d::file_checksum(file)) d::fail_checksum();
        throw;
    }
    if (!binary.finish()) d::check_structure(out.mesh);
    if constexpr (std::is_same_v<T, float>) {
        if (wide) {
            if (!wide->finish()) d::check_wide_structure(out.mesh.wide, out.mesh.bvh.prim_ids.size());
        } else {
            // No wide form in the file (version 1, or a tree saved without one): rebuilt from the checked tree.
            try {
                refresh_wide(out.mesh);
            } catch (const std::invalid_argument& e) {
                throw SerializeError("nodes", std::string("invalid BVH file: array 'nodes': its 8-wide form cannot be built: ") + e.what());
            }
        }
    }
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
