// The deskew EKF's tilt priors checked against the LiDAR before associate
// levels the odometry with them and optimize puts them in its graph (issue
// 16; beyond the paper, like the priors). Two tests per key-frame k, each a
// chi-square test (2 dof, the tilt's two tangent axes) over the window of
// key-frames k ± tilt_check_window_keyframes / 2:
//
//   relative  the EKF's tilt change between the window's ends a, b against
//             the odometry's rotation between them:
//               r = R_abᵀ up_a − up_b,
//               S = [p]× Σ_ω,ab [p]×ᵀ + σ_a² P_a + σ_b² P_b   (p = R_abᵀ up_a),
//             Σ_ω,ab the rotation block of the edges' covariance composed
//             a → b; the EKF's σ at both ends as if independent (an upper
//             bound for a filter whose errors are correlated in time).
//   absolute  the EKF's up against the fitted normals n_j of level floors
//             (landmarks level under the odometry, spanning
//             floor_min_keyframes, so ramps never enter), as the window's
//             mean residual r̄ = mean_j (n_j − up_j) in each key-frame's
//             (x, y) tangent axes:
//               S = mean_j Σ_n,j / N  + σ_floor² I + mean_j σ_j² I,
//             the fits' own noise averaged over the N fits, the floors'
//             flatness / fit bias (σ_floor) and the EKF's error not (both
//             correlated over a window).
//
// d² = rᵀ S⁻¹ r ≤ χ²₂(p): the prior passes. Otherwise the σ of the prior's
// own terms (σ_a, σ_b, σ_j) is scaled by the smallest k ≤ max_inflation that
// makes it pass: the prior enters with σ·k (inflated); no such k: dropped.
// The worse of the two tests decides.
//
// The run's test of the EKF's claimed σ: an offset constant over the run
// passes every relative window by construction, and one of 3–4 claimed σ
// passes each absolute window too (1° against 0.27° claimed and 0.2° of
// floor: d² ≈ 9 < χ²₂(0.999) = 13.8), yet a filter that far off at every
// floor is not what it claims. The absolute statistic of M disjoint blocks
// of key-frames (the window's width each, no key-frame shared) adds up to
//   D = Σ_m d²_m ~ χ²_2M   when the claimed σ is right.
// D ≤ χ²_2M(p): the claim holds (p = tilt_check_run_probability, 0.99: one
// test per run, no many-test margin). Otherwise the EKF is not trusted: the sum
// cannot tell a σ claimed too small from an error the blocks share (an
// offset, a bias), and the graph, taking each key-frame's prior as
// independent, follows a shared error whatever σ scale the priors get
// (measured: small16-moving-consumer's priors at 2× σ still cost Ground-Odom
// 0.021 → 0.078 m). Not trusted either when more than max_dropped_share of
// the priors are dropped (of those the level floors tested, when any were).
// Not trusted: every prior is dropped, and the graph is the paper's graph.
//
// The error the priors share (tilt_check_shared_offset). A trusted EKF's
// error can still be one the key-frames share: the graph takes N priors as
// independent, so a common error of σ enters as if it were σ/√N. The
// residual r = n_j − up_j averaged over every level-floor fit of the run
// measures it (the fits' own noise, 0.2–0.5° per fit, averages down; their
// common bias from the sensor's errors does not, so it is an upper bound):
//   offset = |mean_j r_j|,  shared σ = √max(0, offset² − tilt_sigma_deg²),
// added in quadrature to every prior's σ (tilt_sigma_deg already covers an
// offset up to its size). demo32-consumer-offset (a consumer IMU whose
// clock is 20 ms off): the EKF is 0.22° off per axis while it claims 0.16°
// and passes every test; offset 0.31°, shared σ 0.29°: Ground-Odom 0.061 →
// 0.027 m, Ground-SLAM 0.044 → 0.023 (its odometry 0.040). The other IMU
// cases of the matrix that pass the test: offsets 0.03–0.15° (the fits'
// bias included), shared σ 0–0.11°, their figures within 0.006 m / 0.006°.
#pragma once

#include <Eigen/Core>
#include <vector>

#include "io/keyframes.hpp"
#include "io/tilt_check.hpp"
#include "pipeline/pose_graph.hpp"
#include "stages/associate/associate.hpp"

namespace gs::associate {

// A ground fit of a level floor: its normal in the key-frame's LiDAR frame
// (either orientation) and the normal's covariance.
struct LevelFit {
  int keyframe = 0;
  Eigen::Vector3d normal_kf = Eigen::Vector3d::UnitZ();
  Eigen::Matrix3d cov_normal = Eigen::Matrix3d::Zero();
};

// The fits of the landmarks that are level (normal within
// level_max_angle_deg of up under the poses `a` was placed with) and span
// floor_min_keyframes or more: the floor candidates, never ramps.
std::vector<LevelFit> level_fits(const Association& a, const AssociateConfig& config);

// The verdict on every prior (pose_graph::TiltObservation::sigma_rad as it
// would enter the graph). `keyframes`: the odometry's poses and edges.
io::TiltCheck check_tilts(const io::Keyframes& keyframes, const std::vector<pose_graph::TiltObservation>& priors,
                          const std::vector<LevelFit>& fits, const AssociateConfig& config);

}  // namespace gs::associate
