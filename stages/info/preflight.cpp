#include "stages/info/preflight.hpp"

#include <cstdint>
#include <cstring>
#include <fstream>
#include <sstream>

#include "pipeline/errors.hpp"
#include "pipeline/log.hpp"

namespace gs::info {
namespace fs = std::filesystem;

namespace {

constexpr size_t kHeaderBytes = 4096;           // read first: most headers are a few hundred bytes
constexpr size_t kMaxHeaderBytes = 64 * 1024;  // a header longer than this is not one

// The file's first bytes, up to `limit`.
std::string head(const fs::path& file, size_t limit) {
  std::ifstream in(file, std::ios::binary);
  if (!in) throw InputError(file, "cannot be opened");
  std::string bytes(limit, '\0');
  in.read(bytes.data(), std::streamsize(limit));
  bytes.resize(size_t(in.gcount()));
  return bytes;
}

// Splits the header's lines (up to and including the line starting with
// `last`) into whitespace-separated words; `offset` gets the first byte
// after that line. Empty when `last` is not found.
std::vector<std::vector<std::string>> header_lines(const std::string& bytes, const std::string& last,
                                                   size_t& offset) {
  std::vector<std::vector<std::string>> lines;
  size_t pos = 0;
  while (pos < bytes.size()) {
    const size_t end = bytes.find('\n', pos);
    if (end == std::string::npos) break;
    std::istringstream words(bytes.substr(pos, end - pos));
    std::vector<std::string> w;
    for (std::string x; words >> x;) w.push_back(x);
    pos = end + 1;
    if (w.empty() || w[0][0] == '#') continue;
    lines.push_back(w);
    if (w[0] == last) {
      offset = pos;
      return lines;
    }
  }
  return {};
}

// The header's lines of `file` up to the `last` one: the first 4 KiB, then
// 64 KiB when the header is longer.
std::vector<std::vector<std::string>> read_header(const fs::path& file, const std::string& last, size_t& offset) {
  auto lines = header_lines(head(file, kHeaderBytes), last, offset);
  if (lines.empty()) lines = header_lines(head(file, kMaxHeaderBytes), last, offset);
  return lines;
}

size_t to_count(const std::string& word, const fs::path& file, const std::string& what) {
  try {
    size_t used = 0;
    const long long v = std::stoll(word, &used);
    if (used == word.size() && v >= 0) return size_t(v);
  } catch (const std::exception&) {
  }
  throw InputError(file, what + " '" + word + "' is not a count");
}

size_t check_pcd(const fs::path& file, uintmax_t file_bytes) {
  size_t offset = 0;
  const auto lines = read_header(file, "DATA", offset);
  if (lines.empty()) throw InputError(file, "not a PCD file: no DATA line in its first 64 KiB");
  std::vector<size_t> sizes, counts;
  size_t points = 0, width = 0, height = 1;
  bool have_points = false;
  std::string encoding;
  for (const auto& w : lines) {
    if (w[0] == "SIZE")
      for (size_t i = 1; i < w.size(); ++i) sizes.push_back(to_count(w[i], file, "SIZE"));
    else if (w[0] == "COUNT")
      for (size_t i = 1; i < w.size(); ++i) counts.push_back(to_count(w[i], file, "COUNT"));
    else if (w[0] == "WIDTH" && w.size() == 2) width = to_count(w[1], file, "WIDTH");
    else if (w[0] == "HEIGHT" && w.size() == 2) height = to_count(w[1], file, "HEIGHT");
    else if (w[0] == "POINTS" && w.size() == 2) points = to_count(w[1], file, "POINTS"), have_points = true;
    else if (w[0] == "DATA" && w.size() == 2) encoding = w[1];
  }
  if (!have_points) points = width * height;
  if (points == 0) throw InputError(file, "the header declares no points");
  if (counts.empty()) counts.assign(sizes.size(), 1);
  if (sizes.empty() || counts.size() != sizes.size())
    throw InputError(file, "PCD header: SIZE and COUNT do not describe the fields");
  size_t record = 0;
  for (size_t i = 0; i < sizes.size(); ++i) {
    if (sizes[i] == 0 || sizes[i] > 8 || counts[i] == 0 || counts[i] > (1 << 20))
      throw InputError(file, "PCD header: a field's SIZE or COUNT is out of range");
    record += sizes[i] * counts[i];
  }
  const uintmax_t data = file_bytes - std::min<uintmax_t>(offset, file_bytes);
  if (points > (uintmax_t(1) << 40) / record)
    throw InputError(file, strf("POINTS %zu x %zu bytes is not a scan", points, record));
  const uintmax_t need = uintmax_t(points) * record;
  if (encoding == "binary") {
    if (data < need)
      throw InputError(file, strf("truncated: POINTS %zu x %zu bytes need %ju bytes of data, the file holds %ju",
                                  points, record, need, data));
  } else if (encoding == "binary_compressed") {
    const std::string block = head(file, offset + 8);
    if (block.size() < offset + 8) throw InputError(file, "truncated: no compressed block after DATA");
    uint32_t sizes_u32[2];
    std::memcpy(sizes_u32, block.data() + offset, 8);
    if (data - 8 < sizes_u32[0])
      throw InputError(file, strf("truncated: the compressed block of %u bytes does not fit the %ju bytes "
                                  "after its header",
                                  sizes_u32[0], data - 8));
    if (sizes_u32[1] != need)
      throw InputError(file, strf("header lies about its point count: POINTS %zu x %zu bytes = %ju, the "
                                  "compressed block expands to %u",
                                  points, record, need, sizes_u32[1]));
  } else if (encoding == "ascii") {
    if (data == 0) throw InputError(file, "truncated: nothing after DATA ascii");
  } else {
    throw InputError(file, "unknown DATA encoding '" + encoding + "'");
  }
  return points;
}

size_t ply_type_size(const std::string& type) {
  if (type == "char" || type == "uchar" || type == "int8" || type == "uint8") return 1;
  if (type == "short" || type == "ushort" || type == "int16" || type == "uint16") return 2;
  if (type == "int" || type == "uint" || type == "float" || type == "int32" || type == "uint32" ||
      type == "float32")
    return 4;
  if (type == "double" || type == "float64") return 8;
  return 0;
}

size_t check_ply(const fs::path& file, uintmax_t file_bytes) {
  size_t offset = 0;
  const auto lines = read_header(file, "end_header", offset);
  if (lines.empty() || lines[0][0] != "ply") throw InputError(file, "not a PLY file: no end_header in its first 64 KiB");
  struct Element {
    std::string name;
    size_t count = 0, record = 0;  // records, and bytes each
    bool fixed = true;             // no list property
  };
  std::vector<Element> elements;
  bool binary = false;
  for (const auto& w : lines) {
    if (w[0] == "format" && w.size() >= 2) binary = w[1] != "ascii";
    if (w[0] == "element" && w.size() == 3) elements.push_back({w[1], to_count(w[2], file, "element count")});
    if (w[0] == "property" && w.size() >= 3 && !elements.empty()) {
      if (w[1] == "list") elements.back().fixed = false;
      elements.back().record += ply_type_size(w[1]);
    }
  }
  uintmax_t before_vertices = 0;  // bytes of the elements before the vertices
  bool fixed = true;
  const Element* vertex = nullptr;
  for (const Element& e : elements) {
    if (e.name == "vertex") {
      vertex = &e;
      break;
    }
    before_vertices += uintmax_t(e.count) * e.record;
    fixed = fixed && e.fixed;
  }
  if (!vertex || vertex->count == 0) throw InputError(file, "the PLY header declares no vertices");
  const size_t vertices = vertex->count, record = vertex->record;
  fixed = fixed && vertex->fixed;
  if (binary && fixed && record > 0) {
    const uintmax_t data = file_bytes - std::min<uintmax_t>(offset, file_bytes);
    if (vertices > (uintmax_t(1) << 40) / record)
      throw InputError(file, strf("%zu vertices x %zu bytes is not a scan", vertices, record));
    const uintmax_t need = before_vertices + uintmax_t(vertices) * record;
    if (data < need)
      throw InputError(file, strf("truncated: %zu vertices of %zu bytes need %ju bytes of data, the file holds %ju",
                                  vertices, record, need, data));
  }
  return vertices;
}

}  // namespace

size_t check_scan_header(const fs::path& scan) {
  std::error_code ec;
  const uintmax_t bytes = fs::file_size(scan, ec);
  if (ec) throw InputError(scan, "cannot be read (" + ec.message() + ")");
  if (bytes == 0) throw InputError(scan, "empty file");
  const std::string ext = scan.extension().string();
  if (ext == ".pcd") return check_pcd(scan, bytes);
  if (ext == ".ply") return check_ply(scan, bytes);
  if (ext == ".bin") {
    if (bytes % 16 != 0)
      throw InputError(scan, strf("truncated: %ju bytes is not a whole number of 16-byte points", bytes));
    return size_t(bytes / 16);
  }
  throw InputError(scan, "unknown scan format '" + ext + "' (.pcd, .ply, .bin)");
}

nlohmann::json preflight(const io::Session& session) {
  size_t points = 0;
  for (const fs::path& scan : session.scan_files) points += check_scan_header(scan);
  nlohmann::json j = {{"scans", session.scan_files.size()}, {"points_declared", points}};
  if (!session.imu_csv.empty()) j["imu_samples"] = io::read_imu(session.imu_csv).size();
  if (!session.wheel_csv.empty()) j["wheel_samples"] = io::read_wheel(session.wheel_csv).size();
  if (!session.ground_truth.empty()) j["ground_truth_poses"] = io::read_ground_truth(session).size();
  j["levels_labelled_scans"] = io::read_scan_levels(session).size();
  return j;
}

}  // namespace gs::info
