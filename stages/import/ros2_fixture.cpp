// ROS 2 bags written for the tests (see ros2_fixture.hpp): CDR by hand,
// MCAP records as the specification lays them out, rosbag2's sqlite3 schema.
#include "stages/import/ros2_fixture.hpp"

#include <lz4frame.h>
#include <sqlite3.h>
#include <zstd.h>

#include <cmath>
#include <cstring>
#include <fstream>
#include <map>
#include <stdexcept>

#include "stages/import/mcap.hpp"

namespace gs::import::testing {
namespace fs = std::filesystem;

const double kTfLidarXyz[3] = {0.5, 0.0, 1.8};
const double kTfImuXyz[3] = {0.1, 0.2, 0.3};

namespace {

// XCDR1 with its encapsulation header; alignment counted from byte 4.
class CdrWriter {
 public:
  explicit CdrWriter(bool big_endian) : be_(big_endian) { b_ = {0, uint8_t(big_endian ? 0 : 1), 0, 0}; }
  template <class T>
  void put(T v) {
    while ((b_.size() - 4) % sizeof(T)) b_.push_back(0);
    uint8_t raw[sizeof(T)];
    std::memcpy(raw, &v, sizeof(T));
    for (size_t k = 0; k < sizeof(T); ++k) b_.push_back(raw[be_ ? sizeof(T) - 1 - k : k]);
  }
  void str(const std::string& s) {
    put(uint32_t(s.size() + 1));
    b_.insert(b_.end(), s.begin(), s.end());
    b_.push_back(0);
  }
  void bytes(const std::vector<uint8_t>& d) {
    put(uint32_t(d.size()));
    b_.insert(b_.end(), d.begin(), d.end());
  }
  void header(double t, const std::string& frame) {
    const double sec = std::floor(t);
    put(int32_t(sec));
    put(uint32_t(std::llround((t - sec) * 1e9)));
    str(frame);
  }
  void f64s(std::initializer_list<double> v) {
    for (double x : v) put(x);
  }
  void zeros(size_t n) {
    for (size_t k = 0; k < n; ++k) put(0.0);
  }
  std::vector<uint8_t> take() { return std::move(b_); }

 private:
  bool be_;
  std::vector<uint8_t> b_;
};

template <class T>
void put_point(std::vector<uint8_t>& d, size_t at, T v, bool be) {
  uint8_t raw[sizeof(T)];
  std::memcpy(raw, &v, sizeof(T));
  for (size_t k = 0; k < sizeof(T); ++k) d[at + k] = raw[be ? sizeof(T) - 1 - k : k];
}

// x y z intensity ring time + 2 bytes padding: 24-byte points, as drivers lay them out.
std::vector<uint8_t> cloud_cdr(const PointCloud& cloud, double stamp_s, const Ros2WriteOptions& o) {
  const bool ouster = o.convention == "ouster", be = o.big_endian;
  CdrWriter w(be);
  w.header(stamp_s, "lidar");
  w.put(uint32_t(1));                   // height
  w.put(uint32_t(cloud.size()));        // width
  struct F { const char* name; uint32_t offset; uint8_t type; };
  const F fields[] = {{"x", 0, 7}, {"y", 4, 7}, {"z", 8, 7}, {"intensity", 12, 7}, {"ring", 16, 4},
                      {ouster ? "t" : "time", 18, uint8_t(ouster ? 6 : 7)}};
  w.put(uint32_t(6));
  for (const F& f : fields) {
    w.str(f.name);
    w.put(f.offset);
    w.put(f.type);
    w.put(uint32_t(1));
  }
  const uint32_t step = 24;
  w.put(uint8_t(be));  // is_bigendian
  w.put(step);
  w.put(uint32_t(step * cloud.size()));
  std::vector<uint8_t> d(step * cloud.size(), 0);
  for (size_t k = 0; k < cloud.size(); ++k) {
    const size_t p = k * step;
    put_point(d, p + 0, cloud.xyz[k].x(), be);
    put_point(d, p + 4, cloud.xyz[k].y(), be);
    put_point(d, p + 8, cloud.xyz[k].z(), be);
    put_point(d, p + 12, cloud.intensity[k], be);
    put_point(d, p + 16, cloud.ring[k], be);
    if (ouster) put_point(d, p + 18, uint32_t(std::llround(double(cloud.time_s[k]) * 1e9)), be);
    else put_point(d, p + 18, cloud.time_s[k], be);
  }
  w.bytes(d);
  w.put(uint8_t(1));  // is_dense
  return w.take();
}

std::vector<uint8_t> imu_cdr(const io::ImuSample& s, bool be) {
  CdrWriter w(be);
  w.header(s.t, "imu");
  w.f64s({0, 0, 0, 1});
  w.zeros(9);
  w.f64s({s.gyro.x(), s.gyro.y(), s.gyro.z()});
  w.zeros(9);
  w.f64s({s.accel.x(), s.accel.y(), s.accel.z()});
  w.zeros(9);
  return w.take();
}

std::vector<uint8_t> wheel_cdr(const io::WheelSample& s, bool twist, bool be) {
  CdrWriter w(be);
  w.header(s.t, "odom");
  if (!twist) {
    w.str("base_link");
    w.f64s({1, 2, 3, 0, 0, 0, 1});  // pose
    w.zeros(36);
  }
  w.f64s({s.v, 0.2, 0, 0, 0, 0.01});  // twist: linear, angular
  if (!twist) w.zeros(36);
  return w.take();
}

std::vector<uint8_t> tf_cdr(double t, bool be) {
  CdrWriter w(be);
  w.put(uint32_t(2));
  w.header(t, "base_link");
  w.str("lidar");
  w.f64s({kTfLidarXyz[0], kTfLidarXyz[1], kTfLidarXyz[2], 0, 0, 0, 1});
  w.header(t, "base_link");
  w.str("imu");
  w.f64s({kTfImuXyz[0], kTfImuXyz[1], kTfImuXyz[2], 0, 0, std::sqrt(0.5), std::sqrt(0.5)});
  return w.take();
}

struct Msg {
  std::string topic;
  uint64_t time_ns;
  std::vector<uint8_t> data;
};

struct Topic {
  std::string name, type;
};

uint64_t ns(double t) { return uint64_t(std::llround(t * 1e9)); }

// ----- MCAP ----------------------------------------------------------------

struct Bytes {
  std::vector<uint8_t> b;
  template <class T>
  void num(T v) {
    uint8_t raw[sizeof(T)];
    std::memcpy(raw, &v, sizeof(T));
    b.insert(b.end(), raw, raw + sizeof(T));
  }
  void str(const std::string& s) {
    num(uint32_t(s.size()));
    b.insert(b.end(), s.begin(), s.end());
  }
  void record(uint8_t op, const Bytes& content) {
    b.push_back(op);
    num(uint64_t(content.b.size()));
    b.insert(b.end(), content.b.begin(), content.b.end());
  }
};

Bytes schema_record(uint16_t id, const Topic& t) {
  Bytes r;
  r.num(id);
  r.str(t.type);
  r.str("ros2msg");
  r.str("# " + t.type + " (definition left out by the test fixture)");
  return r;
}

Bytes channel_record(uint16_t id, const Topic& t) {
  Bytes r;
  r.num(id);
  r.num(id);  // schema id = channel id
  r.str(t.name);
  r.str("cdr");
  Bytes meta;
  meta.str("offered_qos_profiles");
  meta.str("- history: 3\n  depth: 0\n  reliability: 1\n  durability: 2\n");
  r.num(uint32_t(meta.b.size()));
  r.b.insert(r.b.end(), meta.b.begin(), meta.b.end());
  return r;
}

Bytes message_record(uint16_t channel, uint32_t seq, const Msg& m) {
  Bytes r;
  r.num(channel);
  r.num(seq);
  r.num(m.time_ns);
  r.num(m.time_ns);
  r.b.insert(r.b.end(), m.data.begin(), m.data.end());
  return r;
}

std::vector<uint8_t> compress(const std::string& kind, const std::vector<uint8_t>& raw) {
  if (kind == "zstd") {
    std::vector<uint8_t> out(ZSTD_compressBound(raw.size()));
    const size_t n = ZSTD_compress(out.data(), out.size(), raw.data(), raw.size(), 3);
    if (ZSTD_isError(n)) throw std::runtime_error("zstd compression failed");
    out.resize(n);
    return out;
  }
  if (kind == "lz4") {
    std::vector<uint8_t> out(LZ4F_compressFrameBound(raw.size(), nullptr));
    const size_t n = LZ4F_compressFrame(out.data(), out.size(), raw.data(), raw.size(), nullptr);
    if (LZ4F_isError(n)) throw std::runtime_error("lz4 compression failed");
    out.resize(n);
    return out;
  }
  return raw;  // none, or a name the reader must refuse
}

void write_mcap(const fs::path& file, const std::vector<Topic>& topics, const std::vector<Msg>& msgs,
                const Ros2WriteOptions& o) {
  std::map<std::string, uint16_t> ids;
  for (size_t k = 0; k < topics.size(); ++k) ids[topics[k].name] = uint16_t(k + 1);
  Bytes f;
  f.b = {0x89, 'M', 'C', 'A', 'P', '0', '\r', '\n'};
  Bytes header;
  header.str("ros2");
  header.str("groundslam test fixture");
  f.record(0x01, header);
  std::map<uint16_t, uint32_t> seq;
  struct Index { uint64_t start, end, offset, length, compressed, uncompressed; };
  std::vector<Index> index;
  const std::string chunk_compression = o.compression == "none" ? "" : o.compression;
  std::vector<bool> announced(topics.size() + 1, false);
  for (size_t begin = 0; begin < msgs.size(); begin += o.chunked ? o.messages_per_chunk : msgs.size()) {
    const size_t end = o.chunked ? std::min(msgs.size(), begin + o.messages_per_chunk) : msgs.size();
    Bytes records;
    for (size_t k = begin; k < end; ++k) {
      const uint16_t id = ids.at(msgs[k].topic);
      if (!announced[id] || o.chunked) {  // each chunk announces its channels, as writers do
        bool in_chunk = false;
        for (size_t j = begin; j < k && !in_chunk; ++j) in_chunk = ids.at(msgs[j].topic) == id;
        if (!in_chunk) {
          records.record(0x03, schema_record(id, topics[id - 1]));
          records.record(0x04, channel_record(id, topics[id - 1]));
        }
        announced[id] = true;
      }
      records.record(0x05, message_record(id, seq[id]++, msgs[k]));
    }
    if (!o.chunked) {
      f.b.insert(f.b.end(), records.b.begin(), records.b.end());
      continue;
    }
    const auto packed = compress(o.compression, records.b);
    Bytes chunk;
    chunk.num(msgs[begin].time_ns);
    chunk.num(msgs[end - 1].time_ns);
    chunk.num(uint64_t(records.b.size()));
    chunk.num(gs::import::detail::crc32(records.b.data(), records.b.size()));
    chunk.str(chunk_compression);
    chunk.num(uint64_t(packed.size()));
    chunk.b.insert(chunk.b.end(), packed.begin(), packed.end());
    const uint64_t at = f.b.size();
    f.record(0x06, chunk);
    index.push_back({msgs[begin].time_ns, msgs[end - 1].time_ns, at, f.b.size() - at, packed.size(), records.b.size()});
  }
  Bytes data_end;
  data_end.num(gs::import::detail::crc32(f.b.data(), f.b.size()));
  f.record(0x0f, data_end);
  uint64_t summary_start = 0;
  if (o.summary) {
    summary_start = f.b.size();
    for (const auto& t : topics) {
      f.record(0x03, schema_record(ids[t.name], t));
      f.record(0x04, channel_record(ids[t.name], t));
    }
    for (const auto& c : index) {
      Bytes r;
      r.num(c.start);
      r.num(c.end);
      r.num(c.offset);
      r.num(c.length);
      r.num(uint32_t(0));  // message_index_offsets: none written
      r.num(uint64_t(0));  // message_index_length
      r.str(chunk_compression);
      r.num(c.compressed);
      r.num(c.uncompressed);
      f.record(0x08, r);
    }
  }
  const size_t footer_at = f.b.size();
  f.b.push_back(0x02);
  f.num(uint64_t(20));
  f.num(summary_start);
  f.num(uint64_t(0));  // summary_offset_start
  const uint32_t crc = o.summary ? gs::import::detail::crc32(f.b.data() + summary_start, f.b.size() - summary_start) : 0;
  f.num(crc);
  (void)footer_at;
  f.b.insert(f.b.end(), {0x89, 'M', 'C', 'A', 'P', '0', '\r', '\n'});
  std::ofstream(file, std::ios::binary).write(reinterpret_cast<const char*>(f.b.data()), std::streamsize(f.b.size()));
}

// ----- rosbag2 sqlite3 -------------------------------------------------------

void exec(sqlite3* db, const std::string& sql) {
  char* error = nullptr;
  if (sqlite3_exec(db, sql.c_str(), nullptr, nullptr, &error) != SQLITE_OK) {
    const std::string e = error ? error : "?";
    sqlite3_free(error);
    throw std::runtime_error("sqlite3: " + e + " in " + sql);
  }
}

void write_db3(const fs::path& file, const std::vector<Topic>& topics, const std::vector<Msg>& msgs) {
  fs::remove(file);
  sqlite3* db = nullptr;
  if (sqlite3_open(file.c_str(), &db) != SQLITE_OK) throw std::runtime_error("cannot create " + file.string());
  exec(db, "CREATE TABLE schema(schema_version INTEGER PRIMARY KEY, ros_distro TEXT NOT NULL);"
           "INSERT INTO schema VALUES (4, 'humble');"
           "CREATE TABLE metadata(id INTEGER PRIMARY KEY, metadata_version INTEGER NOT NULL, metadata TEXT NOT NULL);"
           "CREATE TABLE topics(id INTEGER PRIMARY KEY, name TEXT NOT NULL, type TEXT NOT NULL, "
           "serialization_format TEXT NOT NULL, offered_qos_profiles TEXT NOT NULL);"
           "CREATE TABLE messages(id INTEGER PRIMARY KEY, topic_id INTEGER NOT NULL, timestamp INTEGER NOT NULL, "
           "data BLOB NOT NULL);"
           "CREATE INDEX timestamp_idx ON messages (timestamp ASC);"
           "BEGIN;");
  std::map<std::string, int> ids;
  for (size_t k = 0; k < topics.size(); ++k) {
    ids[topics[k].name] = int(k + 1);
    exec(db, "INSERT INTO topics VALUES (" + std::to_string(k + 1) + ", '" + topics[k].name + "', '" + topics[k].type +
                 "', 'cdr', '- history: 3\n  depth: 0\n');");
  }
  sqlite3_stmt* s = nullptr;
  sqlite3_prepare_v2(db, "INSERT INTO messages (topic_id, timestamp, data) VALUES (?, ?, ?)", -1, &s, nullptr);
  for (const auto& m : msgs) {
    sqlite3_bind_int(s, 1, ids.at(m.topic));
    sqlite3_bind_int64(s, 2, int64_t(m.time_ns));
    sqlite3_bind_blob(s, 3, m.data.data(), int(m.data.size()), SQLITE_TRANSIENT);
    if (sqlite3_step(s) != SQLITE_DONE) throw std::runtime_error("sqlite3 insert failed");
    sqlite3_reset(s);
  }
  sqlite3_finalize(s);
  exec(db, "COMMIT;");
  sqlite3_close(db);
}

}  // namespace

std::vector<fs::path> write_ros2_bag(const io::Session& session, const std::vector<io::ImuSample>& imu,
                                     const std::vector<io::WheelSample>& wheel, const fs::path& dir,
                                     const Ros2WriteOptions& o) {
  std::vector<Topic> topics = {{"/velodyne_points", "sensor_msgs/msg/PointCloud2"}, {"/imu/data", "sensor_msgs/msg/Imu"}};
  topics.push_back(o.wheel_as_twist ? Topic{"/twist", "geometry_msgs/msg/TwistStamped"}
                                    : Topic{"/odom", "nav_msgs/msg/Odometry"});
  std::vector<Msg> msgs;
  if (o.tf_static || o.tf_at_run_time) {
    const std::string tf = o.tf_static ? "/tf_static" : "/tf";
    topics.push_back({tf, "tf2_msgs/msg/TFMessage"});
    msgs.push_back({tf, ns(session.stamps.front() - 0.5), tf_cdr(session.stamps.front() - 0.5, o.big_endian)});
  }
  for (size_t i = 0; i < session.size(); ++i) {
    auto data = cloud_cdr(io::read_scan(session, i), session.stamps[i], o);
    if (i == 0 && o.short_cloud_bytes) data.resize(data.size() - o.short_cloud_bytes);
    // Record time: a little after the sweep's end, as a driver publishes it.
    msgs.push_back({"/velodyne_points", ns(session.stamps[i] + 0.11), std::move(data)});
  }
  for (const auto& s : imu) msgs.push_back({"/imu/data", ns(s.t + 0.001), imu_cdr(s, o.big_endian)});
  for (const auto& s : wheel) msgs.push_back({topics[2].name, ns(s.t + 0.001), wheel_cdr(s, o.wheel_as_twist, o.big_endian)});
  std::stable_sort(msgs.begin(), msgs.end(), [](const Msg& a, const Msg& b) { return a.time_ns < b.time_ns; });
  if (o.message_compression)
    for (auto& m : msgs) m.data = compress("zstd", m.data);

  fs::create_directories(dir);
  const std::string name = dir.filename().string();
  const std::string ext = o.storage == "mcap" ? ".mcap" : ".db3";
  std::vector<fs::path> files;
  std::string yaml_files, yaml_topics;
  for (size_t k = 0; k < o.files; ++k) {
    const std::vector<Msg> part(msgs.begin() + long(k * msgs.size() / o.files),
                                msgs.begin() + long((k + 1) * msgs.size() / o.files));
    files.push_back(dir / (name + "_" + std::to_string(k) + ext));
    if (o.storage == "mcap") write_mcap(files.back(), topics, part, o);
    else write_db3(files.back(), topics, part);
    if (o.file_compression) {
      std::ifstream in(files.back(), std::ios::binary);
      const auto packed = compress("zstd", std::vector<uint8_t>((std::istreambuf_iterator<char>(in)), {}));
      in.close();
      fs::remove(files.back());
      files.back() += ".zstd";
      std::ofstream(files.back(), std::ios::binary)
          .write(reinterpret_cast<const char*>(packed.data()), std::streamsize(packed.size()));
    }
    yaml_files += "    - " + files.back().filename().string() + "\n";
  }
  for (const auto& t : topics) {
    size_t n = 0;
    for (const auto& m : msgs) n += m.topic == t.name;
    yaml_topics += "    - topic_metadata:\n        name: " + t.name + "\n        type: " + t.type +
                   "\n        serialization_format: cdr\n        offered_qos_profiles: \"- history: 3\\n  depth: 0\\n\"\n"
                   "      message_count: " + std::to_string(n) + "\n";
  }
  std::ofstream(dir / "metadata.yaml")
      << "rosbag2_bagfile_information:\n  version: 5\n  storage_identifier: " << o.storage
      << "\n  duration:\n    nanoseconds: " << (msgs.back().time_ns - msgs.front().time_ns)
      << "\n  starting_time:\n    nanoseconds_since_epoch: " << msgs.front().time_ns
      << "\n  message_count: " << msgs.size() << "\n  topics_with_message_count:\n" << yaml_topics
      << "  compression_format: \"" << (o.message_compression || o.file_compression ? "zstd" : "")
      << "\"\n  compression_mode: \"" << (o.message_compression ? "MESSAGE" : o.file_compression ? "FILE" : "")
      << "\"\n  relative_file_paths:\n" << yaml_files;
  return files;
}

}  // namespace gs::import::testing
