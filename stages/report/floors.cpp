#include "stages/report/floors.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <vector>

namespace gs::report {

namespace {
std::string cm(double m) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.1f", 100.0 * m);
  return buf;
}
std::string metres(double m) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%g", m);
  return buf;
}
// "0", "0 and 1", "0, 1 and 2".
std::string listing(const std::vector<std::string>& items) {
  std::string s;
  for (size_t i = 0; i < items.size(); ++i)
    s += (i == 0 ? "" : i + 1 == items.size() ? " and " : ", ") + items[i];
  return s;
}
}  // namespace

std::string bowl_sentence(const std::map<int, FloorFlatness>& floors, double max_bowl_m) {
  std::vector<std::string> bent, figures, flat, missing;
  double near_m = 5.0, far_m = 20.0;
  for (const auto& [floor, f] : floors) {
    near_m = f.near_m, far_m = f.far_m;
    if (!f.bowl_m) {
      missing.push_back(std::to_string(floor));
    } else if (std::abs(*f.bowl_m) > max_bowl_m) {
      bent.push_back(std::to_string(floor));
      figures.push_back(cm(std::abs(*f.bowl_m)) + " cm " + (*f.bowl_m > 0 ? "above" : "below"));
    } else {
      flat.push_back(std::to_string(floor));
    }
  }
  if (bent.empty() && flat.empty()) return "";
  const std::string far = "beyond " + metres(far_m) + " m of the path", near = "within " + metres(near_m) + " m";
  std::string s;
  if (!bent.empty()) {
    s = std::string(bent.size() == 1 ? "A bowl remains on floor " : "A bowl remains on floors ") + listing(bent) +
        ": the ground " + far + " lies " + listing(figures) + " the ground " + near +
        (bent.size() > 1 ? ", respectively" : "") + " (above: the rim up, the paper's Fig. 1a; below: a dome), more than the ±" + cm(max_bowl_m) +
        " cm a flat floor keeps. ";
    if (!flat.empty()) s += (flat.size() == 1 ? "Floor " : "Floors ") + listing(flat) + " within it. ";
  } else {
    s = "No bowl remains: on every floor the ground " + far + " lies within ±" + cm(max_bowl_m) + " cm of the ground " +
        near + ". ";
  }
  if (!missing.empty())
    s += (missing.size() == 1 ? "Floor " : "Floors ") + listing(missing) + " without a bowl metric (no ground " + near +
         " or " + far + ").";
  while (!s.empty() && s.back() == ' ') s.pop_back();
  return s;
}

double shared_signed_range(const std::vector<std::vector<double>>& rasters) {
  auto percentile = [](std::vector<double> v, double p) {  // linear between order statistics
    std::sort(v.begin(), v.end());
    const double i = p * double(v.size() - 1);
    const size_t a = size_t(i), b = std::min(a + 1, v.size() - 1);
    return v[a] + (i - double(a)) * (v[b] - v[a]);
  };
  double m = 1e-3;
  for (const auto& v : rasters)
    if (!v.empty()) m = std::max({m, std::abs(percentile(v, 0.02)), std::abs(percentile(v, 0.98))});
  return m;
}

}  // namespace gs::report
