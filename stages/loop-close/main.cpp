// groundslam-loop-close: Ground-SLAM, floor-aware loop closure and the joint re-optimization.
#include "stages/loop-close/loop_close.hpp"

int main(int argc, char** argv) {
  using gs::loop_close::LoopCloseConfig;
  return gs::run_stage<LoopCloseConfig>(
      argc, argv,
      {"loop-close",
       "Ground-SLAM: same-floor loop candidates in the Ground-Odom estimate, verified by local-map "
       "ICP, joint re-optimization of odometry, ground and robust loop residuals (eq. 18)"},
      [](const LoopCloseConfig& config, gs::StageContext& ctx) { gs::loop_close::run(config, ctx); });
}
