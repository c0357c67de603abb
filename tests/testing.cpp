#include "tests/testing.hpp"

#include <unistd.h>

#include <array>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <random>
#include <stdexcept>
#include <valijson/adapters/nlohmann_json_adapter.hpp>
#include <valijson/schema.hpp>
#include <valijson/schema_parser.hpp>
#include <valijson/validator.hpp>

namespace gs::testing {
namespace fs = std::filesystem;

TempDir::TempDir() {
  std::random_device rd;
  path_ = fs::temp_directory_path() /
          ("groundslam-test-" + std::to_string(::getpid()) + "-" + std::to_string(rd()));
  fs::create_directories(path_);
}

TempDir::~TempDir() {
  std::error_code ec;
  if (!std::getenv("GROUNDSLAM_KEEP_TEST_DIRS")) fs::remove_all(path_, ec);
}

CommandResult run(const std::string& command) {
  CommandResult result;
  std::FILE* pipe = ::popen((command + " 2>&1").c_str(), "r");
  if (!pipe) throw std::runtime_error("popen failed: " + command);
  std::array<char, 4096> buf;
  size_t n;
  while ((n = std::fread(buf.data(), 1, buf.size(), pipe)) > 0) result.out.append(buf.data(), n);
  const int status = ::pclose(pipe);
  result.exit_code = WIFEXITED(status) ? WEXITSTATUS(status) : -1;
  return result;
}

fs::path source_dir() {
  if (const char* s = std::getenv("GROUNDSLAM_SOURCE")) return s;
  return fs::current_path();
}

fs::path bin(const std::string& stage) {
  const char* b = std::getenv("GROUNDSLAM_BIN");
  return fs::path(b ? b : "build/bin") / ("groundslam-" + stage);
}

fs::path shared_data() {
  const fs::path p = source_dir().parent_path() / "shared" / "data";
  return fs::is_directory(p) ? p : fs::path();
}

std::string schema_errors(const nlohmann::json& doc, const std::string& schema_file) {
  const fs::path path = source_dir() / "output_schema" / schema_file;
  std::ifstream in(path);
  if (!in) return "cannot open schema " + path.string();
  const nlohmann::json schema_doc = nlohmann::json::parse(in);
  valijson::Schema schema;
  valijson::SchemaParser parser;
  valijson::adapters::NlohmannJsonAdapter schema_adapter(schema_doc);
  parser.populateSchema(schema_adapter, schema);
  valijson::Validator validator;
  valijson::ValidationResults results;
  valijson::adapters::NlohmannJsonAdapter doc_adapter(doc);
  if (validator.validate(schema, doc_adapter, &results)) return "";
  std::string errors;
  valijson::ValidationResults::Error e;
  while (results.popError(e)) {
    std::string where;
    for (const auto& c : e.context) where += c;
    errors += where + ": " + e.description + "\n";
  }
  return errors;
}

}  // namespace gs::testing
