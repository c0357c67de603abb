// MCAP files read from the published specification (mcap.dev/spec, major
// version 0): the channels and schemas, and every message in order. With a
// summary that holds chunk indexes the chunks are read through the index
// (in message-time order); without one the file is scanned record by record.
// Chunks may be uncompressed, zstd or lz4 (frame format); chunk CRCs, the
// summary CRC and (in a scan) the data-section CRC are checked when the
// writer set them. Damage is an InputError naming the file and the byte
// offset of the record.
#pragma once

#include <cstdint>
#include <filesystem>
#include <fstream>
#include <functional>
#include <map>
#include <string>
#include <vector>

namespace gs::import::detail {

// CRC-32 (ISO-HDLC, as zlib computes it) of `size` bytes, continuing `crc`.
uint32_t crc32(const uint8_t* data, size_t size, uint32_t crc = 0);

struct McapChannel {
  uint16_t id = 0;
  std::string topic, message_encoding;  // message_encoding: "cdr" for ROS 2
  std::string schema_name, schema_encoding;  // schema_name: "sensor_msgs/msg/PointCloud2"
};

struct McapMessage {
  uint16_t channel = 0;
  uint64_t log_time_ns = 0;
  const uint8_t* data = nullptr;
  size_t size = 0;
  uint64_t chunk_offset = 0;   // file offset of the chunk holding it; 0 when not in a chunk
  uint64_t record_offset = 0;  // offset of its record: in the chunk's records, or in the file
};

class McapReader {
 public:
  // Checks the magic at both ends and reads the footer and summary.
  explicit McapReader(const std::filesystem::path& file);
  // From the summary; after a scan (read()) also those met in the data.
  const std::map<uint16_t, McapChannel>& channels() const { return channels_; }
  bool indexed() const { return !chunk_indexes_.empty(); }
  std::string profile() const { return profile_; }
  std::string compression() const { return compression_; }  // of the first chunk read: none, zstd, lz4
  // Every message; `fn` returns false to stop.
  void read(const std::function<bool(const McapMessage&)>& fn);
  // "chunk at byte X, record at byte Y of its records" for error messages.
  static std::string where(const McapMessage& m);

 private:
  struct ChunkIndex {
    uint64_t start_time = 0, offset = 0, length = 0;
  };
  std::vector<uint8_t> read_at(uint64_t offset, uint64_t size, const char* what);
  // Records of `bytes` (a chunk's records, or the summary): schemas and
  // channels kept, messages handed to `fn`. False when `fn` stopped.
  bool records(const std::vector<uint8_t>& bytes, uint64_t chunk_offset, const std::function<bool(const McapMessage&)>* fn,
               const std::string& section);
  bool chunk(uint64_t offset, const std::vector<uint8_t>& content, const std::function<bool(const McapMessage&)>& fn);
  void scan(const std::function<bool(const McapMessage&)>& fn);

  std::filesystem::path file_;
  std::ifstream in_;
  uint64_t size_ = 0, summary_start_ = 0;
  std::string profile_, compression_ = "none";
  size_t chunks_seen_ = 0;
  std::map<uint16_t, std::pair<std::string, std::string>> schemas_;  // id -> name, encoding
  std::map<uint16_t, McapChannel> channels_;
  std::vector<ChunkIndex> chunk_indexes_;
};

}  // namespace gs::import::detail
