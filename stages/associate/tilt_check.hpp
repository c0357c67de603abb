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
// Not trusted: every prior is dropped, and the graph is the paper's eq. (19)
// graph.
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
