// Per-point time conventions of spinning LiDARs, and stamps written as numbers.
#include <algorithm>
#include <cmath>
#include <cstdlib>

#include "pipeline/errors.hpp"
#include "pipeline/log.hpp"
#include "stages/import/import_detail.hpp"

namespace gs::import::detail {

double seconds_per_unit(const std::string& unit, bool is_float) {
  if (unit == "s") return 1.0;
  if (unit == "ms") return 1e-3;
  if (unit == "us") return 1e-6;
  if (unit == "ns") return 1e-9;
  return is_float ? 1.0 : 1e-9;  // auto
}

std::string find_time_field(const std::vector<std::string>& names, const std::string& configured) {
  const auto has = [&](const std::string& n) { return std::find(names.begin(), names.end(), n) != names.end(); };
  if (!configured.empty()) return has(configured) ? configured : "";
  // Velodyne, Ouster, Hesai (absolute float64), Livox (uint32 ns), others.
  for (const char* n : {"time", "t", "timestamp", "offset_time", "time_offset"})
    if (has(n)) return n;
  return "";
}

SweepTimes sweep_times(const std::vector<double>& value_s, double stamp_s,
                       const std::string& reference, double max_sweep_s, const std::string& where) {
  SweepTimes out;
  out.stamp_s = stamp_s;
  if (value_s.empty()) return out;
  const auto [lo, hi] = std::minmax_element(value_s.begin(), value_s.end());
  out.absolute = reference == "absolute" ||
                 (reference == "auto" && std::max(std::abs(*lo), std::abs(*hi)) > kAbsoluteTimeMin_s);
  const double origin = out.absolute ? stamp_s : 0.0;
  const double first = *lo - origin, last = *hi - origin;
  if (last - first > max_sweep_s)
    throw InputError(where, strf("per-point times span %.6g s, more than max_sweep_s = %g s: "
                                 "set import.time_unit (now read as %s)",
                                 last - first, max_sweep_s, out.absolute ? "clock times" : "offsets"));
  if (out.absolute && (first > max_sweep_s || first < -max_sweep_s))
    throw InputError(where, strf("per-point clock times start %.6g s from the scan's stamp: "
                                 "not the same clock (set import.time_reference)", first));
  // The stamp is the sweep start: move it back to the earliest point when
  // the driver stamped a later instant (negative offsets).
  out.shift_s = std::min(first, 0.0);
  out.stamp_s = stamp_s + out.shift_s;
  out.offset_s.resize(value_s.size());
  for (size_t k = 0; k < value_s.size(); ++k)
    out.offset_s[k] = float(value_s[k] - origin - out.shift_s);
  return out;
}

bool parse_stamp(const std::string& text, double& stamp_s) {
  if (text.empty()) return false;
  const size_t dot = text.find('.');
  const std::string integer = text.substr(0, dot);
  const bool all_digits = !integer.empty() && std::all_of(integer.begin(), integer.end(),
                                                          [](char c) { return c >= '0' && c <= '9'; });
  char* end = nullptr;
  if (all_digits && dot == std::string::npos && integer.size() >= 14) {
    // Nanoseconds: split so the integer stays exact.
    const long long ns = std::strtoll(text.c_str(), &end, 10);
    if (*end != '\0') return false;
    stamp_s = double(ns / 1000000000LL) + double(ns % 1000000000LL) * 1e-9;
    return true;
  }
  stamp_s = std::strtod(text.c_str(), &end);
  return *end == '\0' && std::isfinite(stamp_s);
}

double median_rate_hz(const std::vector<double>& stamps_s) {
  if (stamps_s.size() < 2) return 0.0;
  std::vector<double> dt;
  for (size_t i = 1; i < stamps_s.size(); ++i) dt.push_back(stamps_s[i] - stamps_s[i - 1]);
  std::nth_element(dt.begin(), dt.begin() + dt.size() / 2, dt.end());
  const double med = dt[dt.size() / 2];
  // Rounded to 1e-6 Hz: the stamps' own resolution, and no 9.999999999999858 in session.yaml.
  return med > 0 ? std::round(1e6 / med) * 1e-6 : 0.0;
}

}  // namespace gs::import::detail
