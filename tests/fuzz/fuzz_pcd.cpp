// libFuzzer target: io::read_pcd (ascii, binary, binary_compressed).
#include "io/pcd.hpp"
#include "tests/fuzz/fuzz_input.hpp"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const auto file = gs::fuzz::write_input(data, size, "scan.pcd");
  return gs::fuzz::run([&] { gs::io::read_pcd(file); });
}
