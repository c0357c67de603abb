// Error kinds of the stage contract. Each maps to one exit code (DESIGN.md):
// 0 done, 1 internal error, 2 usage or config error, 3 bad input data.
#pragma once

#include <filesystem>
#include <stdexcept>
#include <string>

namespace gs {

// A user's or recording's data is wrong: exit 3. The message names the file,
// the record and what is wrong.
struct InputError : std::runtime_error {
  InputError(const std::filesystem::path& file, const std::string& what)
      : std::runtime_error(file.string() + ": " + what) {}
  explicit InputError(const std::string& what) : std::runtime_error(what) {}
};

// A command line or configuration is wrong: exit 2.
struct ConfigError : std::runtime_error {
  using std::runtime_error::runtime_error;
};

constexpr int kExitOk = 0;
constexpr int kExitInternal = 1;
constexpr int kExitUsage = 2;
constexpr int kExitBadInput = 3;

}  // namespace gs
