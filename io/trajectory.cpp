#include "io/trajectory.hpp"

#include <charconv>
#include <cmath>
#include <stdexcept>
#include <string>

#include "io/text.hpp"
#include "pipeline/errors.hpp"
#include "pipeline/files.hpp"

namespace gs::io {
namespace fs = std::filesystem;
using detail::at_line;
using detail::format;

namespace {

bool skipped(std::string_view line) {
  const std::string_view t = detail::trim(line);
  return t.empty() || t.front() == '#';
}

// Unit quaternion of a rotation with w >= 0, so equal poses print alike.
Eigen::Quaterniond canonical_quaternion(const Eigen::Matrix3d& R) {
  Eigen::Quaterniond q(R);
  q.normalize();
  if (q.w() < 0) q.coeffs() = -q.coeffs();
  return q;
}

bool finite_pose(const Eigen::Isometry3d& T) { return T.matrix().allFinite(); }

}  // namespace

Trajectory read_tum(const fs::path& path) {
  const std::string text = detail::read_bytes(path);
  const auto lines = detail::split_lines(text);
  Trajectory trajectory;
  std::vector<double> v;
  for (size_t l = 0; l < lines.size(); ++l) {
    if (skipped(lines[l])) continue;
    const size_t line_no = l + 1;
    const auto tokens = detail::split_ws(lines[l]);
    if (tokens.size() != 8)
      throw InputError(path, at_line(line_no) + "expected 8 numbers (t tx ty tz qx qy qz qw), got " +
                                 std::to_string(tokens.size()) + " fields");
    size_t bad = 0;
    if (!detail::parse_finite_doubles(tokens, v, bad))
      throw InputError(path, at_line(line_no) + "'" + std::string(tokens[bad]) +
                                 "' is not a finite number");
    StampedPose p;
    p.stamp = v[0];
    const std::string why = detail::pose_from_tum(&v[1], &v[4], p.T);
    if (!why.empty()) throw InputError(path, at_line(line_no) + why);
    if (!trajectory.empty() && !(p.stamp > trajectory.back().stamp))
      throw InputError(path, at_line(line_no) +
                                 format("stamp %.9f does not increase (previous %.9f)", p.stamp,
                                        trajectory.back().stamp));
    trajectory.push_back(p);
  }
  return trajectory;
}

void write_tum(const fs::path& path, const Trajectory& trajectory) {
  std::string out;
  out.reserve(trajectory.size() * 120);
  for (size_t i = 0; i < trajectory.size(); ++i) {
    const StampedPose& p = trajectory[i];
    if (!std::isfinite(p.stamp) || !finite_pose(p.T))
      throw std::invalid_argument(path.string() + ": pose " + std::to_string(i) + " is not finite");
    if (i && !(p.stamp > trajectory[i - 1].stamp))
      throw std::invalid_argument(path.string() + ": stamp of pose " + std::to_string(i) +
                                  " does not increase");
    const Eigen::Vector3d t = p.T.translation();
    const Eigen::Quaterniond q = canonical_quaternion(p.T.rotation());
    // 1 ns stamps; 9 significant digits: sub-µm translation, ~1e-9 rotation.
    out += format("%.9f %.9g %.9g %.9g %.9g %.9g %.9g %.9g\n", p.stamp, t.x(), t.y(), t.z(), q.x(),
                  q.y(), q.z(), q.w());
  }
  write_file_atomic(path, out);
}

std::vector<Eigen::Isometry3d> read_kitti_poses(const fs::path& path) {
  const std::string text = detail::read_bytes(path);
  const auto lines = detail::split_lines(text);
  std::vector<Eigen::Isometry3d> poses;
  std::vector<double> v;
  for (size_t l = 0; l < lines.size(); ++l) {
    if (detail::is_blank(lines[l])) continue;
    const size_t line_no = l + 1;
    const auto tokens = detail::split_ws(lines[l]);
    if (tokens.size() != 12)
      throw InputError(path, at_line(line_no) + "expected 12 numbers (3x4 pose), got " +
                                 std::to_string(tokens.size()) + " fields");
    size_t bad = 0;
    if (!detail::parse_finite_doubles(tokens, v, bad))
      throw InputError(path, at_line(line_no) + "'" + std::string(tokens[bad]) +
                                 "' is not a finite number");
    Eigen::Isometry3d T;
    const std::string why = detail::pose_from_3x4(v, T);
    if (!why.empty()) throw InputError(path, at_line(line_no) + why);
    poses.push_back(T);
  }
  return poses;
}

void write_kitti_poses(const fs::path& path, const std::vector<Eigen::Isometry3d>& poses) {
  std::string out;
  out.reserve(poses.size() * 200);
  for (size_t i = 0; i < poses.size(); ++i) {
    if (!finite_pose(poses[i]))
      throw std::invalid_argument(path.string() + ": pose " + std::to_string(i) + " is not finite");
    const Eigen::Matrix4d M = poses[i].matrix();
    for (int r = 0; r < 3; ++r)
      for (int c = 0; c < 4; ++c) {
        // Shortest text that reads back as the same double.
        char buf[32];
        const auto res = std::to_chars(buf, buf + sizeof buf, M(r, c));
        out.append(buf, size_t(res.ptr - buf));
        out += (r == 2 && c == 3) ? '\n' : ' ';
      }
  }
  write_file_atomic(path, out);
}

}  // namespace gs::io
