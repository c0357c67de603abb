// groundslam-calibrate: the LiDAR's beam elevation offsets and range-bias law from the floors.
#include "stages/calibrate/calibrate.hpp"

int main(int argc, char** argv) {
  using gs::calibrate::CalibrateConfig;
  return gs::run_stage<CalibrateConfig>(
      argc, argv,
      {"calibrate",
       "the LiDAR's per-beam elevation offsets and incidence range-bias law, by linear least squares over "
       "ground points to the floor landmarks with the final poses fixed (WORK/calibrate/calibration.json)"},
      [](const CalibrateConfig& config, gs::StageContext& ctx) { gs::calibrate::run(config, ctx); });
}
