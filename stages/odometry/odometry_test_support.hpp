// Helpers shared by the odometry stage's test files (odometry_test.cpp,
// odometry_gate_test.cpp): the stage's command line, its outputs read back,
// and the error of a trajectory against the truth.
#pragma once

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <sstream>
#include <string>
#include <vector>

#include "io/json_artifact.hpp"
#include "io/trajectory.hpp"
#include "pipeline/files.hpp"
#include "pipeline/geometry.hpp"
#include "tests/testing.hpp"

namespace gs::odometry::testing {

namespace fs = std::filesystem;

constexpr double kDeg = M_PI / 180.0;

inline std::string odometry_cmd(const fs::path& session, const fs::path& work, const std::string& extra = "") {
  return gs::testing::bin("odometry").string() + " --session " + session.string() + " --work " +
         work.string() + " --log-level warn " + extra + " 2>&1";
}

inline nlohmann::json read_json(const fs::path& p) { return nlohmann::json::parse(gs::read_file(p)); }

inline std::vector<std::string> lines_of(const fs::path& p) {
  std::istringstream in(gs::read_file(p));
  std::vector<std::string> lines;
  for (std::string l; std::getline(in, l);)
    if (!l.empty()) lines.push_back(l);
  return lines;
}

// Largest pose error [m], [deg] of est against gt expressed in gt's first frame.
inline std::pair<double, double> max_absolute_error(const gs::io::Trajectory& est, const gs::io::Trajectory& gt) {
  double dt = 0, dr = 0;
  const Eigen::Isometry3d T0_inv = gt.front().T.inverse();
  for (size_t k = 0; k < std::min(est.size(), gt.size()); ++k) {
    const Eigen::Isometry3d err = (T0_inv * gt[k].T).inverse() * est[k].T;
    dt = std::max(dt, err.translation().norm());
    dr = std::max(dr, gs::rotation_angle(err.linear()) / kDeg);
  }
  return {dt, dr};
}

// The box session's scans carry per-point time but no motion distortion:
// deskew in mode off says so, and the odometry then compensates nothing.
inline void deskew_off(const fs::path& session, const fs::path& work) {
  const auto res = gs::testing::run(gs::testing::bin("deskew").string() + " --session " + session.string() +
                                    " --work " + work.string() + " --log-level warn --set mode=off 2>&1");
  ASSERT_EQ(res.exit_code, 0) << res.out;
}

// Column `c` of scans.csv, row by row (header skipped).
inline std::vector<double> scans_column(const fs::path& work, int c) {
  std::vector<double> out;
  const auto lines = lines_of(work / "odometry" / "scans.csv");
  for (size_t i = 1; i < lines.size(); ++i) {
    std::istringstream row(lines[i]);
    std::string cell;
    for (int k = 0; k <= c; ++k) std::getline(row, cell, ',');
    out.push_back(std::stod(cell));
  }
  return out;
}

}  // namespace gs::odometry::testing
