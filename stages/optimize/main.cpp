// groundslam-optimize: Ground-Odom, the key-frame pose graph with ground planes (eqs. 18-22).
#include "stages/optimize/optimize.hpp"

int main(int argc, char** argv) {
  using gs::optimize::OptimizeConfig;
  return gs::run_stage<OptimizeConfig>(
      argc, argv,
      {"optimize",
       "Ground-Odom: Levenberg-Marquardt over the key-frame poses and ground landmarks, "
       "odometry edges + SE3-plane factors of eq. (19), eq. (18) as the cost"},
      [](const OptimizeConfig& config, gs::StageContext& ctx) { gs::optimize::run(config, ctx); });
}
