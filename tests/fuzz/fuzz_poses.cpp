// libFuzzer target: io::read_tum and io::read_kitti_poses (the same bytes as both).
#include "io/trajectory.hpp"
#include "tests/fuzz/fuzz_input.hpp"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const auto file = gs::fuzz::write_input(data, size, "poses.txt");
  gs::fuzz::run([&] { gs::io::read_tum(file); });
  return gs::fuzz::run([&] { gs::io::read_kitti_poses(file); });
}
