// groundslam-keyframe-export: key-frames and their local maps by replaying the
// odometry's sliding map with its poses and covariances (no ICP).
#include "stages/keyframe-export/keyframe_export.hpp"

int main(int argc, char** argv) {
  using gs::keyframe_export::KeyframeExportConfig;
  return gs::run_stage<KeyframeExportConfig>(
      argc, argv,
      {"keyframe-export",
       "key-frames (distance, angle, time thresholds) and their local maps with per-point covariance, "
       "by replaying the odometry's sliding map (eqs. 5-6) with its poses (WORK/odometry/trajectory.tum) "
       "and covariances (WORK/odometry/edges.json); writes keyframes.json and kf_NNNNNN.pcd"},
      [](const KeyframeExportConfig& config, gs::StageContext& ctx) { gs::keyframe_export::run(config, ctx); });
}
