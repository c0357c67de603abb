// groundslam-odometry --session DIR --work DIR: scan-to-map point-to-plane ICP
// on the sensor-centric sliding map (paper §IV-B).
#include "pipeline/runtime.hpp"
#include "stages/odometry/odometry.hpp"

int main(int argc, char** argv) {
  using gs::odometry::OdometryConfig;
  return gs::run_stage<OdometryConfig>(
      argc, argv,
      {"odometry",
       "LiDAR odometry: scan-to-map point-to-plane ICP on the sensor-centric sliding map "
       "(WORK/odometry/trajectory.tum, edges.json with Censi covariances, scans.csv per-scan "
       "statistics and flags, scan_motion.csv the compensation used)"},
      [](const OdometryConfig& config, gs::StageContext& ctx) { gs::odometry::run(config, ctx); });
}
