// Helpers shared by the tests: temporary folders, running the stage
// binaries, validating JSON against output_schema/ with valijson.
#pragma once

#include <filesystem>
#include <nlohmann/json.hpp>
#include <string>

namespace gs::testing {

// A fresh folder under the system temp dir, removed at scope exit.
class TempDir {
 public:
  TempDir();
  ~TempDir();
  const std::filesystem::path& path() const { return path_; }
  std::filesystem::path operator/(const std::string& name) const { return path_ / name; }

 private:
  std::filesystem::path path_;
};

struct CommandResult {
  int exit_code = -1;
  std::string out;  // stdout and stderr, interleaved
};
// Runs a shell command, capturing its output.
CommandResult run(const std::string& command);

std::filesystem::path source_dir();               // the project root
std::filesystem::path bin(const std::string& stage);  // build/bin/groundslam-<stage>
// ../shared/data beside the project; empty when it is not there.
std::filesystem::path shared_data();

// Validates `doc` against output_schema/<schema_file>; returns "" when valid,
// the validator's errors otherwise.
std::string schema_errors(const nlohmann::json& doc, const std::string& schema_file);

}  // namespace gs::testing

// Skips the test with a message when ../shared/data is absent.
#define GS_REQUIRE_SHARED_DATA()                                                      \
  do {                                                                                \
    if (gs::testing::shared_data().empty())                                           \
      GTEST_SKIP() << "../shared/data is not beside the project (it is not part of " \
                      "the project); real-data test skipped";                        \
  } while (0)

namespace gs::testing {

// A small native session written by the tests: a spinning 16-beam LiDAR
// moving forward 0.3 m a scan through a closed box room (20 × 12 × 4 m with
// two pillars), exact geometry, no noise, per-point time but no motion
// distortion, ground truth included. Returns the session folder.
std::filesystem::path write_box_session(const std::filesystem::path& dir, int scans);

}  // namespace gs::testing
