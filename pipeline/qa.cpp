#include "pipeline/qa.hpp"

#include <sys/resource.h>
#include <xxhash.h>

#include <algorithm>
#include <vector>

#include "pipeline/files.hpp"
#include "pipeline/log.hpp"

namespace gs {
namespace fs = std::filesystem;

Qa::Qa(std::string stage) {
  doc_ = {{"schema", "groundslam.qa"},
          {"version", 1},
          {"stage", std::move(stage)},
          {"inputs", nlohmann::json::array()},
          {"outputs", nlohmann::json::array()},
          {"counts", nlohmann::json::object()},
          {"quality", nlohmann::json::object()},
          {"warnings", nlohmann::json::array()}};
}

void Qa::input(const fs::path& path, const std::string& role) {
  nlohmann::json entry = {{"role", role}, {"path", fs::absolute(path).lexically_normal().string()}};
  std::error_code ec;
  if (fs::is_directory(path, ec)) {
    std::vector<fs::path> files;
    uint64_t bytes = 0;
    for (const auto& e : fs::recursive_directory_iterator(path))
      if (e.is_regular_file()) {
        files.push_back(e.path());
        bytes += e.file_size();
      }
    std::sort(files.begin(), files.end());
    const bool by_content = bytes <= (uint64_t(256) << 20);
    std::string listing;
    for (const auto& f : files) {
      listing += fs::relative(f, path).string() + '\0' + std::to_string(fs::file_size(f)) + '\0';
      listing += by_content ? hash_file(f)
                            : std::to_string(fs::last_write_time(f).time_since_epoch().count());
      listing += '\n';
    }
    entry["kind"] = "folder";
    entry["files"] = files.size();
    entry["bytes"] = bytes;
    entry["hash"] = hash_bytes(listing.data(), listing.size());
    entry["hash_of"] = by_content ? "content" : "listing";
  } else {
    entry["kind"] = "file";
    entry["bytes"] = fs::file_size(path);
    entry["hash"] = hash_file(path);
    entry["hash_of"] = "content";
  }
  doc_["inputs"].push_back(entry);
}

void Qa::output(const fs::path& path) {
  std::error_code ec;
  const auto bytes = fs::file_size(path, ec);
  doc_["outputs"].push_back(
      {{"path", fs::absolute(path).lexically_normal().string()}, {"bytes", ec ? 0 : bytes}});
}

void Qa::count(const std::string& key, double value) { doc_["counts"][key] = value; }

void Qa::warn(const std::string& message) {
  log::warn(message);
  doc_["warnings"].push_back(message);
}

double peak_rss_mib() {
  rusage u{};
  getrusage(RUSAGE_SELF, &u);
  return double(u.ru_maxrss) / 1024.0;  // Linux reports KiB
}

double cpu_seconds() {
  rusage u{};
  getrusage(RUSAGE_SELF, &u);
  return double(u.ru_utime.tv_sec) + 1e-6 * u.ru_utime.tv_usec + double(u.ru_stime.tv_sec) +
         1e-6 * u.ru_stime.tv_usec;
}

}  // namespace gs
