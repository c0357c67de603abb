// Integers read from JSON artifacts, range-checked before they become an
// int or an index: nlohmann's get<int>() of 1e20 or 3e9 is a float-to-int
// conversion out of range (undefined behaviour), of 2.5 a silent truncation.
// Shared by io/ and pipeline/ readers (io/json_artifact.hpp includes it).
#pragma once

#include <climits>
#include <cmath>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "pipeline/errors.hpp"

namespace gs {

// `value` as an int in [lo, hi]: InputError naming `file` and `field` when it
// is not a number, not integral, or out of range. Integral floats (3.0) pass.
inline int json_int(const nlohmann::json& value, const std::filesystem::path& file,
                    const std::string& field, long long lo = INT_MIN, long long hi = INT_MAX) {
  const std::string range = " (expected an integer in " + std::to_string(lo) + ".." + std::to_string(hi) + ")";
  long long v = 0;
  if (value.is_number_integer() && value.is_number_unsigned()) {
    const auto u = value.get<unsigned long long>();
    if (u > static_cast<unsigned long long>(hi))
      throw InputError(file, field + " is " + std::to_string(u) + range);
    v = static_cast<long long>(u);
  } else if (value.is_number_integer()) {
    v = value.get<long long>();
  } else if (value.is_number_float()) {
    const double d = value.get<double>();
    if (!(d >= double(lo) && d <= double(hi) && d == std::floor(d)))
      throw InputError(file, field + " is " + value.dump() + range);
    v = static_cast<long long>(d);
  } else {
    throw InputError(file, field + " is " + (value.is_null() ? std::string("null") : value.dump().substr(0, 40)) + range);
  }
  if (v < lo || v > hi) throw InputError(file, field + " is " + std::to_string(v) + range);
  return static_cast<int>(v);
}

// obj[key] as above; InputError also when obj is not an object or lacks key.
inline int json_int(const nlohmann::json& obj, const char* key, const std::filesystem::path& file,
                    const std::string& where, long long lo = INT_MIN, long long hi = INT_MAX) {
  const std::string field = (where.empty() ? "" : where + ": ") + "\"" + key + "\"";
  if (!obj.is_object() || !obj.contains(key)) throw InputError(file, field + " is missing");
  return json_int(obj[key], file, field, lo, hi);
}

// An array of such integers (key-frame or landmark ids).
inline std::vector<int> json_ints(const nlohmann::json& array, const std::filesystem::path& file,
                                  const std::string& field, long long lo = INT_MIN, long long hi = INT_MAX) {
  if (!array.is_array()) throw InputError(file, field + " is not an array");
  std::vector<int> out;
  out.reserve(array.size());
  for (size_t i = 0; i < array.size(); ++i)
    out.push_back(json_int(array[i], file, field + "[" + std::to_string(i) + "]", lo, hi));
  return out;
}

}  // namespace gs
