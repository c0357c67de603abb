// libFuzzer target: io::read_session_meta (session.yaml).
#include "io/session.hpp"
#include "tests/fuzz/fuzz_input.hpp"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const auto file = gs::fuzz::write_input(data, size, "session.yaml");
  return gs::fuzz::run([&] { gs::io::read_session_meta(file); });
}
