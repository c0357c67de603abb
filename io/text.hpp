// Small helpers shared by the io readers (internal to io/): whole-file reads
// with clear errors, line and token splitting, strict number parsing, printf
// formatting. Not part of the io API other modules code against.
#pragma once

#include <Eigen/Geometry>
#include <cstdio>
#include <filesystem>
#include <string>
#include <string_view>
#include <vector>

namespace gs::io::detail {

// The whole file in memory. InputError naming the file when it is missing, a
// folder, or cannot be read.
std::string read_bytes(const std::filesystem::path& path);

// Lines without their '\n' (and a trailing '\r'); line k (1-based) is
// lines[k - 1]. A final line without '\n' counts; a final empty one does not.
std::vector<std::string_view> split_lines(std::string_view text);
// Tokens separated by spaces or tabs.
std::vector<std::string_view> split_ws(std::string_view line);
// Fields separated by `sep`, each trimmed of spaces and tabs.
std::vector<std::string_view> split_on(std::string_view line, char sep);
std::string_view trim(std::string_view s);
bool is_blank(std::string_view line);

// The whole token must be a number (no trailing characters). Locale-free.
bool parse_double(std::string_view token, double& value);
bool parse_int(std::string_view token, long long& value);

// Parses every token as a finite double; false (and `bad` set to the first
// offending token's index) otherwise.
bool parse_finite_doubles(const std::vector<std::string_view>& tokens, std::vector<double>& values,
                          size_t& bad);

// A pose from 12 numbers, the 3×4 [R | t] row-major (KITTI poses, calib
// Tr). R must be a rotation to 1e-3 (files print ~7 digits); it is projected
// onto the nearest exact rotation. Returns "" or what is wrong.
std::string pose_from_3x4(const std::vector<double>& v, Eigen::Isometry3d& T);

// A pose from TUM's translation and quaternion (x y z w order). The
// quaternion must have unit norm to 1e-2 and is normalized. Returns "" or
// what is wrong.
std::string pose_from_tum(const double* t, const double* q_xyzw, Eigen::Isometry3d& T);

// printf into a std::string.
template <class... Args>
std::string format(const char* fmt, Args... args) {
  const int n = std::snprintf(nullptr, 0, fmt, args...);
  std::string s(size_t(n > 0 ? n : 0), '\0');
  std::snprintf(s.data(), s.size() + 1, fmt, args...);
  return s;
}

// "line 12: " prefix for messages.
inline std::string at_line(size_t line) { return "line " + std::to_string(line) + ": "; }

}  // namespace gs::io::detail
