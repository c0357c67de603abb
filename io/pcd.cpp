#include "io/pcd.hpp"

#include <algorithm>
#include <atomic>
#include <charconv>
#include <cstdint>
#include <cmath>
#include <cstring>
#include <fstream>
#include <stdexcept>
#include <string_view>

#include "io/lzf.hpp"
#include "io/text.hpp"
#include "pipeline/errors.hpp"
#include "pipeline/files.hpp"
#include "pipeline/log.hpp"

// Binary PCD, PLY and KITTI .bin are read in the host's byte order, which is
// little-endian on every machine this project targets (x86-64, aarch64).

namespace gs::io {
namespace fs = std::filesystem;
using detail::at_line;
using detail::format;

namespace {

// The header line starting at pos (without its '\n'); pos moves past it.
std::string_view take_line(const std::string& bytes, size_t& pos) {
  size_t end = bytes.find('\n', pos);
  if (end == std::string::npos) end = bytes.size();
  const std::string_view line(bytes.data() + pos, end - pos);
  pos = end + 1;
  return line;
}

// ---------------------------------------------------------------------------
// Field layout shared by PCD and PLY.

enum class Kind { float_, signed_, unsigned_ };

struct Field {
  std::string name;
  Kind kind = Kind::float_;
  int size = 4;       // bytes per value
  int count = 1;      // values per point
  size_t offset = 0;  // binary: byte offset in the point record; ascii: token index
};

// PCL's packed colours: `rgb` (TYPE F) and `rgba` (TYPE U) hold the bytes
// 0xAARRGGBB, not a number; kept bit for bit in a float column. PCL's ascii
// writer prints them as the uint32.
bool packed_colour(const Field& f) { return f.size == 4 && (f.name == "rgb" || f.name == "rgba"); }

// Where each column of the cloud comes from (-1: absent).
struct ColumnPlan {
  int x = -1, y = -1, z = -1;
  int time = -1;
  int intensity = -1;
  int ring = -1;
  std::vector<int> extra;
};

bool valid_type(Kind kind, int size) {
  if (kind == Kind::float_) return size == 4 || size == 8;
  return size == 1 || size == 2 || size == 4 || size == 8;
}

// Maps field names to columns (io/pcd.hpp): x y z, t/time, intensity or
// reflectance, ring; other scalar fields to extra. Fields with COUNT > 1 and
// "_" padding are skipped.
ColumnPlan plan_columns(const std::vector<Field>& fields, const fs::path& path) {
  ColumnPlan plan;
  for (size_t i = 0; i < fields.size(); ++i) {
    const Field& f = fields[i];
    for (size_t j = 0; j < i; ++j)
      if (fields[j].name == f.name && f.name != "_")
        throw InputError(path, "field '" + f.name + "' appears twice in the header");
    const bool xyz = f.name == "x" || f.name == "y" || f.name == "z";
    if (f.count != 1) {
      if (xyz)
        throw InputError(path, "field '" + f.name + "' has COUNT " + std::to_string(f.count) +
                                   ", expected 1");
      continue;
    }
    if (f.name == "_" || f.name.empty()) continue;
    const int k = int(i);
    if (f.name == "x") plan.x = k;
    else if (f.name == "y") plan.y = k;
    else if (f.name == "z") plan.z = k;
    else if ((f.name == "t" || f.name == "time") && plan.time < 0) plan.time = k;
    else if ((f.name == "intensity" || f.name == "reflectance" || f.name == "scalar_intensity") &&
             plan.intensity < 0)
      plan.intensity = k;
    else if (f.name == "ring" && plan.ring < 0) plan.ring = k;
    else plan.extra.push_back(k);
  }
  std::string missing;
  if (plan.x < 0) missing += " x";
  if (plan.y < 0) missing += " y";
  if (plan.z < 0) missing += " z";
  if (!missing.empty()) throw InputError(path, "missing field(s)" + missing + " (needs x y z)");
  return plan;
}

// Copies n scalars of type T, found every `in_stride` bytes from `base`, to
// out[k * out_stride] converted to Out.
template <class T, class Out>
void gather_typed(const char* base, size_t in_stride, size_t n, Out* out, size_t out_stride) {
  for (size_t k = 0; k < n; ++k) {
    T v;
    std::memcpy(&v, base + k * in_stride, sizeof(T));
    out[k * out_stride] = Out(v);
  }
}

template <class Out>
void gather(const Field& f, const char* base, size_t in_stride, size_t n, Out* out,
            size_t out_stride = 1) {
  if (packed_colour(f)) return gather_typed<float>(base, in_stride, n, out, out_stride);
  switch (f.kind) {
    case Kind::float_:
      if (f.size == 4) return gather_typed<float>(base, in_stride, n, out, out_stride);
      return gather_typed<double>(base, in_stride, n, out, out_stride);
    case Kind::signed_:
      if (f.size == 1) return gather_typed<int8_t>(base, in_stride, n, out, out_stride);
      if (f.size == 2) return gather_typed<int16_t>(base, in_stride, n, out, out_stride);
      if (f.size == 4) return gather_typed<int32_t>(base, in_stride, n, out, out_stride);
      return gather_typed<int64_t>(base, in_stride, n, out, out_stride);
    case Kind::unsigned_:
      if (f.size == 1) return gather_typed<uint8_t>(base, in_stride, n, out, out_stride);
      if (f.size == 2) return gather_typed<uint16_t>(base, in_stride, n, out, out_stride);
      if (f.size == 4) return gather_typed<uint32_t>(base, in_stride, n, out, out_stride);
      return gather_typed<uint64_t>(base, in_stride, n, out, out_stride);
  }
}

// Where field i's values lie: `base(f)` and the stride between points.
// Binary PCD and PLY interleave points (stride = record size); compressed PCD
// stores each field as one block (stride = value size).
struct Layout {
  std::vector<const char*> base;  // per field
  std::vector<size_t> stride;     // per field
};

// Ring values must be beam indices: integral, 0..65535.
std::vector<uint16_t> to_ring(const std::vector<double>& v, const fs::path& path) {
  std::vector<uint16_t> ring(v.size());
  for (size_t k = 0; k < v.size(); ++k) {
    if (!(v[k] >= 0.0 && v[k] <= 65535.0 && v[k] == std::floor(v[k])))
      throw InputError(path, format("point %zu: ring %g is not a beam index (0..65535)", k, v[k]));
    ring[k] = uint16_t(v[k]);
  }
  return ring;
}

// Fills the cloud's columns from binary data laid out per `layout`.
PointCloud columns_from_binary(const std::vector<Field>& fields, const ColumnPlan& plan,
                               const Layout& layout, size_t n, const fs::path& path) {
  PointCloud cloud;
  if (n == 0) return cloud;  // no values to gather (and no pointer arithmetic on empty buffers)
  cloud.xyz.resize(n);
  float* xyz = cloud.xyz[0].data();
  const int axes[3] = {plan.x, plan.y, plan.z};
  for (int a = 0; a < 3; ++a) {
    const int i = axes[a];
    gather(fields[i], layout.base[i], layout.stride[i], n, xyz + a, 3);
  }
  if (plan.time >= 0) {
    const Field& f = fields[plan.time];
    cloud.time_s.resize(n);
    if (f.kind == Kind::float_) {
      gather(f, layout.base[plan.time], layout.stride[plan.time], n, cloud.time_s.data());
    } else {
      // Integer time is nanoseconds (Ouster's uint32 `t`).
      std::vector<double> ns(n);
      gather(f, layout.base[plan.time], layout.stride[plan.time], n, ns.data());
      for (size_t k = 0; k < n; ++k) cloud.time_s[k] = float(ns[k] * 1e-9);
    }
  }
  if (plan.intensity >= 0) {
    cloud.intensity.resize(n);
    gather(fields[plan.intensity], layout.base[plan.intensity], layout.stride[plan.intensity], n,
           cloud.intensity.data());
  }
  if (plan.ring >= 0) {
    const Field& f = fields[plan.ring];
    if (f.kind == Kind::unsigned_ && f.size == 2) {
      cloud.ring.resize(n);
      gather(f, layout.base[plan.ring], layout.stride[plan.ring], n, cloud.ring.data());
    } else {
      std::vector<double> v(n);
      gather(f, layout.base[plan.ring], layout.stride[plan.ring], n, v.data());
      cloud.ring = to_ring(v, path);
    }
  }
  for (int i : plan.extra) {
    std::vector<float> column(n);
    gather(fields[i], layout.base[i], layout.stride[i], n, column.data());
    cloud.extra.emplace_back(fields[i].name, std::move(column));
  }
  return cloud;
}

// Drops points with a NaN or Inf coordinate from every column alike.
size_t drop_nonfinite(PointCloud& cloud) {
  const size_t n = cloud.xyz.size();
  size_t kept = 0;
  for (size_t k = 0; k < n; ++k) {
    if (!cloud.xyz[k].allFinite()) continue;
    if (kept != k) {
      cloud.xyz[kept] = cloud.xyz[k];
      if (!cloud.time_s.empty()) cloud.time_s[kept] = cloud.time_s[k];
      if (!cloud.intensity.empty()) cloud.intensity[kept] = cloud.intensity[k];
      if (!cloud.ring.empty()) cloud.ring[kept] = cloud.ring[k];
      for (auto& e : cloud.extra) e.second[kept] = e.second[k];
    }
    ++kept;
  }
  if (kept == n) return 0;
  cloud.xyz.resize(kept);
  if (!cloud.time_s.empty()) cloud.time_s.resize(kept);
  if (!cloud.intensity.empty()) cloud.intensity.resize(kept);
  if (!cloud.ring.empty()) cloud.ring.resize(kept);
  for (auto& e : cloud.extra) e.second.resize(kept);
  return n - kept;
}

void finish(PointCloud& cloud, size_t declared, CloudReadStats* stats) {
  const size_t dropped = drop_nonfinite(cloud);
  if (stats) {
    stats->points_in_file = declared;
    stats->nonfinite_dropped = dropped;
  }
}

// ---------------------------------------------------------------------------
// PCD header.

struct PcdHeader {
  std::vector<Field> fields;
  size_t width = 0, height = 1, points = 0;
  PcdEncoding encoding = PcdEncoding::ascii;
  size_t data_offset = 0;  // first byte after the DATA line
  size_t record_size = 0;  // bytes per point (binary)
  size_t values_per_point = 0;
};

bool parse_size(std::string_view token, size_t& value) {
  long long v;
  if (!detail::parse_int(token, v) || v < 0) return false;
  value = size_t(v);
  return true;
}

PcdHeader parse_pcd_header(const std::string& bytes, const fs::path& path) {
  PcdHeader h;
  std::vector<std::string> names;
  std::vector<int> sizes, counts;
  std::vector<char> types;
  bool have_width = false, have_points = false, have_data = false;
  size_t pos = 0, line_no = 0;
  while (pos < bytes.size() && !have_data) {
    const std::string_view line = take_line(bytes, pos);
    ++line_no;
    const std::string where = "header " + at_line(line_no);
    if (line.size() > 4096 || line.find('\0') != std::string_view::npos)
      throw InputError(path, where + "not a PCD header (binary data before DATA)");
    const auto tokens = detail::split_ws(line);
    if (tokens.empty() || tokens[0].front() == '#') continue;
    const std::string key(tokens[0]);
    const std::vector<std::string_view> args(tokens.begin() + 1, tokens.end());
    auto need_args = [&](size_t k) {
      if (args.size() != k)
        throw InputError(path, where + key + " takes " + std::to_string(k) + " value(s), got " +
                                   std::to_string(args.size()));
    };
    if (key == "VERSION") {
      need_args(1);
    } else if (key == "FIELDS") {
      for (auto a : args) names.emplace_back(a);
    } else if (key == "SIZE") {
      for (auto a : args) {
        long long v;
        if (!detail::parse_int(a, v) || v <= 0 || v > 8)
          throw InputError(path, where + "SIZE '" + std::string(a) + "' is not 1, 2, 4 or 8");
        sizes.push_back(int(v));
      }
    } else if (key == "TYPE") {
      for (auto a : args) {
        if (a.size() != 1 || (a[0] != 'F' && a[0] != 'I' && a[0] != 'U'))
          throw InputError(path, where + "TYPE '" + std::string(a) + "' is not F, I or U");
        types.push_back(a[0]);
      }
    } else if (key == "COUNT") {
      for (auto a : args) {
        long long v;
        if (!detail::parse_int(a, v) || v <= 0 || v > 1 << 20)
          throw InputError(path, where + "COUNT '" + std::string(a) + "' is not a positive integer");
        counts.push_back(int(v));
      }
    } else if (key == "WIDTH") {
      need_args(1);
      if (!parse_size(args[0], h.width))
        throw InputError(path, where + "WIDTH '" + std::string(args[0]) + "' is not a count");
      have_width = true;
    } else if (key == "HEIGHT") {
      need_args(1);
      if (!parse_size(args[0], h.height))
        throw InputError(path, where + "HEIGHT '" + std::string(args[0]) + "' is not a count");
    } else if (key == "VIEWPOINT") {
      need_args(7);
    } else if (key == "POINTS") {
      need_args(1);
      if (!parse_size(args[0], h.points))
        throw InputError(path, where + "POINTS '" + std::string(args[0]) + "' is not a count");
      have_points = true;
    } else if (key == "DATA") {
      need_args(1);
      if (args[0] == "ascii") h.encoding = PcdEncoding::ascii;
      else if (args[0] == "binary") h.encoding = PcdEncoding::binary;
      else if (args[0] == "binary_compressed") h.encoding = PcdEncoding::binary_compressed;
      else
        throw InputError(path, where + "unknown DATA encoding '" + std::string(args[0]) +
                                   "' (ascii, binary or binary_compressed)");
      have_data = true;
      h.data_offset = std::min(pos, bytes.size());
    } else {
      throw InputError(path, where + "not a PCD header line: '" +
                                 std::string(line.substr(0, 60)) + "'");
    }
  }
  if (!have_data) throw InputError(path, "not a PCD file: no DATA line in the header");
  if (names.empty()) throw InputError(path, "PCD header has no FIELDS");
  if (sizes.size() != names.size() || types.size() != names.size())
    throw InputError(path, format("PCD header has %zu FIELDS but %zu SIZE and %zu TYPE entries",
                                  names.size(), sizes.size(), types.size()));
  if (counts.empty()) counts.assign(names.size(), 1);
  if (counts.size() != names.size())
    throw InputError(path, format("PCD header has %zu FIELDS but %zu COUNT entries", names.size(),
                                  counts.size()));
  if (!have_width) throw InputError(path, "PCD header has no WIDTH");
  if (h.height != 0 && h.width > SIZE_MAX / h.height)
    throw InputError(path, format("PCD header: WIDTH %zu x HEIGHT %zu is not a point count",
                                  h.width, h.height));
  const size_t wh = h.width * h.height;
  if (!have_points) h.points = wh;
  if (h.points != wh)
    throw InputError(path, format("header lies about its point count: POINTS %zu but WIDTH %zu x "
                                  "HEIGHT %zu = %zu",
                                  h.points, h.width, h.height, wh));
  for (size_t i = 0; i < names.size(); ++i) {
    Field f;
    f.name = names[i];
    f.kind = types[i] == 'F' ? Kind::float_ : types[i] == 'I' ? Kind::signed_ : Kind::unsigned_;
    f.size = sizes[i];
    f.count = counts[i];
    if (!valid_type(f.kind, f.size))
      throw InputError(path, "field '" + f.name + "' has TYPE " + types[i] + " with SIZE " +
                                 std::to_string(f.size) + " (F takes 4 or 8)");
    f.offset = h.encoding == PcdEncoding::ascii ? h.values_per_point : h.record_size;
    h.record_size += size_t(f.size) * size_t(f.count);
    h.values_per_point += size_t(f.count);
    h.fields.push_back(f);
  }
  return h;
}

// ---------------------------------------------------------------------------
// PCD data.

PointCloud read_pcd_ascii(const PcdHeader& h, const ColumnPlan& plan, const std::string& bytes,
                          const fs::path& path, size_t header_lines) {
  const auto lines =
      detail::split_lines(std::string_view(bytes).substr(h.data_offset));
  // Needed fields, by token index, and where each goes.
  std::vector<int> wanted;
  for (int i : {plan.x, plan.y, plan.z, plan.time, plan.intensity, plan.ring}) wanted.push_back(i);
  for (int i : plan.extra) wanted.push_back(i);
  std::vector<std::vector<double>> values(wanted.size());
  std::vector<std::vector<float>> packed(wanted.size());  // packed colours, bit for bit
  for (size_t w = 0; w < wanted.size(); ++w)
    if (wanted[w] >= 0) values[w].reserve(std::min(h.points, bytes.size() / 2));

  size_t n = 0;
  for (size_t l = 0; l < lines.size(); ++l) {
    if (detail::is_blank(lines[l])) continue;
    const size_t line_no = header_lines + l + 1;
    if (n == h.points)
      throw InputError(path, format("header lies about its point count: POINTS %zu but the data "
                                    "has more lines (line %zu)",
                                    h.points, line_no));
    const auto tokens = detail::split_ws(lines[l]);
    if (tokens.size() != h.values_per_point)
      throw InputError(path, at_line(line_no) + format("%zu values, the header declares %zu a point",
                                                       tokens.size(), h.values_per_point));
    for (size_t w = 0; w < wanted.size(); ++w) {
      if (wanted[w] < 0) continue;
      const Field& f = h.fields[wanted[w]];
      double v;
      long long bits;
      if (packed_colour(f) && detail::parse_int(tokens[f.offset], bits) && bits >= 0 && bits <= 0xffffffffll) {
        const uint32_t u = uint32_t(bits);
        float c;
        std::memcpy(&c, &u, 4);
        packed[w].push_back(c);
        continue;
      }
      if (!detail::parse_double(tokens[f.offset], v))
        throw InputError(path, at_line(line_no) + "field '" + f.name + "': '" +
                                   std::string(tokens[f.offset]) + "' is not a number");
      if (packed_colour(f)) packed[w].push_back(float(v));
      else values[w].push_back(v);
    }
    ++n;
  }
  if (n != h.points)
    throw InputError(path, format("truncated or header lies about its point count: POINTS %zu but "
                                  "the data has %zu lines",
                                  h.points, n));

  PointCloud cloud;
  cloud.xyz.resize(n);
  for (size_t k = 0; k < n; ++k)
    cloud.xyz[k] = Eigen::Vector3f(float(values[0][k]), float(values[1][k]), float(values[2][k]));
  if (plan.time >= 0) {
    const double scale = h.fields[plan.time].kind == Kind::float_ ? 1.0 : 1e-9;
    cloud.time_s.resize(n);
    for (size_t k = 0; k < n; ++k) cloud.time_s[k] = float(values[3][k] * scale);
  }
  if (plan.intensity >= 0) cloud.intensity.assign(values[4].begin(), values[4].end());
  if (plan.ring >= 0) cloud.ring = to_ring(values[5], path);
  for (size_t e = 0; e < plan.extra.size(); ++e) {
    const auto& v = values[6 + e];
    if (packed_colour(h.fields[plan.extra[e]]))
      cloud.extra.emplace_back(h.fields[plan.extra[e]].name, std::move(packed[6 + e]));
    else
      cloud.extra.emplace_back(h.fields[plan.extra[e]].name, std::vector<float>(v.begin(), v.end()));
  }
  return cloud;
}

// One warning per process (a stage run), naming the first such file; later
// files are ignored silently. A line break after the data is not reported.
void note_trailing_bytes(const fs::path& path, std::string_view tail, size_t points,
                         size_t record_size) {
  static std::atomic<bool> reported{false};
  if (tail.find_first_not_of("\r\n") == std::string_view::npos || reported.exchange(true)) return;
  log::warn(format("%s: %zu bytes after the declared data (POINTS %zu of %zu bytes), ignored as "
                   "PCL's writer pads its files; further files like it are not reported",
                   path.c_str(), tail.size(), points, record_size));
}

PointCloud read_pcd_binary(const PcdHeader& h, const ColumnPlan& plan, const std::string& bytes,
                           const fs::path& path) {
  const size_t have = bytes.size() - h.data_offset;
  if (h.points > have / h.record_size)
    throw InputError(path, format("truncated: POINTS %zu of %zu bytes need more data than the "
                                  "%zu bytes the file holds",
                                  h.points, h.record_size, have));
  const size_t need = h.points * h.record_size;
  if (have < need)
    throw InputError(path, format("truncated: POINTS %zu of %zu bytes need %zu bytes of data, the "
                                  "file holds %zu",
                                  h.points, h.record_size, need, have));
  // PCL's writer pads the data after the last point (its mmap'd file is
  // rounded up); the declared points are read and the rest ignored, with one
  // warning per run. Fewer bytes than declared stay an error (above).
  if (have > need)
    note_trailing_bytes(path, std::string_view(bytes).substr(h.data_offset + need), h.points,
                        h.record_size);
  Layout layout;
  const char* data = bytes.data() + h.data_offset;
  for (const Field& f : h.fields) {
    layout.base.push_back(data + f.offset);
    layout.stride.push_back(h.record_size);
  }
  return columns_from_binary(h.fields, plan, layout, h.points, path);
}

constexpr size_t kLzfMaxExpansion = 88;

PointCloud read_pcd_compressed(const PcdHeader& h, const ColumnPlan& plan,
                               const std::string& bytes, const fs::path& path,
                               std::vector<uint8_t>& buffer) {
  const size_t have = bytes.size() - h.data_offset;
  if (h.points > 0xffffffffu / h.record_size)
    throw InputError(path, format("header lies about its point count: POINTS %zu of %zu bytes "
                                  "exceed what a binary_compressed block can hold",
                                  h.points, h.record_size));
  const size_t need = h.points * h.record_size;
  if (have < 8) {
    if (h.points == 0 && have == 0) return {};
    throw InputError(path, "truncated: binary_compressed data has no size words");
  }
  uint32_t compressed = 0, uncompressed = 0;
  std::memcpy(&compressed, bytes.data() + h.data_offset, 4);
  std::memcpy(&uncompressed, bytes.data() + h.data_offset + 4, 4);
  if (uncompressed != need)
    throw InputError(path, format("header lies about its point count: POINTS %zu of %zu bytes "
                                  "need %zu bytes, the compressed block holds %u",
                                  h.points, h.record_size, need, uncompressed));
  if (have - 8 < compressed)
    throw InputError(path, format("truncated: compressed block of %u bytes, the file holds %zu",
                                  compressed, have - 8));
  // LZF's longest reference (3 bytes) yields 264 bytes: a block cannot
  // expand more than 88 times, so a header asking for more lies, and is
  // refused before the buffer is allocated.
  if ((need + kLzfMaxExpansion - 1) / kLzfMaxExpansion > compressed)
    throw InputError(path, format("header lies about its point count: POINTS %zu of %zu bytes "
                                  "need %zu bytes, more than a compressed block of %u bytes can "
                                  "hold (LZF expands at most %zu times)",
                                  h.points, h.record_size, need, compressed, kLzfMaxExpansion));
  if (need == 0) return {};
  buffer.resize(need);
  const auto* in = reinterpret_cast<const uint8_t*>(bytes.data() + h.data_offset + 8);
  if (!detail::lzf_decompress(in, compressed, buffer.data(), need))
    throw InputError(path, "corrupt LZF data in the binary_compressed block");
  // Field-major: all points' values of field 0, then field 1, ...
  Layout layout;
  size_t start = 0;
  for (const Field& f : h.fields) {
    layout.base.push_back(reinterpret_cast<const char*>(buffer.data()) + start);
    layout.stride.push_back(size_t(f.size) * size_t(f.count));
    start += size_t(f.size) * size_t(f.count) * h.points;
  }
  return columns_from_binary(h.fields, plan, layout, h.points, path);
}

size_t count_header_lines(const std::string& bytes, size_t data_offset) {
  size_t n = 0;
  for (size_t k = 0; k < data_offset && k < bytes.size(); ++k) n += bytes[k] == '\n';
  return n;
}

// ---------------------------------------------------------------------------
// PCD write.

struct OutColumn {
  std::string name;
  char type;  // 'F' or 'U'
  int size;
  const void* data;  // n values of `size` bytes
};

std::vector<OutColumn> out_columns(const PointCloud& cloud, std::vector<float>& x,
                                   std::vector<float>& y, std::vector<float>& z,
                                   const fs::path& path) {
  const size_t n = cloud.size();
  auto check = [&](size_t size, const std::string& name) {
    if (size != 0 && size != n)
      throw std::invalid_argument(path.string() + ": column '" + name + "' has " +
                                  std::to_string(size) + " values for " + std::to_string(n) +
                                  " points");
  };
  check(cloud.time_s.size(), "t");
  check(cloud.intensity.size(), "intensity");
  check(cloud.ring.size(), "ring");
  x.resize(n);
  y.resize(n);
  z.resize(n);
  for (size_t k = 0; k < n; ++k) {
    x[k] = cloud.xyz[k].x();
    y[k] = cloud.xyz[k].y();
    z[k] = cloud.xyz[k].z();
  }
  std::vector<OutColumn> cols = {{"x", 'F', 4, x.data()}, {"y", 'F', 4, y.data()},
                                 {"z", 'F', 4, z.data()}};
  if (!cloud.time_s.empty()) cols.push_back({"t", 'F', 4, cloud.time_s.data()});
  if (!cloud.intensity.empty()) cols.push_back({"intensity", 'F', 4, cloud.intensity.data()});
  if (!cloud.ring.empty()) cols.push_back({"ring", 'U', 2, cloud.ring.data()});
  for (const auto& [name, values] : cloud.extra) {
    check(values.size(), name);
    if (values.size() != n)
      throw std::invalid_argument(path.string() + ": column '" + name + "' is empty");
    const bool valid_name =
        !name.empty() && name.find_first_of(" \t\r\n#") == std::string::npos;
    if (!valid_name) throw std::invalid_argument(path.string() + ": bad field name '" + name + "'");
    for (const auto& c : cols)
      if (c.name == name)
        throw std::invalid_argument(path.string() + ": field '" + name + "' given twice");
    cols.push_back({name, 'F', 4, values.data()});
  }
  return cols;
}

std::string pcd_header(const std::vector<OutColumn>& cols, size_t n, PcdEncoding encoding) {
  std::string h = "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS";
  for (const auto& c : cols) h += " " + c.name;
  h += "\nSIZE";
  for (const auto& c : cols) h += " " + std::to_string(c.size);
  h += "\nTYPE";
  for (const auto& c : cols) h += std::string(" ") + c.type;
  h += "\nCOUNT";
  for (size_t i = 0; i < cols.size(); ++i) h += " 1";
  h += "\nWIDTH " + std::to_string(n) + "\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS " +
       std::to_string(n) + "\nDATA ";
  h += encoding == PcdEncoding::ascii    ? "ascii\n"
       : encoding == PcdEncoding::binary ? "binary\n"
                                         : "binary_compressed\n";
  return h;
}

void append_ascii(std::string& out, const std::vector<OutColumn>& cols, size_t n) {
  char buf[64];
  for (size_t k = 0; k < n; ++k) {
    for (size_t i = 0; i < cols.size(); ++i) {
      if (i) out += ' ';
      std::to_chars_result r;
      if (cols[i].type == 'U') {
        r = std::to_chars(buf, buf + sizeof buf, static_cast<const uint16_t*>(cols[i].data)[k]);
      } else if (cols[i].name == "rgb" || cols[i].name == "rgba") {
        // Packed colour bytes, as PCL's ascii writer prints them.
        uint32_t bits;
        std::memcpy(&bits, static_cast<const float*>(cols[i].data) + k, 4);
        r = std::to_chars(buf, buf + sizeof buf, bits);
      } else {
        // Shortest text that reads back as the same float.
        r = std::to_chars(buf, buf + sizeof buf, static_cast<const float*>(cols[i].data)[k]);
      }
      out.append(buf, size_t(r.ptr - buf));
    }
    out += '\n';
  }
}

}  // namespace

// ---------------------------------------------------------------------------

PointCloud read_pcd(const fs::path& path, CloudReadStats* stats) {
  const std::string bytes = detail::read_bytes(path);
  const PcdHeader h = parse_pcd_header(bytes, path);
  const ColumnPlan plan = plan_columns(h.fields, path);
  PointCloud cloud;
  if (h.encoding == PcdEncoding::ascii) {
    cloud = read_pcd_ascii(h, plan, bytes, path, count_header_lines(bytes, h.data_offset));
  } else if (h.encoding == PcdEncoding::binary) {
    cloud = read_pcd_binary(h, plan, bytes, path);
  } else {
    std::vector<uint8_t> buffer;
    cloud = read_pcd_compressed(h, plan, bytes, path, buffer);
  }
  finish(cloud, h.points, stats);
  return cloud;
}

void write_pcd(const fs::path& path, const PointCloud& cloud, PcdEncoding encoding) {
  std::vector<float> x, y, z;
  const auto cols = out_columns(cloud, x, y, z, path);
  const size_t n = cloud.size();
  std::string out = pcd_header(cols, n, encoding);
  size_t record = 0;
  for (const auto& c : cols) record += size_t(c.size);

  if (encoding == PcdEncoding::ascii) {
    out.reserve(out.size() + n * cols.size() * 10);
    append_ascii(out, cols, n);
  } else if (encoding == PcdEncoding::binary) {
    const size_t start = out.size();
    out.resize(start + n * record);
    size_t offset = 0;
    for (const auto& c : cols) {
      char* dst = out.data() + start + offset;
      const char* src = static_cast<const char*>(c.data);
      for (size_t k = 0; k < n; ++k) std::memcpy(dst + k * record, src + k * c.size, size_t(c.size));
      offset += size_t(c.size);
    }
  } else {
    // Field-major block, LZF-compressed, after two uint32 sizes (PCL's layout).
    std::vector<uint8_t> block(n * record);
    size_t start = 0;
    for (const auto& c : cols) {
      if (n) std::memcpy(block.data() + start, c.data, n * size_t(c.size));
      start += n * size_t(c.size);
    }
    if (block.size() > 0xffffffffu)
      throw std::invalid_argument(path.string() + ": cloud too large for binary_compressed PCD");
    const std::vector<uint8_t> packed = detail::lzf_compress(block.data(), block.size());
    const uint32_t sizes[2] = {uint32_t(packed.size()), uint32_t(block.size())};
    out.append(reinterpret_cast<const char*>(sizes), sizeof sizes);
    out.append(reinterpret_cast<const char*>(packed.data()), packed.size());
  }
  write_file_atomic(path, out);
}

// ---------------------------------------------------------------------------
// PLY.

namespace {

bool ply_type(std::string_view t, Kind& kind, int& size) {
  struct T {
    const char* a;
    const char* b;
    Kind kind;
    int size;
  };
  static const T types[] = {
      {"char", "int8", Kind::signed_, 1},     {"uchar", "uint8", Kind::unsigned_, 1},
      {"short", "int16", Kind::signed_, 2},   {"ushort", "uint16", Kind::unsigned_, 2},
      {"int", "int32", Kind::signed_, 4},     {"uint", "uint32", Kind::unsigned_, 4},
      {"float", "float32", Kind::float_, 4},  {"double", "float64", Kind::float_, 8}};
  for (const T& x : types)
    if (t == x.a || t == x.b) {
      kind = x.kind;
      size = x.size;
      return true;
    }
  return false;
}

struct PlyElement {
  std::string name;
  size_t count = 0;
  std::vector<Field> properties;
  bool has_list = false;
  size_t record_size = 0;
};

}  // namespace

PointCloud read_ply(const fs::path& path, CloudReadStats* stats) {
  const std::string bytes = detail::read_bytes(path);
  if (bytes.compare(0, 4, "ply\n") != 0 && bytes.compare(0, 5, "ply\r\n") != 0)
    throw InputError(path, "not a PLY file: does not start with 'ply'");
  bool ascii = false, have_format = false, have_end = false;
  std::vector<PlyElement> elements;
  size_t pos = 0, line_no = 0;
  while (pos < bytes.size() && !have_end) {
    const std::string_view line = take_line(bytes, pos);
    ++line_no;
    const std::string where = "header " + at_line(line_no);
    const auto tokens = detail::split_ws(line);
    if (tokens.empty() || line_no == 1) continue;
    if (tokens[0] == "comment" || tokens[0] == "obj_info") continue;
    if (tokens[0] == "format") {
      if (tokens.size() != 3) throw InputError(path, where + "malformed format line");
      if (tokens[1] == "ascii") ascii = true;
      else if (tokens[1] == "binary_little_endian") ascii = false;
      else
        throw InputError(path, where + "PLY format '" + std::string(tokens[1]) +
                                   "' is not supported (ascii or binary_little_endian)");
      have_format = true;
    } else if (tokens[0] == "element") {
      PlyElement e;
      if (tokens.size() != 3 || !parse_size(tokens[2], e.count))
        throw InputError(path, where + "malformed element line");
      e.name = std::string(tokens[1]);
      elements.push_back(e);
    } else if (tokens[0] == "property") {
      if (elements.empty()) throw InputError(path, where + "property before any element");
      PlyElement& e = elements.back();
      if (tokens.size() >= 2 && tokens[1] == "list") {
        e.has_list = true;
        continue;
      }
      Field f;
      if (tokens.size() != 3 || !ply_type(tokens[1], f.kind, f.size))
        throw InputError(path, where + "malformed property line '" + std::string(line) + "'");
      f.name = std::string(tokens[2]);
      f.offset = ascii ? e.properties.size() : e.record_size;
      e.record_size += size_t(f.size);
      e.properties.push_back(f);
    } else if (tokens[0] == "end_header") {
      have_end = true;
    } else {
      throw InputError(path, where + "not a PLY header line: '" +
                                 std::string(line.substr(0, 60)) + "'");
    }
  }
  if (!have_end) throw InputError(path, "PLY header has no end_header");
  if (!have_format) throw InputError(path, "PLY header has no format line");

  // Elements before the vertices are skipped; they must be of fixed size.
  size_t skip_bytes = 0, skip_lines = 0;
  const PlyElement* vertex = nullptr;
  for (const PlyElement& e : elements) {
    if (e.name == "vertex") {
      vertex = &e;
      break;
    }
    if (e.has_list && !ascii)
      throw InputError(path, "element '" + e.name + "' before the vertices has list properties");
    if (!ascii) {
      // Checked against the file's size before any sum can overflow.
      const size_t have = bytes.size() - std::min(pos, bytes.size());
      if (e.record_size && e.count > (have - std::min(skip_bytes, have)) / e.record_size)
        throw InputError(path, format("truncated: element '%s' of %zu records of %zu bytes needs "
                                      "more than the %zu bytes the file holds",
                                      e.name.c_str(), e.count, e.record_size, have));
      skip_bytes += e.count * e.record_size;
    }
    skip_lines = std::min(skip_lines, SIZE_MAX - e.count) + e.count;  // saturates
  }
  if (!vertex) throw InputError(path, "PLY file has no vertex element");
  if (vertex->has_list) throw InputError(path, "vertex element has list properties");
  const bool more_elements = vertex != &elements.back();
  const ColumnPlan plan = plan_columns(vertex->properties, path);
  const size_t n = vertex->count;

  PointCloud cloud;
  if (!ascii) {
    const size_t have = bytes.size() - std::min(pos, bytes.size());
    if (n > (have - skip_bytes) / vertex->record_size)
      throw InputError(path, format("truncated: %zu vertices of %zu bytes need more than the %zu "
                                    "bytes the file holds",
                                    n, vertex->record_size, have));
    const size_t need = skip_bytes + n * vertex->record_size;
    if (have < need)
      throw InputError(path, format("truncated: %zu vertices of %zu bytes need %zu bytes, the file "
                                    "holds %zu",
                                    n, vertex->record_size, need, have));
    if (have > need && !more_elements)
      throw InputError(path, format("header lies about its vertex count: %zu vertices need %zu "
                                    "bytes, the file holds %zu",
                                    n, need, have));
    Layout layout;
    const char* data = bytes.data() + pos + skip_bytes;
    for (const Field& f : vertex->properties) {
      layout.base.push_back(data + f.offset);
      layout.stride.push_back(vertex->record_size);
    }
    cloud = columns_from_binary(vertex->properties, plan, layout, n, path);
  } else {
    // Reuse the PCD ascii reader: same token layout, one vertex a line.
    PcdHeader h;
    h.fields = vertex->properties;
    h.points = n;
    h.values_per_point = vertex->properties.size();
    // Skip preceding elements' lines, then read exactly n non-blank lines.
    size_t start = std::min(pos, bytes.size());
    size_t lines_before = line_no;
    for (size_t k = 0; k < skip_lines && start < bytes.size(); ++k) {
      const size_t e = bytes.find('\n', start);
      start = e == std::string::npos ? bytes.size() : e + 1;
      ++lines_before;
    }
    size_t stop = start;
    size_t taken = 0;
    while (taken < n && stop < bytes.size()) {
      const size_t e = bytes.find('\n', stop);
      stop = e == std::string::npos ? bytes.size() : e + 1;
      ++taken;
    }
    std::string body = more_elements ? bytes.substr(start, stop - start) : bytes.substr(start);
    h.data_offset = 0;
    cloud = read_pcd_ascii(h, plan, body, path, lines_before);
  }
  finish(cloud, n, stats);
  return cloud;
}

// ---------------------------------------------------------------------------
// KITTI velodyne .bin.

PointCloud read_kitti_bin(const fs::path& path, CloudReadStats* stats) {
  const std::string bytes = detail::read_bytes(path);
  constexpr size_t kRecord = 4 * sizeof(float);  // x y z reflectance
  if (bytes.size() % kRecord != 0)
    throw InputError(path, format("file size %zu bytes is not a multiple of 16 (float32 x y z "
                                  "reflectance per point)",
                                  bytes.size()));
  const size_t n = bytes.size() / kRecord;
  PointCloud cloud;
  cloud.xyz.resize(n);
  cloud.intensity.resize(n);
  const char* p = bytes.data();
  for (size_t k = 0; k < n; ++k, p += kRecord) {
    std::memcpy(cloud.xyz[k].data(), p, 3 * sizeof(float));
    std::memcpy(&cloud.intensity[k], p + 3 * sizeof(float), sizeof(float));
  }
  finish(cloud, n, stats);
  return cloud;
}

}  // namespace gs::io
