// The floors' flatness in the report (issue 18): each floor's thickness and
// bowl metric (assemble-map's quality.floors[]: ground_thickness_m,
// ground_bowl_m, bowl.near_m / far_m), and a sentence saying whether a bowl
// remains.
#pragma once

#include <map>
#include <optional>
#include <string>
#include <vector>

namespace gs::report {

struct FloorFlatness {
  std::optional<double> thickness_m;  // RMS of the ground about its plane
  std::optional<double> bowl_m;       // median residual beyond far_m of the path minus within near_m
  double near_m = 5.0, far_m = 20.0;
};

// One sentence (plain text): the floors whose |bowl| is above max_bowl_m and
// which way they bend, or that none is; the floors without a bowl metric.
// Empty when no floor has one.
std::string bowl_sentence(const std::map<int, FloorFlatness>& floors, double max_bowl_m);

// The colour range ±m that signed rasters (one value list each) share, so
// the floors compare by colour: the largest |2 %| or |98 %| percentile of
// any of them (a few outlying cells do not set it), at least 1 mm.
double shared_signed_range(const std::vector<std::vector<double>>& rasters);

}  // namespace gs::report
