// groundslam-info: what a recording holds, the first thing a user runs on a
// new recording. Reads every scan, so a corrupt file shows up here first.
#pragma once

#include <nlohmann/json.hpp>
#include <string>

#include "io/session.hpp"

namespace gs::info {

struct InfoConfig {
  double gap_factor = 1.5;  // an interval longer than this times the median is a gap
  int max_listed = 10;      // gaps and bad scans listed by name at most
  template <class V>
  void visit(V& v) {
    v("gap_factor", gap_factor, "an interval longer than this times the median is a gap");
    v("max_listed", max_listed, "gaps and bad scans listed by name at most");
  }
};

// The facts about a session as JSON (schema output_schema/info.schema.json).
// Bad scans are listed in "bad_scans", not thrown.
nlohmann::json describe(const io::Session& session, const InfoConfig& config);

// The same facts as lines a person reads.
std::string to_text(const nlohmann::json& facts);

}  // namespace gs::info
