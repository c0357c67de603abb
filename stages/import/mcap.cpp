// MCAP reader (see mcap.hpp). Record layouts from the MCAP specification:
// <opcode u8><content length u64><content>, little-endian, strings and byte
// arrays with a u32 length, a chunk's records with a u64 length.
#include "stages/import/mcap.hpp"

#include <lz4frame.h>
#include <zstd.h>

#include <algorithm>
#include <array>
#include <cstring>

#include "pipeline/errors.hpp"
#include "pipeline/log.hpp"

namespace gs::import::detail {
namespace fs = std::filesystem;

namespace {

constexpr uint8_t kMagic[8] = {0x89, 'M', 'C', 'A', 'P', '0', '\r', '\n'};
enum Opcode : uint8_t {
  kHeader = 0x01, kFooter = 0x02, kSchema = 0x03, kChannel = 0x04, kMessage = 0x05, kChunk = 0x06,
  kChunkIndex = 0x08, kDataEnd = 0x0f,
};
constexpr uint64_t kFooterRecord = 1 + 8 + 20;      // opcode, length, summary_start, summary_offset_start, summary_crc
constexpr uint64_t kMaxRecord = uint64_t(1) << 32;  // 4 GiB: a larger length is damage, not data
// A chunk's records are the writer's buffer (rosbag2 writes 768 KiB, the mcap
// CLI 4 MiB, one oversized message a chunk of its own): 1 GiB decompressed is
// far above any, and keeps a damaged length from asking for memory.
constexpr uint64_t kMaxChunk = uint64_t(1) << 30;
// The most a codec makes of one compressed byte (the formats' limits): zstd
// regenerates at most one 128 KiB block from a 4-byte RLE block; an lz4
// sequence's length bytes add 255 each.
constexpr uint64_t kZstdMaxRatio = 131072 / 4, kLz4MaxRatio = 255;

// Fields of one record's content; reading past its end is an InputError.
struct Fields {
  const uint8_t* p;
  size_t n, pos = 0;
  const std::string& where;
  void need(size_t k) const {
    if (k > n - pos) throw InputError(where, strf("record ends at byte %zu of %zu, shorter than its fields", pos, n));
  }
  template <class T>
  T num() {
    need(sizeof(T));
    T v;
    std::memcpy(&v, p + pos, sizeof(T));
    pos += sizeof(T);
    return v;
  }
  std::string str() {
    const uint32_t k = num<uint32_t>();
    need(k);
    std::string s(reinterpret_cast<const char*>(p + pos), k);
    pos += k;
    return s;
  }
  void skip_bytes32() {  // a u32-length byte array or map
    const uint32_t k = num<uint32_t>();
    need(k);
    pos += k;
  }
};

std::vector<uint8_t> decompress(const std::string& compression, const uint8_t* src, size_t size, uint64_t out_size,
                                const std::string& where) {
  // Checked before the output is allocated: within the chunk bound and what
  // the codec can make of the chunk's bytes.
  if (!compression.empty() && compression != "zstd" && compression != "lz4")
    throw InputError(where, "unknown chunk compression '" + compression + "' (MCAP chunks are uncompressed, zstd or lz4)");
  if (compression.empty() && size != out_size)
    throw InputError(where, strf("uncompressed chunk holds %zu bytes, says %llu", size, (unsigned long long)out_size));
  const uint64_t ratio = compression.empty() ? 1 : compression == "zstd" ? kZstdMaxRatio : kLz4MaxRatio;
  const uint64_t most = std::min(kMaxChunk, uint64_t(size) * ratio + (compression.empty() ? 0 : 64));
  if (out_size > most)
    throw InputError(where, strf("chunk claims %llu uncompressed bytes from %zu bytes of %s (at most %llu)",
                                 (unsigned long long)out_size, size, compression.empty() ? "records" : compression.c_str(),
                                 (unsigned long long)most));
  std::vector<uint8_t> out(out_size);
  if (compression.empty()) {
    std::memcpy(out.data(), src, size);
  } else if (compression == "zstd") {
    const size_t n = ZSTD_decompress(out.data(), out.size(), src, size);
    if (ZSTD_isError(n)) throw InputError(where, std::string("zstd chunk does not decompress: ") + ZSTD_getErrorName(n));
    if (n != out_size) throw InputError(where, strf("zstd chunk holds %zu bytes, says %llu", n, (unsigned long long)out_size));
  } else {  // lz4
    LZ4F_dctx* ctx = nullptr;
    if (LZ4F_isError(LZ4F_createDecompressionContext(&ctx, LZ4F_VERSION))) throw std::bad_alloc();
    size_t in_pos = 0, out_pos = 0, ret = 1;
    while (ret != 0) {
      size_t dst = out.size() - out_pos, src_n = size - in_pos;
      ret = LZ4F_decompress(ctx, out.data() + out_pos, &dst, src + in_pos, &src_n, nullptr);
      if (LZ4F_isError(ret)) {
        LZ4F_freeDecompressionContext(ctx);
        throw InputError(where, std::string("lz4 chunk does not decompress: ") + LZ4F_getErrorName(ret));
      }
      in_pos += src_n;
      out_pos += dst;
      if (ret != 0 && src_n == 0 && dst == 0) break;  // input ended inside the frame
    }
    LZ4F_freeDecompressionContext(ctx);
    if (ret != 0 || out_pos != out_size)
      throw InputError(where, strf("lz4 chunk holds %zu bytes, says %llu", out_pos, (unsigned long long)out_size));
  }
  return out;
}

}  // namespace

uint32_t crc32(const uint8_t* data, size_t size, uint32_t crc) {
  static const std::array<uint32_t, 256> table = [] {
    std::array<uint32_t, 256> t{};
    for (uint32_t i = 0; i < 256; ++i) {
      uint32_t c = i;
      for (int k = 0; k < 8; ++k) c = (c & 1) ? 0xEDB88320u ^ (c >> 1) : c >> 1;
      t[i] = c;
    }
    return t;
  }();
  crc = ~crc;
  for (size_t i = 0; i < size; ++i) crc = table[(crc ^ data[i]) & 0xff] ^ (crc >> 8);
  return ~crc;
}

McapReader::McapReader(const fs::path& file) : file_(file), in_(file, std::ios::binary) {
  if (!in_) throw InputError(file, "cannot open the MCAP file");
  size_ = fs::file_size(file);
  const uint64_t min_size = 8 + kFooterRecord + 8;
  const auto head = read_at(0, std::min<uint64_t>(8, size_), "the leading magic");
  if (head.size() < 8 || std::memcmp(head.data(), kMagic, 8) != 0)
    throw InputError(file, "not an MCAP file (no MCAP magic at byte 0)");
  const auto tail = size_ >= min_size ? read_at(size_ - 8, 8, "the closing magic") : std::vector<uint8_t>();
  if (tail.size() < 8 || std::memcmp(tail.data(), kMagic, 8) != 0)
    throw InputError(file, strf("truncated MCAP: no closing magic at byte %llu (the recording stopped before the file "
                                "was finished; `mcap recover` rewrites what it holds into a whole file)",
                                (unsigned long long)(size_ >= 8 ? size_ - 8 : 0)));
  const uint64_t footer_at = size_ - 8 - kFooterRecord;
  const auto footer = read_at(footer_at, kFooterRecord, "the footer");
  uint64_t length = 0, summary_offset_start = 0;
  uint32_t summary_crc = 0;
  std::memcpy(&length, footer.data() + 1, 8);
  std::memcpy(&summary_start_, footer.data() + 9, 8);
  std::memcpy(&summary_offset_start, footer.data() + 17, 8);
  std::memcpy(&summary_crc, footer.data() + 25, 4);
  if (footer[0] != kFooter || length != 20)
    throw InputError(file, strf("damaged MCAP: no footer record at byte %llu", (unsigned long long)footer_at));
  // The header record: the profile ("ros2" for rosbag2).
  const auto hdr = read_at(8, 9, "the header record");
  uint64_t hdr_len = 0;
  std::memcpy(&hdr_len, hdr.data() + 1, 8);
  if (hdr[0] != kHeader || hdr_len > size_) throw InputError(file, "damaged MCAP: no header record at byte 8");
  const auto hdr_content = read_at(17, hdr_len, "the header record");
  const std::string where = file.string() + ": header record at byte 8";
  profile_ = Fields{hdr_content.data(), hdr_content.size(), 0, where}.str();

  if (summary_start_ == 0) return;  // no summary: read() scans
  if (summary_start_ > footer_at)
    throw InputError(file, strf("damaged MCAP: summary_start %llu lies beyond the footer", (unsigned long long)summary_start_));
  const auto summary = read_at(summary_start_, footer_at - summary_start_, "the summary");
  if (summary_crc != 0) {
    uint32_t crc = crc32(summary.data(), summary.size());
    crc = crc32(footer.data(), 1 + 8 + 16, crc);
    if (crc != summary_crc)
      throw InputError(file, strf("summary CRC mismatch (summary at byte %llu: computed 0x%08x, footer says 0x%08x)",
                                  (unsigned long long)summary_start_, crc, summary_crc));
  }
  records(summary, 0, nullptr, "summary");
  std::stable_sort(chunk_indexes_.begin(), chunk_indexes_.end(),
                   [](const ChunkIndex& a, const ChunkIndex& b) { return a.start_time < b.start_time; });
}

std::vector<uint8_t> McapReader::read_at(uint64_t offset, uint64_t size, const char* what) {
  if (offset > size_ || size > size_ - offset)
    throw InputError(file_, strf("truncated MCAP: %s (%llu bytes at byte %llu) runs past the end of the file "
                                 "(%llu bytes)", what, (unsigned long long)size, (unsigned long long)offset,
                                 (unsigned long long)size_));
  std::vector<uint8_t> b(size);
  in_.clear();
  in_.seekg(std::streamoff(offset));
  in_.read(reinterpret_cast<char*>(b.data()), std::streamsize(size));
  if (uint64_t(in_.gcount()) != size) throw InputError(file_, strf("cannot read %s at byte %llu", what, (unsigned long long)offset));
  return b;
}

bool McapReader::records(const std::vector<uint8_t>& bytes, uint64_t chunk_offset,
                         const std::function<bool(const McapMessage&)>* fn, const std::string& section) {
  size_t pos = 0;
  while (pos < bytes.size()) {
    const std::string where = file_.string() + strf(": %s, record at byte %zu", section.c_str(), pos);
    if (bytes.size() - pos < 9) throw InputError(where, "record header runs past the end of the " + section);
    const uint8_t op = bytes[pos];
    uint64_t len = 0;
    std::memcpy(&len, bytes.data() + pos + 1, 8);
    if (len > bytes.size() - pos - 9) throw InputError(where, strf("record of %llu bytes runs past the end of the %s",
                                                                   (unsigned long long)len, section.c_str()));
    Fields f{bytes.data() + pos + 9, size_t(len), 0, where};
    if (op == kSchema) {
      const uint16_t id = f.num<uint16_t>();
      const std::string name = f.str();
      schemas_[id] = {name, f.str()};
    } else if (op == kChannel) {
      McapChannel c;
      c.id = f.num<uint16_t>();
      const uint16_t schema = f.num<uint16_t>();
      c.topic = f.str();
      c.message_encoding = f.str();
      if (schemas_.count(schema)) std::tie(c.schema_name, c.schema_encoding) = schemas_[schema];
      else if (schema != 0) throw InputError(where, strf("channel %s names schema %u, which comes nowhere before it", c.topic.c_str(), schema));
      channels_[c.id] = c;
    } else if (op == kMessage && fn) {
      McapMessage m;
      m.channel = f.num<uint16_t>();
      f.num<uint32_t>();  // sequence
      m.log_time_ns = f.num<uint64_t>();
      f.num<uint64_t>();  // publish_time
      m.data = f.p + f.pos;
      m.size = f.n - f.pos;
      m.chunk_offset = chunk_offset;
      m.record_offset = pos;
      if (!channels_.count(m.channel)) throw InputError(where, strf("message on channel %u, which comes nowhere before it", m.channel));
      if (!(*fn)(m)) return false;
    } else if (op == kChunkIndex) {
      ChunkIndex c;
      c.start_time = f.num<uint64_t>();
      f.num<uint64_t>();  // message_end_time
      c.offset = f.num<uint64_t>();
      c.length = f.num<uint64_t>();
      chunk_indexes_.push_back(c);
    }
    pos += 9 + size_t(len);
  }
  return true;
}

bool McapReader::chunk(uint64_t offset, const std::vector<uint8_t>& content,
                       const std::function<bool(const McapMessage&)>& fn) {
  const std::string where = file_.string() + strf(": chunk at byte %llu", (unsigned long long)offset);
  Fields f{content.data(), content.size(), 0, where};
  f.num<uint64_t>();  // message_start_time
  f.num<uint64_t>();  // message_end_time
  const uint64_t uncompressed_size = f.num<uint64_t>();
  const uint32_t uncompressed_crc = f.num<uint32_t>();
  const std::string compression = f.str();
  const uint64_t n = f.num<uint64_t>();
  if (n > f.n - f.pos) throw InputError(where, strf("records of %llu bytes run past the end of the chunk", (unsigned long long)n));
  if (chunks_seen_++ == 0) compression_ = compression.empty() ? "none" : compression;
  const auto bytes = decompress(compression, f.p + f.pos, size_t(n), uncompressed_size, where);
  if (uncompressed_crc != 0) {
    const uint32_t crc = crc32(bytes.data(), bytes.size());
    if (crc != uncompressed_crc)
      throw InputError(where, strf("CRC mismatch (records CRC-32 0x%08x, the chunk says 0x%08x)", crc, uncompressed_crc));
  }
  return records(bytes, offset, &fn, strf("chunk at byte %llu", (unsigned long long)offset));
}

void McapReader::scan(const std::function<bool(const McapMessage&)>& fn) {
  uint64_t pos = 8;
  uint32_t crc = crc32(kMagic, 8);
  const uint64_t end = size_ - 8 - kFooterRecord;
  while (pos < end) {
    const auto head = read_at(pos, 9, strf("the record at byte %llu", (unsigned long long)pos).c_str());
    uint64_t len = 0;
    std::memcpy(&len, head.data() + 1, 8);
    if (len > kMaxRecord || len > end - pos - 9)
      throw InputError(file_, strf("truncated MCAP: record at byte %llu (opcode 0x%02x) of %llu bytes runs past the "
                                   "end of the data", (unsigned long long)pos, head[0], (unsigned long long)len));
    const uint8_t op = head[0];
    if (op == kDataEnd) {
      const auto content = read_at(pos + 9, len, "the data end record");
      uint32_t expected = 0;
      if (content.size() >= 4) std::memcpy(&expected, content.data(), 4);
      if (expected != 0 && expected != crc)
        throw InputError(file_, strf("data section CRC mismatch (data end at byte %llu: computed 0x%08x, the file "
                                     "says 0x%08x)", (unsigned long long)pos, crc, expected));
      return;
    }
    const auto content = read_at(pos + 9, len, strf("the record at byte %llu", (unsigned long long)pos).c_str());
    crc = crc32(head.data(), 9, crc);
    crc = crc32(content.data(), content.size(), crc);
    if (op == kChunk) {
      if (!chunk(pos, content, fn)) return;
    } else if (op == kSchema || op == kChannel || op == kMessage) {
      // A record outside chunks: parsed as a one-record section, offsets in the file.
      std::vector<uint8_t> one(head);
      one.insert(one.end(), content.begin(), content.end());
      const std::function<bool(const McapMessage&)> at_pos = [&](const McapMessage& m) {
        McapMessage in_file = m;
        in_file.record_offset = pos;
        return fn(in_file);
      };
      if (!records(one, 0, &at_pos, strf("data at byte %llu", (unsigned long long)pos))) return;
    }
    pos += 9 + len;
  }
  throw InputError(file_, "damaged MCAP: the data section has no data end record");
}

void McapReader::read(const std::function<bool(const McapMessage&)>& fn) {
  if (!indexed()) return scan(fn);
  for (const ChunkIndex& c : chunk_indexes_) {
    const auto head = read_at(c.offset, 9, strf("the chunk at byte %llu", (unsigned long long)c.offset).c_str());
    uint64_t len = 0;
    std::memcpy(&len, head.data() + 1, 8);
    if (head[0] != kChunk || len + 9 != c.length)
      throw InputError(file_, strf("damaged MCAP: the chunk index points at byte %llu, where no chunk of %llu bytes is",
                                   (unsigned long long)c.offset, (unsigned long long)c.length));
    const auto content = read_at(c.offset + 9, len, strf("the chunk at byte %llu", (unsigned long long)c.offset).c_str());
    if (!chunk(c.offset, content, fn)) return;
  }
}

std::string McapReader::where(const McapMessage& m) {
  if (m.chunk_offset == 0) return strf("message record at byte %llu", (unsigned long long)m.record_offset);
  return strf("chunk at byte %llu, message record at byte %llu of its records", (unsigned long long)m.chunk_offset,
              (unsigned long long)m.record_offset);
}

}  // namespace gs::import::detail
