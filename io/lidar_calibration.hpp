// The LiDAR's intrinsic calibration as groundslam-calibrate estimates it from
// the floors (WORK/calibrate/calibration.json, schema
// groundslam.lidar_calibration version 1, output_schema/calibration.schema.json),
// and its application to a raw scan (io::ScanReader applies it on read).
//
// Model (the sensor reports a point at range ρ along its nominal beam
// direction u(e_nominal, φ)):
//   true elevation  e = e_nominal + δ_b            (δ_b per beam b) [deg]
//   true range      r = ρ − β(α),  β(α) = c1·x + c2·x²,  x = α / 90°
// with α the incidence angle between the ray and the surface normal. The law
// is zero at normal incidence and grows with the footprint's elongation
// (Laconte et al. 2019); {x, x²} spans linear and quadratic laws and fits
// 1 − cos α to 2 % of its maximum over 45°..90°.
//
//   {"schema": "groundslam.lidar_calibration", "version": 1,
//    "identity": bool, "beams_from": "ring" | "nominal" | "single",
//    "beam_elevation_deg": [B] nominal elevations (beam assignment without ring),
//    "elevation_offset_deg": [B] δ_b, "bias_model": "incidence_poly2",
//    "bias_c1_m": c1, "bias_c2_m": c2}
#pragma once

#include <filesystem>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "pipeline/cloud.hpp"

namespace gs::io {

struct LidarCalibration {
  bool identity = true;                      // nothing to apply
  std::string beams_from = "ring";           // ring | nominal (nearest nominal elevation) | single (one beam)
  std::vector<double> beam_elevation_deg;    // nominal elevation of each beam [deg]
  std::vector<double> elevation_offset_deg;  // δ_b = true − reported elevation; points are raised by it [deg]
  double bias_c1_m = 0.0;                    // range bias law β(α) = c1·x + c2·x², x = α/90° [m]
  double bias_c2_m = 0.0;
  // β(α) [m] for an incidence angle α [rad] (clamped to 0..90°).
  double range_bias_m(double incidence_rad) const;
  // The beam of point i: its ring, else the nearest nominal elevation, else 0.
  int beam(const PointCloud& raw, size_t i) const;
};

LidarCalibration read_lidar_calibration(const std::filesystem::path& file);
nlohmann::json lidar_calibration_json(const LidarCalibration& c);
// The calibration the stages after groundslam-calibrate apply:
// WORK/calibrate/calibration.json when present, else the identity.
LidarCalibration work_calibration(const std::filesystem::path& work);

// Incidence angle [rad] of each point of a raw scan (LiDAR frame, as
// recorded), from the normal of its neighbours in the range image: the
// points ±k firings away on its beam and the nearest ones in azimuth on the
// beams above and below. NaN where the neighbourhood is missing or not planar
// (edges, a single beam).
std::vector<float> incidence_angles(const PointCloud& raw, const LidarCalibration& c);

// Applies the calibration to a raw scan in place: each point raised by δ_b
// and shortened by β(α) (not where α is unknown). Nothing when identity.
void apply_lidar_calibration(PointCloud& raw, const LidarCalibration& c);

}  // namespace gs::io
