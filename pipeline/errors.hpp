// Error kinds of the stage contract. Each maps to one exit code (DESIGN.md):
// 0 done, 1 internal error, 2 usage or config error, 3 bad input data,
// 4 the result is unreliable (a stage's own check failed).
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

// The stage ran, but its own check says the result must not be used (the
// odometry lost track): exit 4. Its artifacts stay for inspection; its
// qa.json (the done-marker) is not written, so the chain stops there.
struct UnreliableError : std::runtime_error {
  using std::runtime_error::runtime_error;
};

constexpr int kExitOk = 0;
constexpr int kExitInternal = 1;
constexpr int kExitUsage = 2;
constexpr int kExitBadInput = 3;
constexpr int kExitUnreliable = 4;

}  // namespace gs
