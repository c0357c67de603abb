// Shared by the fuzz targets: the readers take paths, so each input is
// written to one file of this process; a reader may throw only InputError
// (bad data) or ConfigError: anything else escapes and libFuzzer reports it.
#pragma once

#include <unistd.h>

#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <string>

#include "pipeline/errors.hpp"

namespace gs::fuzz {

// A folder of this process (removed by the OS's tmp cleaning, not by us:
// libFuzzer exits without running destructors).
inline const std::filesystem::path& scratch() {
  static const std::filesystem::path dir = [] {
    const char* base = std::getenv("TMPDIR");
    std::filesystem::path d = std::filesystem::path(base ? base : "/tmp") /
                              ("groundslam-fuzz." + std::to_string(::getpid()));
    std::filesystem::create_directories(d);
    return d;
  }();
  return dir;
}

inline std::filesystem::path write_input(const uint8_t* data, size_t size, const std::string& name) {
  const std::filesystem::path file = scratch() / name;
  std::FILE* f = std::fopen(file.c_str(), "wb");
  if (!f) std::abort();
  if (size && std::fwrite(data, 1, size, f) != size) std::abort();
  std::fclose(f);
  return file;
}

// FUZZ_PRINT_ERRORS=1 prints each InputError (to check that seeds are valid).
template <class F>
int run(F&& read) {
  static const bool print = std::getenv("FUZZ_PRINT_ERRORS") != nullptr;
  try {
    read();
  } catch (const InputError& e) {
    if (print) std::fprintf(stderr, "InputError: %s\n", e.what());
  } catch (const ConfigError& e) {
    if (print) std::fprintf(stderr, "ConfigError: %s\n", e.what());
  }
  return 0;
}

}  // namespace gs::fuzz
