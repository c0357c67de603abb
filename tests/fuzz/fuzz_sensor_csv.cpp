// libFuzzer target: io::read_imu and io::read_wheel (the same bytes as both).
#include "io/session.hpp"
#include "tests/fuzz/fuzz_input.hpp"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const auto file = gs::fuzz::write_input(data, size, "sensor.csv");
  gs::fuzz::run([&] { gs::io::read_imu(file); });
  return gs::fuzz::run([&] { gs::io::read_wheel(file); });
}
