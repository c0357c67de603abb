// groundslam-deskew --session DIR --work DIR: the IMU + wheel EKF motion that
// compensates each scan on read (paper §IV-A).
#include "pipeline/runtime.hpp"
#include "stages/deskew/deskew.hpp"

int main(int argc, char** argv) {
  using gs::deskew::DeskewConfig;
  return gs::run_stage<DeskewConfig>(
      argc, argv,
      {"deskew",
       "high-rate LiDAR motion from an IMU + wheel odometry EKF (WORK/deskew/motion.tum), which "
       "the later stages use to compensate each scan on read; deskew.json says which mode ran"},
      [](const DeskewConfig& config, gs::StageContext& ctx) { gs::deskew::run(config, ctx); });
}
