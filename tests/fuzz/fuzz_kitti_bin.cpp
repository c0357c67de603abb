// libFuzzer target: io::read_kitti_bin (float32 x y z reflectance).
#include "io/pcd.hpp"
#include "tests/fuzz/fuzz_input.hpp"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const auto file = gs::fuzz::write_input(data, size, "000000.bin");
  return gs::fuzz::run([&] { gs::io::read_kitti_bin(file); });
}
