#include "pipeline/log.hpp"

#include <unistd.h>

#include <cstdarg>
#include <cstdio>
#include <ctime>
#include <mutex>

#include "pipeline/errors.hpp"

namespace gs {

std::string strf(const char* format, ...) {
  va_list args;
  va_start(args, format);
  va_list copy;
  va_copy(copy, args);
  const int n = std::vsnprintf(nullptr, 0, format, copy);
  va_end(copy);
  std::string s(n > 0 ? n : 0, '\0');
  if (n > 0) std::vsnprintf(s.data(), s.size() + 1, format, args);
  va_end(args);
  return s;
}

namespace {
LogLevel g_level = LogLevel::info;
std::string g_prefix = "groundslam";
std::mutex g_mutex;

void emit(LogLevel level, const char* tag, const std::string& message) {
  if (level < g_level) return;
  std::lock_guard<std::mutex> lock(g_mutex);
  std::time_t now = std::time(nullptr);
  char stamp[32];
  std::strftime(stamp, sizeof stamp, "%H:%M:%S", std::localtime(&now));
  std::fprintf(stderr, "[%s %s] %s%s\n", stamp, g_prefix.c_str(), tag, message.c_str());
}
}  // namespace

namespace log {
void set_level(LogLevel level) { g_level = level; }
LogLevel level() { return g_level; }
LogLevel parse_level(const std::string& name) {
  if (name == "debug") return LogLevel::debug;
  if (name == "info") return LogLevel::info;
  if (name == "warn") return LogLevel::warn;
  if (name == "error") return LogLevel::error;
  if (name == "quiet") return LogLevel::quiet;
  throw ConfigError("--log-level '" + name + "': expected debug, info, warn, error or quiet");
}
void set_prefix(const std::string& stage) { g_prefix = stage; }
void debug(const std::string& m) { emit(LogLevel::debug, "", m); }
void info(const std::string& m) { emit(LogLevel::info, "", m); }
void warn(const std::string& m) { emit(LogLevel::warn, "warning: ", m); }
void error(const std::string& m) { emit(LogLevel::error, "error: ", m); }
}  // namespace log

Progress::Progress(std::string label, size_t total)
    : label_(std::move(label)), total_(total), start_(std::chrono::steady_clock::now()) {
  tty_ = isatty(STDERR_FILENO) == 1;
  active_ = g_level <= LogLevel::info && total_ > 0;
  last_draw_ = start_;
}

Progress::~Progress() { done(); }

void Progress::tick(size_t steps) {
  if (!active_) return;
  std::lock_guard<std::mutex> lock(g_mutex);
  done_ += steps;
  draw(done_, false);
}

void Progress::done() {
  if (!active_ || finished_) return;
  std::lock_guard<std::mutex> lock(g_mutex);
  finished_ = true;
  draw(done_, true);
}

void Progress::draw(size_t now_done, bool final) {
  const auto now = std::chrono::steady_clock::now();
  const double elapsed = std::chrono::duration<double>(now - start_).count();
  const double since_draw = std::chrono::duration<double>(now - last_draw_).count();
  const double fraction = total_ ? double(now_done) / double(total_) : 1.0;
  if (tty_) {
    if (!final && since_draw < 0.2) return;
    last_draw_ = now;
    const int width = 30, filled = int(fraction * width + 0.5);
    std::fprintf(stderr, "\r%s [%s%s] %zu/%zu %.0f s%s", label_.c_str(),
                 std::string(filled, '#').c_str(), std::string(width - filled, ' ').c_str(),
                 now_done, total_, elapsed, final ? "\n" : "");
    std::fflush(stderr);
    return;
  }
  const int decile = int(fraction * 10);
  if (!final && decile == last_decile_ && since_draw < 30.0) return;
  if (final && decile == last_decile_ && now_done != total_) return;
  last_decile_ = decile;
  last_draw_ = now;
  std::fprintf(stderr, "%s: %zu/%zu (%.0f %%) %.1f s\n", label_.c_str(), now_done, total_,
               100.0 * fraction, elapsed);
}

}  // namespace gs
