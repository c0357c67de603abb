// The QA report every stage writes as <stage>/qa.json (schema
// output_schema/qa.schema.json): inputs with sizes and hashes, effective
// config, wall and CPU time, peak RSS, counts, quality figures, warnings.
#pragma once

#include <filesystem>
#include <nlohmann/json.hpp>
#include <string>

namespace gs {

class Qa {
 public:
  explicit Qa(std::string stage);

  // A file (content hash) or folder (files, bytes, and a hash of its content
  // up to 256 MiB, of its listing past that) the stage read. `role` says what
  // it is ("session", "trajectory", ...).
  void input(const std::filesystem::path& path, const std::string& role);
  // An artifact the stage wrote, with its size.
  void output(const std::filesystem::path& path);
  void count(const std::string& key, double value);
  // Logged and kept in qa.json's warnings.
  void warn(const std::string& message);
  // Stage-specific figures (free-form object).
  nlohmann::json& quality() { return doc_["quality"]; }
  nlohmann::json& doc() { return doc_; }
  const nlohmann::json& doc() const { return doc_; }

 private:
  nlohmann::json doc_;
};

// Peak resident set size of this process so far [MiB].
double peak_rss_mib();
// CPU time of this process so far, all threads [s].
double cpu_seconds();

}  // namespace gs
