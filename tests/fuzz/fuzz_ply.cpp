// libFuzzer target: io::read_ply (ascii, binary_little_endian).
#include "io/pcd.hpp"
#include "tests/fuzz/fuzz_input.hpp"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const auto file = gs::fuzz::write_input(data, size, "scan.ply");
  return gs::fuzz::run([&] { gs::io::read_ply(file); });
}
