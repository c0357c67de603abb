// Logging to stderr with levels, and a progress display: a bar on a terminal,
// plain periodic lines in a log file.
#pragma once

#include <chrono>
#include <cstddef>
#include <string>

namespace gs {

enum class LogLevel { debug = 0, info = 1, warn = 2, error = 3, quiet = 4 };

// printf-style formatting into a std::string.
std::string strf(const char* format, ...) __attribute__((format(printf, 1, 2)));

namespace log {
void set_level(LogLevel level);
LogLevel level();
// "debug" | "info" | "warn" | "error" | "quiet"; throws ConfigError otherwise.
LogLevel parse_level(const std::string& name);
void set_prefix(const std::string& stage);
void debug(const std::string& message);
void info(const std::string& message);
void warn(const std::string& message);
void error(const std::string& message);
}  // namespace log

// Progress of a loop of `total` steps. On a terminal it redraws one line at
// most 5 times a second; otherwise it logs a line every 10 % or 30 s. Silent
// below log level info. tick() is thread-safe.
class Progress {
 public:
  Progress(std::string label, size_t total);
  ~Progress();
  void tick(size_t steps = 1);
  void done();

 private:
  void draw(size_t now_done, bool final);
  std::string label_;
  size_t total_;
  size_t done_ = 0;
  bool tty_ = false, active_ = false, finished_ = false;
  int last_decile_ = -1;
  std::chrono::steady_clock::time_point start_, last_draw_;
};

}  // namespace gs
