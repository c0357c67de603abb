// libFuzzer target: ROS 1 bags through the importer's open and describe
// path (the records' check, then Debian's rosbag_storage).
#include "stages/import/import.hpp"
#include "tests/fuzz/fuzz_input.hpp"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const auto file = gs::fuzz::write_input(data, size, "input.bag");
  return gs::fuzz::run([&] { gs::import::describe_bag(file); });
}
