#include "io/text.hpp"

#include <cerrno>
#include <charconv>
#include <cmath>
#include <cstring>
#include <Eigen/SVD>

#include "pipeline/errors.hpp"

namespace gs::io::detail {
namespace fs = std::filesystem;

std::string read_bytes(const fs::path& path) {
  std::error_code ec;
  const fs::file_status st = fs::status(path, ec);
  if (!fs::exists(st)) throw InputError(path, "does not exist");
  if (fs::is_directory(st)) throw InputError(path, "is a folder, not a file");
  std::FILE* f = std::fopen(path.c_str(), "rb");
  if (!f) throw InputError(path, std::string("cannot open for reading: ") + std::strerror(errno));
  // One read of the whole file: no per-byte stream overhead.
  std::string bytes;
  const uintmax_t size = fs::file_size(path, ec);
  if (!ec) bytes.resize(size_t(size));
  size_t got = bytes.empty() ? 0 : std::fread(bytes.data(), 1, bytes.size(), f);
  bytes.resize(got);
  // The file may have grown, or be a pipe with no size: read on to the end.
  char buf[65536];
  size_t n;
  while ((n = std::fread(buf, 1, sizeof buf, f)) > 0) bytes.append(buf, n);
  const bool failed = std::ferror(f);
  std::fclose(f);
  if (failed) throw InputError(path, "read failed");
  return bytes;
}

std::vector<std::string_view> split_lines(std::string_view text) {
  std::vector<std::string_view> lines;
  size_t start = 0;
  while (start < text.size()) {
    size_t end = text.find('\n', start);
    if (end == std::string_view::npos) end = text.size();
    std::string_view line = text.substr(start, end - start);
    if (!line.empty() && line.back() == '\r') line.remove_suffix(1);
    lines.push_back(line);
    start = end + 1;
  }
  return lines;
}

static bool is_space(char c) { return c == ' ' || c == '\t' || c == '\r'; }

std::string_view trim(std::string_view s) {
  while (!s.empty() && is_space(s.front())) s.remove_prefix(1);
  while (!s.empty() && is_space(s.back())) s.remove_suffix(1);
  return s;
}

bool is_blank(std::string_view line) { return trim(line).empty(); }

std::vector<std::string_view> split_ws(std::string_view line) {
  std::vector<std::string_view> tokens;
  size_t i = 0;
  while (i < line.size()) {
    while (i < line.size() && is_space(line[i])) ++i;
    size_t j = i;
    while (j < line.size() && !is_space(line[j])) ++j;
    if (j > i) tokens.push_back(line.substr(i, j - i));
    i = j;
  }
  return tokens;
}

std::vector<std::string_view> split_on(std::string_view line, char sep) {
  std::vector<std::string_view> fields;
  size_t start = 0;
  while (true) {
    const size_t end = line.find(sep, start);
    fields.push_back(trim(line.substr(start, end == std::string_view::npos ? end : end - start)));
    if (end == std::string_view::npos) break;
    start = end + 1;
  }
  return fields;
}

bool parse_double(std::string_view token, double& value) {
  if (!token.empty() && token.front() == '+') token.remove_prefix(1);
  if (token.empty()) return false;
  const char* end = token.data() + token.size();
  const auto r = std::from_chars(token.data(), end, value);
  return r.ec == std::errc() && r.ptr == end;
}

bool parse_int(std::string_view token, long long& value) {
  if (!token.empty() && token.front() == '+') token.remove_prefix(1);
  if (token.empty()) return false;
  const char* end = token.data() + token.size();
  const auto r = std::from_chars(token.data(), end, value);
  return r.ec == std::errc() && r.ptr == end;
}

bool parse_finite_doubles(const std::vector<std::string_view>& tokens, std::vector<double>& values,
                          size_t& bad) {
  values.resize(tokens.size());
  for (size_t i = 0; i < tokens.size(); ++i) {
    if (!parse_double(tokens[i], values[i]) || !std::isfinite(values[i])) {
      bad = i;
      return false;
    }
  }
  return true;
}

std::string pose_from_3x4(const std::vector<double>& v, Eigen::Isometry3d& T) {
  if (v.size() != 12) return "expected 12 numbers (3x4 row-major), got " + std::to_string(v.size());
  Eigen::Matrix3d R;
  Eigen::Vector3d t;
  for (int r = 0; r < 3; ++r) {
    for (int c = 0; c < 3; ++c) R(r, c) = v[size_t(4 * r + c)];
    t[r] = v[size_t(4 * r + 3)];
  }
  const double err = (R.transpose() * R - Eigen::Matrix3d::Identity()).cwiseAbs().maxCoeff();
  if (err > 1e-3 || R.determinant() <= 0.0)
    return format("the 3x3 part is not a rotation (|R^T R - I| = %.3g, det = %.6g)", err,
                  R.determinant());
  // Nearest rotation in the Frobenius norm: U V^T of the SVD.
  const Eigen::JacobiSVD<Eigen::Matrix3d> svd(R, Eigen::ComputeFullU | Eigen::ComputeFullV);
  T = Eigen::Isometry3d::Identity();
  T.linear() = svd.matrixU() * svd.matrixV().transpose();
  T.translation() = t;
  return "";
}

std::string pose_from_tum(const double* t, const double* q_xyzw, Eigen::Isometry3d& T) {
  Eigen::Quaterniond q(q_xyzw[3], q_xyzw[0], q_xyzw[1], q_xyzw[2]);
  const double norm = q.norm();
  if (std::abs(norm - 1.0) > 1e-2)
    return format("quaternion (%g %g %g %g) has norm %.6g, expected 1", q_xyzw[0], q_xyzw[1],
                  q_xyzw[2], q_xyzw[3], norm);
  T = Eigen::Isometry3d::Identity();
  T.linear() = q.normalized().toRotationMatrix();
  T.translation() = Eigen::Vector3d(t[0], t[1], t[2]);
  return "";
}

}  // namespace gs::io::detail
