// groundslam-calibrate: the LiDAR's beam elevation offsets and range-bias law
// from the floors (issue 18; beyond the paper). With the final poses
// (loop-close, else optimize trajectory.tum) and the floor landmarks
// (keyframes_optimized.json) fixed, ground points of scans sampled over the
// whole session are the observations; their distance to the floor plane in
// the sensor frame is linear in the calibration:
//
//   r_i(θ) = n_sᵀ p_i − d_s − o_g + ρ_i (n_sᵀ ê_i) δ_b − (n_sᵀ u_i) (c1 x_i + c2 x_i²)
//
// with p_i the compensated point, u_i its unit ray and ê_i the unit vector of
// increasing elevation (both in the raw LiDAR frame, ≈ the stamp's: a sweep
// turns the sensor by a few degrees at most), ρ_i its range, x_i = α_i / 90°
// its incidence on the plane, δ_b its beam's elevation offset (io/
// lidar_calibration.hpp gives the model and its sign), and o_g a free offset
// per (scan, floor) with a free tilt: the planes and the poses' heights came
// from the same biased points and must not anchor the result. o_g is
// eliminated in closed form (Schur complement); one Gauss-Newton fit of every
// beam's δ_b and c1, c2 together (a tied fit, one δ for all, is its start),
// weighted by 1/σᵢ² (the range noise across the floor and a floor) and
// re-weighted by Tukey's biweight. Ground points: within the band of a floor
// plane below the sensor, nearer it than any ramp landmark, their neighbours
// on the beams ≥ 1° above and below on a level surface with them (not the
// feet of walls and cars). The offsets are reported in the least-spread gauge
// (δ_b + k tan|e_b| is a change of the sensor's height, which the floors do
// not see). σ: the largest of the least-squares covariance and sandwich
// covariances clustered by scan and by beam.
//
// Refuses (writes the identity calibration, warns, exits 0) when the floors
// do not observe the calibration: too few ground points, too few of them far
// (elevation errors grow with range; near ones cannot tell them from the
// bias), a narrow spread of incidences, or σ above the bounds.
//
// Beams: the scan's `ring` when present, else the nearest of session.yaml's
// nominal vertical angles, else one beam (only the common offset).
//
// Writes WORK/calibrate/calibration.json (io::LidarCalibration, the identity
// when disabled or refused) and qa.json (quality: the coefficients with σ).
#pragma once

#include <Eigen/Geometry>
#include <string>
#include <vector>

#include "io/lidar_calibration.hpp"
#include "pipeline/runtime.hpp"

namespace gs::calibrate {

struct CalibrateConfig {
  bool enabled = false;                  // off by default: its σ is 2-5× too small and most of the matrix is not measured with it (README)
  std::string take_file = "";            // a calibration taken as it is instead of estimated ("": estimate); make map PASSES=2's pass 2 takes pass 1's
  int max_scans = 300;                   // scans sampled evenly over the session at most
  int points_per_scan = 3000;            // ground points kept per scan at most (evenly over the firing order)
  double min_range_m = 1.0;              // points nearer are dropped (the vehicle), as assemble-map [m]
  double max_range_m = 60.0;             // points farther are dropped: grazing beyond, the floor's returns drop out [m]
  double band_m = 0.3;                   // ground points: within this of a floor plane (a 0.3° error at 60 m) [m]
  double loss_sigmas = 3.0;              // Tukey's cut: a residual beyond this many σ of its own weighs nothing
  double residual_floor_m = 0.005;       // σ floor of a residual: pose, deskew and plane errors the free offset and tilt leave (the range noise's share at grazing is ~1 mm) [m]
  double range_noise_m = 0.02;           // 1σ range noise (a spinning LiDAR's datasheet) [m]
  double max_slope_deg = 15.0;           // a floor point's neighbours on the beams above and below climb less than this (a ramp's 7°, not a wall) [deg]
  int iterations = 6;                    // re-weighted solves
  int min_beam_points = 200;             // a beam with fewer ground points keeps the common offset
  int min_beam_scans = 30;               // and in fewer scans: its σ, clustered by scan, needs some 30 clusters to mean anything
  double max_beam_sigma_deg = 0.03;      // a beam whose offset's σ exceeds this (the per-beam target) keeps the common offset [deg]
  int min_points = 5000;                 // ground points needed at all
  double far_range_m = 10.0;             // a 0.1° elevation error lifts the floor 1.7 cm here, the range noise [m]
  double min_far_share = 0.05;           // share of the ground points beyond far_range_m at least
  double min_incidence_span_deg = 15.0;  // the 5-95 % quantiles of the incidences at least this far apart [deg]
  double max_elevation_sigma_deg = 0.01; // σ of the common offset at most: a third of a 0.03° target [deg]
  double max_bias_sigma_m = 0.03;        // σ of the bias law at 80° at most: 20 % of a 0.16 m bias there [m]
  template <class V>
  void visit(V& v) {
    v("enabled", enabled, "estimate the calibration (false: write the identity without reading a scan; off by default, see stages/calibrate/README.md)");
    v("take_file", take_file,
      "a calibration.json taken as it is instead of estimated, whatever enabled says (\"\": as enabled says; make map PASSES=2's pass 2 takes pass 1's, on whose scans its odometry ran)");
    v("max_scans", max_scans, "scans sampled evenly over the session at most");
    v("points_per_scan", points_per_scan, "ground points kept per scan at most (evenly over the firing order)");
    v("min_range_m", min_range_m, "points nearer are dropped (the vehicle) [m]");
    v("max_range_m", max_range_m, "points farther are dropped (grazing returns drop out) [m]");
    v("band_m", band_m, "ground points: within this of a floor plane (a 0.3 deg error at 60 m) [m]");
    v("loss_sigmas", loss_sigmas, "Tukey biweight cut: a residual beyond this many of its own sigma weighs nothing");
    v("residual_floor_m", residual_floor_m, "sigma floor of a residual: pose, deskew and plane errors left by the free offset and tilt [m]");
    v("range_noise_m", range_noise_m, "1 sigma range noise (a spinning LiDAR's datasheet) [m]");
    v("max_slope_deg", max_slope_deg, "a floor point's neighbours on the beams above and below climb less than this (a ramp, not a wall) [deg]");
    v("iterations", iterations, "re-weighted least-squares solves");
    v("min_beam_points", min_beam_points, "a beam with fewer ground points keeps the common offset");
    v("min_beam_scans", min_beam_scans, "a beam seen in fewer scans keeps the common offset (its sigma is clustered by scan)");
    v("max_beam_sigma_deg", max_beam_sigma_deg, "a beam whose offset's sigma exceeds this keeps the common offset (the issue's per-beam target) [deg]");
    v("min_points", min_points, "ground points needed at all (else refused)");
    v("far_range_m", far_range_m, "a 0.1 deg elevation error lifts the floor 1.7 cm here, the range noise [m]");
    v("min_far_share", min_far_share, "share of ground points beyond far_range_m at least (else refused)");
    v("min_incidence_span_deg", min_incidence_span_deg, "5-95 % quantiles of the incidences at least this far apart (else refused) [deg]");
    v("max_elevation_sigma_deg", max_elevation_sigma_deg, "sigma of the common elevation offset at most (else refused): a third of 0.03 deg [deg]");
    v("max_bias_sigma_m", max_bias_sigma_m, "sigma of the range bias at 80 deg at most (else refused): 20 % of a 0.16 m bias there [m]");
  }
  void validate() const;
};

// One ground point: what its residual to the floor needs, exactly (the
// model above, without linearising in δ):
//   r(δ, c) = r0 + (ρ − β(x)) (n·u cos δ + n·ê sin δ) − ρ n·u,
//   x = acos|n·u cos δ + n·ê sin δ| / 90°   (the corrected ray's incidence).
struct GroundSample {
  int group = 0;           // (scan, floor) whose plane offset is free
  int scan = 0;            // the cluster of the sandwich covariance
  int beam = 0;
  double residual_m = 0;   // r0 = n_sᵀ p − d_s, the point as recorded
  double range_m = 0;      // ρ
  double n_dot_u = 0;      // n_s·u, the ray against the floor's normal
  double n_dot_up = 0;     // n_s·ê, ê the direction of increasing elevation
  double incidence_rad = 0;
  double elevation_rad = 0; // of the ray as recorded
  double x_m = 0, y_m = 0; // the point in the LiDAR frame: a tilt of the plane moves r by a x + b y
  double residual_at(double delta_rad, double c1, double c2) const;
};

// A floor plane in the world frame: n·p = offset.
struct FloorPlane {
  int floor = 0;
  Eigen::Vector3d normal_world = Eigen::Vector3d::UnitZ();
  double offset_m = 0.0;
};

// The ground points of one scan: `raw` as recorded (LiDAR frame), `scan` the
// same points compensated to the stamp, in the same order; `beam_of` gives
// each point's beam. Appends up to config.points_per_scan samples.
void sample_scan(const PointCloud& raw, const PointCloud& scan, const std::vector<int>& beam_of,
                 const Eigen::Isometry3d& T_world_lidar, const std::vector<FloorPlane>& floors, int scan_index,
                 const CalibrateConfig& config, std::vector<GroundSample>& out);

struct Estimate {
  bool refused = true;
  std::string reason;                      // why refused; empty otherwise
  int points = 0, scans = 0, groups = 0;
  double far_share = 0, incidence_p05_deg = 0, incidence_p95_deg = 0;
  std::vector<int> beam_points;            // ground points per beam
  std::vector<int> beam_scans;             // scans with ground points on the beam
  std::vector<bool> beam_observed;         // its offset estimated (else the common one)
  std::vector<double> offset_deg, offset_sigma_deg;  // δ_b and σ per beam (the common one where unobserved)
  double common_deg = 0, common_sigma_deg = 0;       // mean of the observed δ_b
  double c1_m = 0, c2_m = 0;
  Eigen::Matrix2d bias_cov = Eigen::Matrix2d::Zero();  // of (c1, c2) [m²]
  double rms_before_m = 0, rms_after_m = 0;            // weighted RMS of the residuals (offsets o_g removed)
  double bias_at_m(double incidence_deg) const;        // c1 x + c2 x²
  double bias_sigma_at_m(double incidence_deg) const;
};

// The weighted least squares over the samples (n_beams beams).
Estimate estimate(const std::vector<GroundSample>& samples, int n_beams, const CalibrateConfig& config);

void run(const CalibrateConfig& config, StageContext& ctx);

}  // namespace gs::calibrate
