#include "stages/import/bag_check.hpp"

#include <bzlib.h>
#include <roslz4/lz4s.h>

#include <algorithm>
#include <cerrno>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <map>
#include <set>
#include <string>
#include <vector>

#include "pipeline/errors.hpp"

// ROS 1 bag format 2.0 (wiki.ros.org/Bags/Format/2.0): after the line
// "#ROSBAG V2.0\n", records of
//   uint32 header_len, header (fields: uint32 len, "name=value"),
//   uint32 data_len, data.
// The header's `op` says the kind: bag header, chunk (holding message and
// connection records), index data (after each chunk), connection and chunk
// info (after the chunks, where the bag header's index_pos points).

namespace gs::import::detail {
namespace fs = std::filesystem;

namespace {

constexpr uint8_t kOpMessage = 0x02, kOpBagHeader = 0x03, kOpIndex = 0x04, kOpChunk = 0x05,
                  kOpChunkInfo = 0x06, kOpConnection = 0x07;
constexpr uint64_t kMaxChunkBytes = uint64_t(1) << 30;  // rosbag writes chunks of ~768 KiB
constexpr uint32_t kMaxFieldBytes = 1000000;            // ros::Header::parse refuses longer fields
const char kMagic[] = "#ROSBAG V2.0\n";

using Fields = std::map<std::string, std::string>;

struct Record {
  uint64_t pos = 0;  // offset of its header length (in errors: of its chunk, for records inside one)
  uint8_t op = 0;
  Fields fields;
  uint64_t data_pos = 0;  // offset of its data (after data_len)
  uint32_t data_len = 0;
};

class BagFile {
 public:
  explicit BagFile(const fs::path& path) : path_(path), f_(std::fopen(path.c_str(), "rb")) {
    if (!f_) throw InputError(path, std::string("cannot open for reading: ") + std::strerror(errno));
    std::fseek(f_, 0, SEEK_END);
    size_ = uint64_t(std::ftell(f_));
  }
  ~BagFile() { std::fclose(f_); }
  BagFile(const BagFile&) = delete;
  BagFile& operator=(const BagFile&) = delete;

  uint64_t size() const { return size_; }

  [[noreturn]] void fail(uint64_t offset, const std::string& what) const {
    throw InputError(path_, "offset " + std::to_string(offset) + ": " + what + " (truncated or damaged bag)");
  }

  // n bytes at `pos`, which the caller has checked lie inside the file.
  std::string bytes(uint64_t pos, uint64_t n) const {
    std::string out(size_t(n), '\0');
    if (std::fseek(f_, long(pos), SEEK_SET) != 0 || std::fread(out.data(), 1, out.size(), f_) != out.size())
      fail(pos, "read failed");
    return out;
  }

  uint32_t u32(uint64_t pos, const char* what) const {
    if (pos > size_ || size_ - pos < 4) fail(pos, std::string("truncated: no room for the ") + what);
    uint32_t v;
    std::memcpy(&v, bytes(pos, 4).data(), 4);
    return v;
  }

 private:
  fs::path path_;
  std::FILE* f_;
  uint64_t size_ = 0;
};

// Header fields as ros::Header::parse reads them, checked first: every
// length inside the buffer, every field "name=value".
bool parse_fields(const char* p, size_t n, Fields& out, std::string& error) {
  size_t at = 0;
  while (at < n) {
    if (n - at < 4) return error = "a header field's length runs past the header", false;
    uint32_t len;
    std::memcpy(&len, p + at, 4);
    at += 4;
    if (len > n - at || len > kMaxFieldBytes)
      return error = "a header field of " + std::to_string(len) + " bytes runs past its header", false;
    const std::string line(p + at, len);
    at += len;
    const size_t eq = line.find('=');
    if (eq == std::string::npos) return error = "a header field has no '='", false;
    out[line.substr(0, eq)] = line.substr(eq + 1);
  }
  return true;
}

template <class T>
T field(const BagFile& f, const Record& r, const char* name) {
  const auto it = r.fields.find(name);
  if (it == r.fields.end()) f.fail(r.pos, std::string("record lacks its '") + name + "' field");
  if (it->second.size() != sizeof(T))
    f.fail(r.pos, std::string("field '") + name + "' has " + std::to_string(it->second.size()) + " bytes, expected " +
                      std::to_string(sizeof(T)));
  T v;
  std::memcpy(&v, it->second.data(), sizeof(T));
  return v;
}

// The record at `pos` of a buffer of `size` bytes (the file, or a chunk's
// uncompressed data when `chunk` is set: errors then name the chunk's offset
// and the byte inside it). `read(offset, n)` yields bytes the checks here
// have bounded.
template <class Read>
Record read_record(const BagFile& f, const Record* chunk, uint64_t pos, uint64_t size, Read read) {
  const auto bad = [&](uint64_t at, const std::string& what) {
    if (chunk) f.fail(chunk->pos, "inside the chunk, byte " + std::to_string(at) + ": " + what);
    f.fail(at, what);
  };
  Record r;
  r.pos = chunk ? chunk->pos : pos;
  if (size - pos < 4) bad(pos, "truncated record: no room for its header length");
  uint32_t header_len;
  std::memcpy(&header_len, read(pos, 4).data(), 4);
  if (header_len > size - pos - 4)
    bad(pos, "record header of " + std::to_string(header_len) + " bytes runs past the end (" +
                           std::to_string(size - pos - 4) + " bytes left)");
  const std::string header = read(pos + 4, header_len);
  std::string error;
  if (!parse_fields(header.data(), header.size(), r.fields, error)) bad(pos, error);
  const auto op = r.fields.find("op");
  if (op == r.fields.end() || op->second.size() != 1) bad(pos, "record header has no one-byte 'op'");
  r.op = uint8_t(op->second[0]);
  const uint64_t len_pos = pos + 4 + header_len;
  if (size - len_pos < 4) bad(len_pos, "truncated record: no room for its data length");
  std::memcpy(&r.data_len, read(len_pos, 4).data(), 4);
  r.data_pos = len_pos + 4;
  if (r.data_len > size - r.data_pos)
    bad(len_pos, "record data of " + std::to_string(r.data_len) + " bytes runs past the end (" +
                               std::to_string(size - r.data_pos) + " bytes left)");
  return r;
}

// bz2 data to `out`, true when it is exactly `size` bytes. The buffer grows
// with what the stream yields, never to a size only declared.
bool bunzip(std::string& in, uint32_t size, std::string& out) {
  bz_stream s;
  std::memset(&s, 0, sizeof s);
  if (BZ2_bzDecompressInit(&s, 0, 0) != BZ_OK) return false;
  s.next_in = in.data();
  s.avail_in = unsigned(in.size());
  int rc = BZ_OK;
  size_t have = 0;
  while (rc == BZ_OK) {
    const size_t step = std::min<size_t>(size_t(size) + 1 - have, size_t(1) << 20);
    if (step == 0) break;  // more than declared
    out.resize(have + step);
    s.next_out = out.data() + have;
    s.avail_out = unsigned(step);
    rc = BZ2_bzDecompress(&s);
    const size_t produced = step - s.avail_out;
    have += produced;
    if (rc == BZ_OK && produced == 0 && s.avail_in == 0) break;  // truncated stream
  }
  BZ2_bzDecompressEnd(&s);
  out.resize(have);
  return rc == BZ_STREAM_END && have == size;
}

// The chunk's records, uncompressed: message and connection records, each
// inside the chunk. Returns the offsets of its message records.
std::set<uint32_t> check_chunk(const BagFile& f, const Record& chunk, std::set<uint32_t>& connections) {
  const std::string compression = chunk.fields.count("compression") ? chunk.fields.at("compression") : "";
  const uint32_t size = field<uint32_t>(f, chunk, "size");
  if (compression != "none" && compression != "lz4" && compression != "bz2")
    f.fail(chunk.pos, "chunk compression '" + compression.substr(0, 20) + "' is not none, lz4 or bz2");
  if (size > kMaxChunkBytes)
    f.fail(chunk.pos, "chunk declares " + std::to_string(size) + " uncompressed bytes, more than 1 GiB");
  // LZ4 expands at most ~255 times: a larger size is a lie, refused before
  // any buffer is allocated.
  if (compression == "lz4" && size / 256 > uint64_t(chunk.data_len) + 4096)
    f.fail(chunk.pos, "lz4 chunk of " + std::to_string(chunk.data_len) + " bytes cannot hold the " +
                          std::to_string(size) + " bytes it declares");
  if (compression == "none" && size != chunk.data_len)
    f.fail(chunk.pos, "uncompressed chunk of " + std::to_string(chunk.data_len) + " bytes declares size " +
                          std::to_string(size));
  std::string data = f.bytes(chunk.data_pos, chunk.data_len);
  if (compression != "none") {
    std::string out;
    bool ok = false;
    if (compression == "lz4") {
      out.resize(size);
      unsigned int got = size;
      ok = roslz4_buffToBuffDecompress(data.data(), unsigned(data.size()), out.data(), &got) == ROSLZ4_OK &&
           got == size;
    } else {
      ok = bunzip(data, size, out);
    }
    if (!ok)
      f.fail(chunk.pos, "chunk does not decompress (" + compression + ") to its declared " + std::to_string(size) +
                            " bytes");
    data.swap(out);
  }
  const auto read = [&](uint64_t pos, uint64_t n) { return data.substr(size_t(pos), size_t(n)); };
  std::set<uint32_t> messages;
  uint64_t pos = 0;
  while (pos < data.size()) {
    const Record r = read_record(f, &chunk, pos, data.size(), read);
    if (r.op == kOpMessage) {
      field<uint32_t>(f, r, "conn");
      field<uint64_t>(f, r, "time");
      messages.insert(uint32_t(pos));
    } else if (r.op == kOpConnection) {
      connections.insert(field<uint32_t>(f, r, "conn"));
      Fields conn;
      std::string error;
      if (!parse_fields(data.data() + r.data_pos, r.data_len, conn, error))
        f.fail(chunk.pos, "inside the chunk, byte " + std::to_string(pos) + ": connection header: " + error);
    } else {
      f.fail(chunk.pos, "chunk holds a record of op " + std::to_string(r.op) + " (only messages and connections)");
    }
    pos = r.data_pos + r.data_len;
  }
  return messages;
}

}  // namespace

void check_bag_records(const fs::path& path) {
  const BagFile f(path);
  const size_t magic = sizeof kMagic - 1;
  const std::string head = f.bytes(0, std::min<uint64_t>(magic, f.size()));
  if (head.compare(0, 9, "#ROSBAG V") != 0)
    throw InputError(path, "offset 0: not a bag: does not start with '#ROSBAG V2.0'");
  if (head != kMagic) {
    const std::string version = head.substr(9, std::min<size_t>(3, head.size() - 9));
    throw InputError(path, "ROS bag format version " + version + ": only version 2.0 (ROS 1 since 2010) is read");
  }
  const auto read = [&](uint64_t pos, uint64_t n) { return f.bytes(pos, n); };

  uint64_t index_pos = 0;
  uint32_t connection_count = 0, chunk_count = 0;
  std::map<uint64_t, uint8_t> op_at;  // every top-level record's op by offset
  std::vector<uint64_t> order;        // their offsets in file order
  std::set<uint32_t> connections;     // declared connection ids
  std::vector<std::pair<uint64_t, uint32_t>> index_conns;  // (record offset, conn) of index records
  std::map<uint64_t, size_t> indexes_after;               // chunk offset -> index records after it
  std::vector<Record> chunk_infos;
  std::set<uint32_t> chunk_messages;  // message offsets of the chunk last read
  uint64_t last_chunk = 0;
  bool have_chunk = false;

  uint64_t pos = magic;
  while (pos < f.size()) {
    const Record r = read_record(f, nullptr, pos, f.size(), read);
    if (order.empty() && r.op != kOpBagHeader) f.fail(pos, "the first record is not the bag header");
    op_at[pos] = r.op;
    order.push_back(pos);
    switch (r.op) {
      case kOpBagHeader:
        if (order.size() != 1) f.fail(pos, "a second bag header");
        index_pos = field<uint64_t>(f, r, "index_pos");
        connection_count = field<uint32_t>(f, r, "conn_count");
        chunk_count = field<uint32_t>(f, r, "chunk_count");
        break;
      case kOpChunk:
        chunk_messages = check_chunk(f, r, connections);
        last_chunk = pos;
        have_chunk = true;
        indexes_after[pos] = 0;
        break;
      case kOpIndex: {
        if (!have_chunk) f.fail(pos, "index record before any chunk");
        if (field<uint32_t>(f, r, "ver") != 1) f.fail(pos, "index record version is not 1");
        const uint32_t count = field<uint32_t>(f, r, "count");
        index_conns.emplace_back(pos, field<uint32_t>(f, r, "conn"));
        if (uint64_t(count) * 12 != r.data_len)
          f.fail(pos, "index record of " + std::to_string(count) + " entries holds " + std::to_string(r.data_len) +
                          " bytes, expected 12 per entry");
        const std::string data = f.bytes(r.data_pos, r.data_len);
        for (uint32_t k = 0; k < count; ++k) {
          uint32_t offset;
          std::memcpy(&offset, data.data() + 12 * size_t(k) + 8, 4);
          if (!chunk_messages.count(offset))
            f.fail(pos, "index entry " + std::to_string(k) + " points at chunk offset " + std::to_string(offset) +
                            ", where no message record starts");
        }
        ++indexes_after[last_chunk];
        break;
      }
      case kOpConnection: {
        connections.insert(field<uint32_t>(f, r, "conn"));
        if (!r.fields.count("topic")) f.fail(pos, "connection record has no topic");
        Fields conn;
        std::string error;
        const std::string data = f.bytes(r.data_pos, r.data_len);
        if (!parse_fields(data.data(), data.size(), conn, error)) f.fail(r.data_pos, "connection header: " + error);
        break;
      }
      case kOpChunkInfo:
        if (field<uint32_t>(f, r, "ver") != 1) f.fail(pos, "chunk info version is not 1");
        field<uint64_t>(f, r, "chunk_pos");
        field<uint64_t>(f, r, "start_time");
        field<uint64_t>(f, r, "end_time");
        if (uint64_t(field<uint32_t>(f, r, "count")) * 8 != r.data_len)
          f.fail(pos, "chunk info's count disagrees with its " + std::to_string(r.data_len) + " bytes (8 per connection)");
        chunk_infos.push_back(r);
        break;
      case kOpMessage:
        f.fail(pos, "message record outside a chunk (format 1.2?)");
      default:
        f.fail(pos, "record of unknown op " + std::to_string(r.op));
    }
    pos = r.data_pos + r.data_len;
  }
  if (order.empty()) f.fail(magic, "no bag header record");
  if (index_pos == 0) return;  // unindexed: rosbag says so, with the cure

  // What rosbag reads at open: connection_count connection records from
  // index_pos, then chunk_count chunk infos, each naming a chunk followed by
  // one index record per connection it counts.
  auto it = std::find(order.begin(), order.end(), index_pos);
  if (it == order.end()) f.fail(0, "the bag header's index_pos " + std::to_string(index_pos) + " is no record's start");
  for (uint32_t k = 0; k < connection_count; ++k, ++it)
    if (it == order.end() || op_at[*it] != kOpConnection)
      f.fail(it == order.end() ? f.size() : *it, "the index holds fewer than the " + std::to_string(connection_count) +
                                                     " connection records the bag header declares");
  for (uint32_t k = 0; k < chunk_count; ++k, ++it)
    if (it == order.end() || op_at[*it] != kOpChunkInfo)
      f.fail(it == order.end() ? f.size() : *it, "the index holds fewer than the " + std::to_string(chunk_count) +
                                                     " chunk info records the bag header declares");
  for (const Record& info : chunk_infos) {
    const uint64_t chunk_pos = field<uint64_t>(f, info, "chunk_pos");
    const auto at = op_at.find(chunk_pos);
    if (at == op_at.end() || at->second != kOpChunk)
      f.fail(info.pos, "chunk info points at offset " + std::to_string(chunk_pos) + ", where no chunk starts");
    const uint32_t count = field<uint32_t>(f, info, "count");
    if (indexes_after[chunk_pos] < count)
      f.fail(chunk_pos, "chunk is followed by " + std::to_string(indexes_after[chunk_pos]) +
                            " index records, its chunk info declares " + std::to_string(count));
    const std::string data = f.bytes(info.data_pos, info.data_len);
    for (uint32_t k = 0; k < count; ++k) {
      uint32_t conn;
      std::memcpy(&conn, data.data() + 8 * size_t(k), 4);
      if (!connections.count(conn)) f.fail(info.pos, "chunk info names connection " + std::to_string(conn) + ", never declared");
    }
  }
  for (const auto& [at, conn] : index_conns)
    if (!connections.count(conn)) f.fail(at, "index record of connection " + std::to_string(conn) + ", never declared");
}

}  // namespace gs::import::detail
