// rosbag2 folders, .db3 and .mcap files as a BagSource (see ros2_bag.hpp).
#include "stages/import/ros2_bag.hpp"

#include <sqlite3.h>
#include <unistd.h>
#include <yaml-cpp/yaml.h>
#include <zstd.h>

#include <algorithm>
#include <cstring>
#include <fstream>
#include <limits>
#include <map>
#include <set>

#include "pipeline/errors.hpp"
#include "pipeline/log.hpp"
#include "stages/import/cdr.hpp"
#include "stages/import/mcap.hpp"

namespace gs::import::detail {
namespace fs = std::filesystem;
using nlohmann::json;

std::vector<uint8_t> zstd_decompress(const uint8_t* data, size_t size, const std::string& where) {
  // A message regenerates at most 32768 bytes a compressed byte (zstd's
  // 4-byte RLE block of 128 KiB) and 1 GiB in all (no sensor message is
  // near that): beyond either the data is damaged, and stops growing memory.
  const uint64_t max_out = std::min<uint64_t>(uint64_t(1) << 30, uint64_t(size) * (131072 / 4));
  ZSTD_DStream* z = ZSTD_createDStream();
  std::vector<uint8_t> out;
  std::vector<uint8_t> buf(ZSTD_DStreamOutSize());
  ZSTD_inBuffer in{data, size, 0};
  size_t ret = 1;
  bool full = false;  // a full output buffer may hold back more output
  while (in.pos < in.size || full) {
    ZSTD_outBuffer o{buf.data(), buf.size(), 0};
    ret = ZSTD_decompressStream(z, &o, &in);
    if (ZSTD_isError(ret)) {
      ZSTD_freeDStream(z);
      throw InputError(where, std::string("zstd data does not decompress: ") + ZSTD_getErrorName(ret));
    }
    if (out.size() + o.pos > max_out) {
      ZSTD_freeDStream(z);
      throw InputError(where, strf("zstd data of %zu bytes decompresses to more than %llu", size, (unsigned long long)max_out));
    }
    out.insert(out.end(), buf.data(), buf.data() + o.pos);
    full = o.pos == o.size;
  }
  ZSTD_freeDStream(z);
  if (ret != 0) throw InputError(where, "zstd data ends inside a frame (truncated)");
  return out;
}

namespace {

// "4096 bytes", "1.5 GiB": a size for a message.
std::string size_text(uint64_t bytes) {
  if (bytes < 1024) return strf("%llu bytes", (unsigned long long)bytes);
  const char* units[] = {"KiB", "MiB", "GiB", "TiB"};
  double v = double(bytes) / 1024.0;
  int u = 0;
  while (v >= 1024.0 && u < 3) v /= 1024.0, ++u;
  return strf("%.1f %s", v, units[u]);
}

}  // namespace

void decompress_zstd_file(const fs::path& file, const fs::path& out, uint64_t max_bytes) {
  const fs::path dir = out.has_parent_path() ? out.parent_path() : fs::path(".");
  constexpr uint64_t kUnknown = std::numeric_limits<uint64_t>::max();
  // The free space of the temporary folder's file system; unknown (the cap
  // alone bounds the output) when it cannot be told.
  const auto available = [&]() {
    std::error_code ec;
    const fs::space_info s = fs::space(dir, ec);
    return ec || s.available == static_cast<uintmax_t>(-1) ? kUnknown : uint64_t(s.available);
  };
  const uint64_t free_at_start = available();
  // The bound of the whole output, from the free space measured when
  // `written_then` bytes of it were on disk: the cap, or those bytes plus the
  // free space less the margin, the smaller.
  uint64_t free_bytes = free_at_start;
  const auto bound = [&](uint64_t written_then) {
    if (free_bytes == kUnknown) return max_bytes;
    const uint64_t room = free_bytes > kTempSpaceMarginBytes ? free_bytes - kTempSpaceMarginBytes : 0;
    return std::min(max_bytes, written_then + room);
  };
  const auto too_big = [&](uint64_t limit) {
    return InputError(file, strf("zstd file decompresses to more than %s (the smaller of the cap, %s, and the free "
                                 "space in the temporary folder less %s); free space in TMPDIR %s: %s (set TMPDIR "
                                 "to a larger file system, or decompress the bag first)",
                                 size_text(limit).c_str(), size_text(max_bytes).c_str(),
                                 size_text(kTempSpaceMarginBytes).c_str(), dir.string().c_str(),
                                 free_at_start == kUnknown ? "unknown" : size_text(free_at_start).c_str()));
  };
  std::ifstream in(file, std::ios::binary);
  std::vector<char> src(ZSTD_DStreamInSize()), dst(ZSTD_DStreamOutSize());
  in.read(src.data(), std::streamsize(src.size()));
  size_t have = size_t(in.gcount());
  // Before writing: the first frame's content size, when its header states it.
  const unsigned long long stated = ZSTD_getFrameContentSize(src.data(), have);
  if (stated != ZSTD_CONTENTSIZE_UNKNOWN && stated != ZSTD_CONTENTSIZE_ERROR && stated > bound(0))
    throw too_big(bound(0));
  std::ofstream o(out, std::ios::binary | std::ios::trunc);
  try {
    std::unique_ptr<ZSTD_DStream, size_t (*)(ZSTD_DStream*)> z(ZSTD_createDStream(), ZSTD_freeDStream);
    constexpr uint64_t kRecheckBytes = uint64_t(64) << 20;  // the free space looked at again this often
    uint64_t written = 0, checked_at = 0;
    size_t ret = 0;
    while (have > 0) {
      ZSTD_inBuffer i{src.data(), have, 0};
      bool full = false;  // a full output buffer may hold back more output
      while (i.pos < i.size || full) {
        ZSTD_outBuffer b{dst.data(), dst.size(), 0};
        ret = ZSTD_decompressStream(z.get(), &b, &i);
        if (ZSTD_isError(ret)) throw InputError(file, std::string("zstd file does not decompress: ") + ZSTD_getErrorName(ret));
        if (written - checked_at >= kRecheckBytes) {  // others may be filling the file system too
          free_bytes = available();
          checked_at = written;
        }
        const uint64_t limit = bound(checked_at);
        if (written + b.pos > limit) throw too_big(limit);
        o.write(dst.data(), std::streamsize(b.pos));
        if (!o) throw InputError(out, "cannot write the decompressed storage file");
        written += b.pos;
        full = b.pos == b.size;
      }
      in.read(src.data(), std::streamsize(src.size()));
      have = size_t(in.gcount());
    }
    if (ret != 0) throw InputError(file, "zstd file ends inside a frame (truncated)");
    o.close();
    if (!o) throw InputError(out, "cannot write the decompressed storage file");
  } catch (...) {
    o.close();
    std::error_code ec;
    fs::remove(out, ec);  // no partial storage file left behind
    throw;
  }
}

namespace {

const uint8_t kSqliteMagic[16] = {'S', 'Q', 'L', 'i', 't', 'e', ' ', 'f', 'o', 'r', 'm', 'a', 't', ' ', '3', 0};
const uint8_t kMcapMagic[8] = {0x89, 'M', 'C', 'A', 'P', '0', '\r', '\n'};

std::string head_of(const fs::path& file, size_t n) {
  std::ifstream in(file, std::ios::binary);
  std::string s(n, '\0');
  in.read(s.data(), std::streamsize(n));
  s.resize(size_t(in.gcount()));
  return s;
}

bool starts_with(const std::string& head, const uint8_t* magic, size_t n) {
  return head.size() >= n && std::memcmp(head.data(), magic, n) == 0;
}

// One message as the storage hands it out, before decoding.
struct RawMessage {
  std::string topic;
  uint64_t time_ns = 0;
  const uint8_t* data = nullptr;
  size_t size = 0;
  std::string where;  // "(...)" after "TOPIC message N": the record in the storage
};

using RawFn = std::function<bool(const RawMessage&)>;

// One storage file of a bag.
class StorageFile {
 public:
  virtual ~StorageFile() = default;
  // topic -> type, serialization format
  virtual std::map<std::string, std::pair<std::string, std::string>> topics() = 0;
  virtual void read(const std::set<std::string>& topics, const RawFn& fn) = 0;
  virtual std::string compression() { return "none"; }
  // Message count and first and last record time [ns] of each topic.
  struct Count {
    size_t messages = 0;
    uint64_t first_ns = 0, last_ns = 0;
  };
  virtual std::map<std::string, Count> counts() {
    std::set<std::string> all;
    for (const auto& [name, type_format] : topics()) all.insert(name);
    std::map<std::string, Count> out;
    read(all, [&](const RawMessage& m) {
      Count& c = out[m.topic];
      c.first_ns = c.messages ? std::min(c.first_ns, m.time_ns) : m.time_ns;
      c.last_ns = c.messages ? std::max(c.last_ns, m.time_ns) : m.time_ns;
      ++c.messages;
      return true;
    });
    return out;
  }
};

class McapFile : public StorageFile {
 public:
  explicit McapFile(const fs::path& file) : reader_(file) {}
  std::map<std::string, std::pair<std::string, std::string>> topics() override {
    // Without a summary (or one without channels) the channels are known after a scan.
    if ((!reader_.indexed() || reader_.channels().empty()) && !scanned_) {
      reader_.read([](const McapMessage&) { return true; });
      scanned_ = true;
    }
    std::map<std::string, std::pair<std::string, std::string>> out;
    for (const auto& [id, c] : reader_.channels()) out[c.topic] = {c.schema_name, c.message_encoding};
    return out;
  }
  void read(const std::set<std::string>& topics, const RawFn& fn) override {
    reader_.read([&](const McapMessage& m) {
      const McapChannel& c = reader_.channels().at(m.channel);
      if (!topics.count(c.topic)) return true;
      return fn({c.topic, m.log_time_ns, m.data, m.size, McapReader::where(m)});
    });
  }
  std::string compression() override { return reader_.compression(); }

 private:
  McapReader reader_;
  bool scanned_ = false;
};

class SqliteFile : public StorageFile {
 public:
  explicit SqliteFile(const fs::path& file) : file_(file) {
    if (sqlite3_open_v2(file.c_str(), &db_, SQLITE_OPEN_READONLY, nullptr) != SQLITE_OK) {
      const std::string e = db_ ? sqlite3_errmsg(db_) : "out of memory";
      sqlite3_close(db_);
      throw InputError(file, "cannot open as a rosbag2 sqlite3 file: " + e);
    }
  }
  ~SqliteFile() override { sqlite3_close(db_); }

  std::map<std::string, std::pair<std::string, std::string>> topics() override {
    std::map<std::string, std::pair<std::string, std::string>> out;
    query("SELECT id, name, type, serialization_format FROM topics", [&](sqlite3_stmt* s) {
      const std::string name = text(s, 1);
      ids_[sqlite3_column_int64(s, 0)] = name;
      out[name] = {text(s, 2), text(s, 3)};
    });
    return out;
  }

  std::map<std::string, Count> counts() override {
    if (ids_.empty()) topics();
    std::map<std::string, Count> out;
    query("SELECT topic_id, COUNT(*), MIN(timestamp), MAX(timestamp) FROM messages GROUP BY topic_id",
          [&](sqlite3_stmt* s) {
            const auto id = ids_.find(sqlite3_column_int64(s, 0));
            if (id == ids_.end()) return;
            out[id->second] = {size_t(sqlite3_column_int64(s, 1)), uint64_t(sqlite3_column_int64(s, 2)),
                               uint64_t(sqlite3_column_int64(s, 3))};
          });
    return out;
  }

  void read(const std::set<std::string>& topics, const RawFn& fn) override {
    if (ids_.empty()) this->topics();
    std::string in;
    for (const auto& [id, name] : ids_)
      if (topics.count(name)) in += (in.empty() ? "" : ",") + std::to_string(id);
    if (in.empty()) return;
    // rosbag2 reads in timestamp order, insertion order among equal stamps.
    query("SELECT topic_id, timestamp, data, id FROM messages WHERE topic_id IN (" + in + ") ORDER BY timestamp, id",
          [&](sqlite3_stmt* s) {
            const auto* data = static_cast<const uint8_t*>(sqlite3_column_blob(s, 2));
            const size_t size = size_t(sqlite3_column_bytes(s, 2));
            const RawMessage m{ids_.at(sqlite3_column_int64(s, 0)), uint64_t(sqlite3_column_int64(s, 1)), data, size,
                               strf("messages row id %lld", (long long)sqlite3_column_int64(s, 3))};
            return fn(m);
          });
  }

 private:
  static std::string text(sqlite3_stmt* s, int col) {
    const auto* t = sqlite3_column_text(s, col);
    return t ? reinterpret_cast<const char*>(t) : "";
  }
  // Runs `sql`, calling `row` for each row until it returns false.
  template <class Row>
  void query(const std::string& sql, Row row) {
    sqlite3_stmt* raw = nullptr;
    if (sqlite3_prepare_v2(db_, sql.c_str(), -1, &raw, nullptr) != SQLITE_OK) {
      sqlite3_finalize(raw);
      throw InputError(file_, std::string("not a rosbag2 sqlite3 file (or damaged): ") + sqlite3_errmsg(db_));
    }
    // Finalized also when `row` throws (a bad message): an unfinalized
    // statement keeps sqlite3_close from freeing the connection.
    const std::unique_ptr<sqlite3_stmt, int (*)(sqlite3_stmt*)> s(raw, sqlite3_finalize);
    int rc;
    while ((rc = sqlite3_step(s.get())) == SQLITE_ROW) {
      bool go = true;
      if constexpr (std::is_same_v<decltype(row(s.get())), bool>) go = row(s.get());
      else row(s.get());
      if (!go) break;
    }
    const std::string error = sqlite3_errmsg(db_);
    if (rc != SQLITE_ROW && rc != SQLITE_DONE) throw InputError(file_, "damaged sqlite3 file (truncated?): " + error);
  }
  fs::path file_;
  sqlite3* db_ = nullptr;
  std::map<int64_t, std::string> ids_;
};

class Ros2Message : public BagMessage {
 public:
  Ros2Message(const RawMessage& raw, const std::string& type, std::string where)
      : raw_(raw), type_(canonical_type(type)), where_(std::move(where)) {}
  const std::string& topic() const override { return raw_.topic; }
  double record_s() const override { return double(raw_.time_ns / 1000000000ULL) + double(raw_.time_ns % 1000000000ULL) * 1e-9; }
  std::string where() const override { return where_; }
  CloudMsg cloud() const override { return decode_cloud(raw_.data, raw_.size, where_); }
  ImuMsg imu() const override { return decode_imu(raw_.data, raw_.size, where_); }
  WheelMsg wheel() const override {
    return type_ == "nav_msgs/Odometry" ? decode_odometry(raw_.data, raw_.size, where_)
                                        : decode_twist_stamped(raw_.data, raw_.size, where_);
  }
  std::vector<TransformMsg> transforms() const override { return decode_tf(raw_.data, raw_.size, where_); }

 private:
  const RawMessage& raw_;
  std::string type_, where_;
};

struct StoragePath {
  fs::path file;
  std::string storage;  // "sqlite3" | "mcap"
};

std::string storage_of(const fs::path& file) {
  const std::string head = head_of(file, 16);
  if (starts_with(head, kMcapMagic, 8)) return "mcap";
  if (starts_with(head, kSqliteMagic, 16)) return "sqlite3";
  return file.extension() == ".mcap" ? "mcap" : "sqlite3";
}

class Ros2Bag : public BagSource {
 public:
  Ros2Bag(const fs::path& path, uint64_t max_decompressed_bytes)
      : path_(path), max_decompressed_bytes_(max_decompressed_bytes) {
    const fs::path folder = fs::is_directory(path) ? path : path.filename() == "metadata.yaml" ? path.parent_path() : "";
    if (folder.empty()) {
      files_.push_back({path, storage_of(path)});
      format_ = files_[0].storage == "mcap" ? "MCAP file" : "rosbag2 sqlite3 file";
      return;
    }
    read_metadata(folder);
  }
  ~Ros2Bag() override {
    std::error_code ec;
    for (const auto& f : temporaries_) fs::remove(f, ec);
  }

  std::vector<TopicInfo> topics() override {
    if (summarized_) return topics_;
    std::map<std::string, TopicInfo> by_topic;
    for (size_t k = 0; k < files_.size(); ++k) {
      for (const auto& [name, type_format] : storage(k).topics()) {
        TopicInfo& t = by_topic[name];
        t.topic = name;
        if (t.type.empty()) t.type = type_format.first;
        else if (t.type != type_format.first) t.type += "|" + type_format.first;
        formats_[name] = type_format.second;
      }
    }
    // Counts and spans from the messages themselves: metadata.yaml's counts
    // are not in every version, and an MCAP without summary has none.
    const auto seconds = [](uint64_t ns) { return double(ns / 1000000000ULL) + double(ns % 1000000000ULL) * 1e-9; };
    for (size_t k = 0; k < files_.size(); ++k) {
      for (const auto& [name, c] : storage(k).counts()) {
        TopicInfo& t = by_topic[name];
        t.first_s = t.messages ? std::min(t.first_s, seconds(c.first_ns)) : seconds(c.first_ns);
        t.last_s = t.messages ? std::max(t.last_s, seconds(c.last_ns)) : seconds(c.last_ns);
        t.messages += c.messages;
      }
    }
    for (auto& [name, t] : by_topic) {
      topics_.push_back(t);
      types_[name] = t.type;
    }
    summarized_ = true;
    return topics_;
  }

  json facts() override {
    topics();
    uintmax_t size = 0;
    json files = json::array();
    for (const auto& f : files_) {
      size += fs::file_size(f.file);
      files.push_back(f.file.string());
    }
    std::string compression = storage(0).compression();
    if (!compression_mode_.empty()) compression = compression_format_ + " (rosbag2 " + compression_mode_ + " mode)";
    return {{"format", format_}, {"bag_version", version_}, {"size_bytes", size}, {"compression", compression},
            {"storage_files", files}};
  }

  void read(const std::vector<std::string>& topics, const std::function<bool(const BagMessage&)>& fn) override {
    this->topics();
    const std::set<std::string> wanted(topics.begin(), topics.end());
    std::map<std::string, size_t> index;
    bool go = true;
    for (size_t k = 0; k < files_.size() && go; ++k) {
      storage(k).read(wanted, [&](const RawMessage& m) {
        const std::string where = files_[k].file.string() + ": " + m.topic + " message " +
                                  std::to_string(index[m.topic]++) + " (" + m.where + ")";
        if (formats_[m.topic] != "cdr")
          throw InputError(where, "serialization format '" + formats_[m.topic] + "' is not CDR");
        if (compression_mode_ == "message") {
          const auto bytes = zstd_decompress(m.data, m.size, where);
          const RawMessage plain{m.topic, m.time_ns, bytes.data(), bytes.size(), m.where};
          go = fn(Ros2Message(plain, types_[m.topic], where));
        } else {
          go = fn(Ros2Message(m, types_[m.topic], where));
        }
        return go;
      });
    }
  }

 private:
  // rosbag2's metadata.yaml: the storage, the files in order, the compression.
  void read_metadata(const fs::path& folder) {
    const fs::path yaml = folder / "metadata.yaml";
    if (!fs::is_regular_file(yaml))
      throw InputError(folder, "no metadata.yaml: not a rosbag2 folder (pass a single .mcap or .db3 file, or "
                               "recreate metadata.yaml with `ros2 bag reindex`)");
    YAML::Node info;
    try {
      info = YAML::LoadFile(yaml.string())["rosbag2_bagfile_information"];
    } catch (const YAML::Exception& e) {
      throw InputError(yaml, std::string("not valid YAML: ") + e.what());
    }
    if (!info || !info.IsMap()) throw InputError(yaml, "has no rosbag2_bagfile_information map");
    try {
      version_ = "rosbag2 metadata " + (info["version"] ? info["version"].as<std::string>() : std::string("?"));
      const std::string storage = info["storage_identifier"] ? info["storage_identifier"].as<std::string>() : "";
      if (storage != "sqlite3" && storage != "mcap")
        throw InputError(yaml, "storage_identifier '" + storage + "' is neither sqlite3 nor mcap");
      format_ = "rosbag2 (" + storage + ")";
      const std::string format = info["compression_format"] ? info["compression_format"].as<std::string>() : "";
      std::string mode = info["compression_mode"] ? info["compression_mode"].as<std::string>() : "";
      std::transform(mode.begin(), mode.end(), mode.begin(), ::tolower);
      if (!format.empty() && mode != "none" && !mode.empty()) {
        if (format != "zstd") throw InputError(yaml, "compression_format '" + format + "': only zstd is read");
        if (mode != "file" && mode != "message") throw InputError(yaml, "compression_mode '" + mode + "' is neither FILE nor MESSAGE");
        compression_format_ = format;
        compression_mode_ = mode;
      }
      const YAML::Node paths = info["relative_file_paths"];
      if (!paths || !paths.IsSequence() || paths.size() == 0) throw InputError(yaml, "lists no relative_file_paths");
      // A name the system refuses (too long, a loop) is a missing file, not an internal error.
      const auto is_file = [](const fs::path& f) {
        std::error_code ec;
        return fs::is_regular_file(f, ec);
      };
      for (const auto& p : paths) {
        // Relative to the folder; bags of metadata version 3 and older
        // (Dashing, Eloquent) wrote them with the folder's name in front.
        fs::path file = folder / p.as<std::string>();
        if (!is_file(file) && is_file(folder / fs::path(p.as<std::string>()).filename()))
          file = folder / fs::path(p.as<std::string>()).filename();
        if (!is_file(file))
          throw InputError(yaml, "names the storage file " + p.as<std::string>() + " (relative_file_paths), which is missing: " + file.string());
        files_.push_back({file, storage});
      }
    } catch (const YAML::Exception& e) {
      throw InputError(yaml, std::string("unexpected metadata: ") + e.what());
    }
  }

  StorageFile& storage(size_t k) {
    if (open_.size() <= k) open_.resize(files_.size());
    if (!open_[k]) {
      fs::path file = files_[k].file;
      if (compression_mode_ == "file") file = decompress_file(file);
      if (files_[k].storage == "mcap") open_[k] = std::make_unique<McapFile>(file);
      else open_[k] = std::make_unique<SqliteFile>(file);
    }
    return *open_[k];
  }

  // A whole storage file compressed by rosbag2 (FILE mode), decompressed as
  // a stream into the temporary folder for the lifetime of the source,
  // bounded by max_decompressed_bytes_ and the free space there.
  fs::path decompress_file(const fs::path& file) {
    const fs::path out = fs::temp_directory_path() /
                         ("groundslam-" + std::to_string(::getpid()) + "-" + std::to_string(temporaries_.size()) + "-" +
                          file.stem().string());
    temporaries_.push_back(out);
    decompress_zstd_file(file, out, max_decompressed_bytes_);
    return out;
  }

  fs::path path_;
  uint64_t max_decompressed_bytes_;  // decompress_zstd_file's bound
  std::vector<StoragePath> files_;
  std::vector<std::unique_ptr<StorageFile>> open_;
  std::vector<fs::path> temporaries_;
  std::string format_, version_ = "-", compression_format_, compression_mode_;
  bool summarized_ = false;
  std::vector<TopicInfo> topics_;
  std::map<std::string, std::string> types_, formats_;
};

}  // namespace

bool is_ros2_bag(const fs::path& bag) {
  if (fs::is_directory(bag) || bag.filename() == "metadata.yaml") return true;
  const std::string head = head_of(bag, 16);
  return starts_with(head, kMcapMagic, 8) || starts_with(head, kSqliteMagic, 16) || bag.extension() == ".mcap" ||
         bag.extension() == ".db3";
}

std::unique_ptr<BagSource> open_ros2_bag(const fs::path& bag, uint64_t max_decompressed_file_bytes) {
  return std::make_unique<Ros2Bag>(bag, max_decompressed_file_bytes);
}

std::unique_ptr<BagSource> open_ros2_bag(const fs::path& bag) { return open_ros2_bag(bag, kMaxDecompressedFileBytes); }

}  // namespace gs::import::detail
