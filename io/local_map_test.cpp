// io/local_map: both layouts read back to the points and covariances written
// (the compact one within its stated rounding), and what is not a local map
// is bad input.
#include "io/local_map.hpp"

#include <gtest/gtest.h>

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>
#include <Eigen/Geometry>
#include <cmath>
#include <random>

#include "io/pcd.hpp"
#include "pipeline/errors.hpp"
#include "tests/testing.hpp"

namespace gs::io {
namespace {
namespace fs = std::filesystem;

// Points and covariances like a sliding map's: ranges 1–80 m, covariances
// R diag(σ²) Rᵀ with σ from 0.5 mm to 0.2 m (the elimination bound) and a
// random orientation — thin discs across the ray included (σ ratio up to 60).
void sliding_map_like(size_t n, std::vector<Eigen::Vector3d>* points, std::vector<Eigen::Matrix3d>* covs) {
  std::mt19937 rng(7);
  std::uniform_real_distribution<double> unit(-1.0, 1.0), log_sigma(std::log(5e-4), std::log(0.2));
  for (size_t i = 0; i < n; ++i) {
    const Eigen::Vector3d dir = Eigen::Vector3d(unit(rng), unit(rng), 0.3 * unit(rng)).normalized();
    points->push_back(dir * (1.0 + 79.0 * 0.5 * (1.0 + unit(rng))));
    const Eigen::Matrix3d R =
        Eigen::Quaterniond(unit(rng), unit(rng), unit(rng), unit(rng)).normalized().toRotationMatrix();
    Eigen::Vector3d sigma(std::exp(log_sigma(rng)), std::exp(log_sigma(rng)), std::exp(log_sigma(rng)));
    sigma[2] = std::max(sigma[2], sigma.head<2>().maxCoeff() / 60.0);
    covs->push_back(R * sigma.cwiseAbs2().asDiagonal() * R.transpose());
  }
}

TEST(LocalMap, CompactReadsBackToTheSamePointsAndCovariances) {
  testing::TempDir dir;
  std::vector<Eigen::Vector3d> points;
  std::vector<Eigen::Matrix3d> covs;
  sliding_map_like(5000, &points, &covs);
  for (const PcdEncoding encoding : {PcdEncoding::binary, PcdEncoding::binary_compressed}) {
    const fs::path file = dir.path() / "kf_000000.pcd";
    write_local_map(file, points, covs, LocalMapLayout::compact, encoding);
    // 21 bytes a point and the header (LZF adds at most 1/32 on data it cannot compress).
    EXPECT_LT(fs::file_size(file), (encoding == PcdEncoding::binary ? 21 : 22) * points.size() + 400);
    const LocalMap back = read_local_map(file);
    ASSERT_EQ(back.points.size(), points.size());
    ASSERT_EQ(back.covariances.size(), points.size());
    double worst_diag = 0;
    int shrunk = 0;
    for (size_t i = 0; i < points.size(); ++i) {
      // The points are the float32 values, exactly.
      ASSERT_EQ(back.points[i], points[i].cast<float>().cast<double>()) << "point " << i;
      const Eigen::Matrix3d& c = covs[i];
      const Eigen::Matrix3d& b = back.covariances[i];
      ASSERT_EQ(b, b.transpose()) << "point " << i;
      ASSERT_GT(Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d>(b).eigenvalues().minCoeff(), 0.0) << "point " << i;
      // The thin direction kept: λ_min at least about half of what it was.
      const double l_c = Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d>(c).eigenvalues().minCoeff();
      const double l_b = Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d>(b).eigenvalues().minCoeff();
      EXPECT_GT(l_b, 0.45 * l_c) << "point " << i;
      // ρ within half a code step (1/254), or shrunk towards 0 (a thin covariance).
      bool rounded = true;
      for (int r = 0; r < 3; ++r) {
        worst_diag = std::max(worst_diag, std::abs(b(r, r) - c(r, r)) / c(r, r));
        for (int s = r + 1; s < 3; ++s) {
          const double d = std::sqrt(c(r, r) * c(s, s));
          rounded = rounded && std::abs(b(r, s) - c(r, s)) / d <= 1.0 / 254 + 2.3e-4;
          EXPECT_LE(std::abs(b(r, s)) / d, std::abs(c(r, s)) / d + 1.0 / 254 + 2.3e-4) << "point " << i;
        }
      }
      // As thin as a sliding map's covariances get (garage: σ ratio 8.6 at
      // most): plain rounding.
      const double l_max = Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d>(c).eigenvalues().maxCoeff();
      if (l_max < 100 * l_c) {
        EXPECT_TRUE(rounded) << "point " << i;
      }
      shrunk += !rounded;
    }
    // The header's bounds: Σ_ii within 2.2e-4 relative; only thin covariances shrunk.
    EXPECT_LT(worst_diag, 2.2e-4);
    EXPECT_GT(worst_diag, 0.0);  // rounded, not stored as is
    EXPECT_LT(shrunk, int(points.size() / 2));
    // Loop-close reads the points with read_pcd: the same floats.
    const PointCloud cloud = read_pcd(file);
    ASSERT_EQ(cloud.size(), points.size());
    for (size_t i = 0; i < points.size(); ++i) ASSERT_EQ(cloud.xyz[i], points[i].cast<float>()) << "point " << i;
  }
}

TEST(LocalMap, Float32ReadsBackToTheFloatValues) {
  testing::TempDir dir;
  std::vector<Eigen::Vector3d> points;
  std::vector<Eigen::Matrix3d> covs;
  sliding_map_like(500, &points, &covs);
  const fs::path file = dir.path() / "kf_000001.pcd";
  write_local_map(file, points, covs, LocalMapLayout::float32);
  EXPECT_EQ(field_names(read_pcd(file)), "x y z cxx cxy cxz cyy cyz czz");  // the layout before the compact one
  const LocalMap back = read_local_map(file);
  ASSERT_EQ(back.points.size(), points.size());
  for (size_t i = 0; i < points.size(); ++i) {
    EXPECT_EQ(back.points[i], points[i].cast<float>().cast<double>());
    EXPECT_EQ(back.covariances[i], covs[i].cast<float>().cast<double>());
  }
}

// Local maps written before the 8-bit correlations (rxy rxz ryz, ρ = r / 32767) read as they were.
TEST(LocalMap, TheEarlierSixteenBitCorrelationsRead) {
  testing::TempDir dir;
  PointCloud cloud;
  cloud.xyz = {Eigen::Vector3f(1, 2, 3)};
  const double sx = 0.01, sy = 0.02, sz = 0.005;
  const char* const names[6] = {"sx", "sy", "sz", "rxy", "rxz", "ryz"};
  const float codes[6] = {float(sigma_code(sx)), float(sigma_code(sy)), float(sigma_code(sz)), 16384.f, -3277.f, 0.f};
  for (int k = 0; k < 6; ++k) cloud.extra.emplace_back(names[k], std::vector<float>{codes[k]});
  const fs::path file = dir.path() / "kf_000003.pcd";
  write_pcd(file, cloud);
  const LocalMap back = read_local_map(file);
  ASSERT_EQ(back.covariances.size(), 1u);
  const Eigen::Matrix3d& c = back.covariances[0];
  EXPECT_NEAR(c(0, 0), sx * sx, 2.2e-4 * sx * sx);
  EXPECT_NEAR(c(0, 1), 16384.0 / 32767 * sx * sy, 3e-4 * sx * sy);
  EXPECT_NEAR(c(0, 2), -3277.0 / 32767 * sx * sz, 3e-4 * sx * sz);
  EXPECT_EQ(c(1, 2), 0.0);
}

TEST(LocalMap, CodesCoverTheScaleAndClampOutsideIt) {
  EXPECT_EQ(sigma_code(kSigmaMin_m), 0);
  EXPECT_EQ(sigma_code(0.0), 0);
  EXPECT_EQ(sigma_code(std::nan("")), 0);
  EXPECT_EQ(sigma_code(kSigmaMax_m), 65535);
  EXPECT_EQ(sigma_code(1e3), 65535);
  EXPECT_NEAR(sigma_from_code(65535), kSigmaMax_m, 1e-9);
  for (double s : {2e-5, 1e-3, 0.02, 0.2, 5.0}) EXPECT_NEAR(sigma_from_code(sigma_code(s)) / s, 1.0, 1.1e-4) << s;
  EXPECT_EQ(correlation_code(1.0), 127);
  EXPECT_EQ(correlation_code(-1.5), -127);
  EXPECT_EQ(correlation_code(0.0), 0);
  EXPECT_NEAR(correlation_from_code(correlation_code(-0.3)), -0.3, 1.0 / 254);
}

TEST(LocalMap, ACloudWithoutCovariancesIsBadInput) {
  testing::TempDir dir;
  PointCloud cloud;
  cloud.xyz = {Eigen::Vector3f(1, 2, 3)};
  cloud.extra.emplace_back("cxx", std::vector<float>{1e-4f});  // one field of six
  const fs::path file = dir.path() / "kf_000002.pcd";
  write_pcd(file, cloud);
  try {
    read_local_map(file);
    ADD_FAILURE() << "expected InputError";
  } catch (const InputError& e) {
    const std::string message = e.what();
    EXPECT_NE(message.find(file.string()), std::string::npos) << message;
    EXPECT_NE(message.find("not a local map"), std::string::npos) << message;
  }
  std::vector<Eigen::Vector3d> points(2, Eigen::Vector3d(1, 0, 0));
  EXPECT_THROW(write_local_map(file, points, {Eigen::Matrix3d::Identity()}, LocalMapLayout::compact),
               std::invalid_argument);
}

}  // namespace
}  // namespace gs::io
