// The page's sections on the assembled map: the floors' rasters (ground
// residual, side views, each floor from above) with their thickness and bowl,
// and the loop candidates drawn over the map's top view.
#include <algorithm>
#include <array>
#include <cmath>
#include <map>
#include <optional>

#include "pipeline/files.hpp"
#include "stages/report/builder.hpp"
#include "stages/report/floors.hpp"
#include "stages/report/html.hpp"

namespace gs::report::internal {

namespace {

// The first of `keys` present as a number in the object.
std::optional<double> first_number(const json& obj, const std::vector<std::string>& keys) {
  if (!obj.is_object()) return std::nullopt;
  for (const auto& k : keys) {
    const auto it = obj.find(k);
    if (it != obj.end() && it->is_number()) return it->get<double>();
  }
  return std::nullopt;
}

// Parses one raster (format in report.hpp); "" or what is wrong.
std::string parse_raster(const json& j, Raster& r) {
  if (!j.is_object()) return "not an object";
  for (const char* k : {"width", "height", "x0", "y0", "cell_m"})
    if (!j.contains(k) || !j[k].is_number()) return std::string("no number '") + k + "'";
  r.width = j["width"].get<int>();
  r.height = j["height"].get<int>();
  r.x0 = j["x0"].get<double>();
  r.y0 = j["y0"].get<double>();
  r.cell = j["cell_m"].get<double>();
  if (r.width <= 0 || r.height <= 0 || !(r.cell > 0)) return "width, height and cell_m must be positive";
  const auto it = j.find("values");
  if (it == j.end() || !it->is_array()) return "no 'values' array";
  if (it->size() != size_t(r.width) * size_t(r.height))
    return "'values' holds " + std::to_string(it->size()) + " cells, width × height is " +
           std::to_string(size_t(r.width) * size_t(r.height));
  r.values.clear();
  for (const auto& v : *it) {
    if (v.is_null()) r.values.push_back(std::nullopt);
    else if (v.is_number() && std::isfinite(v.get<double>())) r.values.push_back(v.get<double>());
    else return "a value that is neither a number nor null";
  }
  return "";
}

}  // namespace

std::string Builder::rasters_sections(std::string& side_view) {
  // Rasters from assemble-map's site and per-floor QA, in that order.
  struct Named {
    std::string name, kind, unit, origin;
    std::vector<std::string> axes;
    std::optional<int> floor;
    json raw;
  };
  std::vector<Named> rasters;
  std::map<int, double> thickness;  // quality.floors[].thickness_m
  std::map<int, FloorFlatness> flatness;  // quality.floors[].ground_bowl_m (issue 18)
  bool assembled = false;
  for (const auto& s : stages_) {
    if (s.stage != "assemble-map" || s.doc.is_null()) continue;
    assembled = true;
    const json q = s.doc.value("quality", json::object());
    const json list = q.value("rasters", json());
    auto add = [&](const std::string& key, const json& r) {
      Named n;
      n.name = r.is_object() ? r.value("name", key) : key;
      n.kind = r.is_object() ? r.value("kind", std::string()) : "";
      n.unit = r.is_object() ? r.value("unit", std::string("m")) : "m";
      if (r.is_object() && r.contains("floor") && r["floor"].is_number_integer()) n.floor = r["floor"].get<int>();
      else if (s.floor) n.floor = s.floor;
      if (r.is_object() && r.contains("axes") && r["axes"].is_array())
        for (const auto& a : r["axes"])
          if (a.is_string()) n.axes.push_back(a.get<std::string>());
      n.origin = rel(s.file.string());
      n.raw = r;
      for (const auto& e : rasters)
        if (e.name == n.name && e.floor == n.floor) return;  // the site QA may repeat a floor's raster
      // The site's top view (heights) is the map the loops are drawn on.
      if (n.kind == "top_view" && (!n.floor || !map_top_)) {
        Raster top;
        if (parse_raster(r, top).empty()) map_top_ = std::move(top), map_top_unit_ = n.unit;
      }
      rasters.push_back(std::move(n));
    };
    if (list.is_array())
      for (size_t i = 0; i < list.size(); ++i) add("raster " + std::to_string(i), list[i]);
    else if (list.is_object())
      for (auto it = list.begin(); it != list.end(); ++it) add(it.key(), it.value());
    const json floors = q.value("floors", json::array());
    if (floors.is_array())
      for (const auto& f : floors) {
        const int id = f.contains("floor") && f["floor"].is_number_integer() ? f["floor"].get<int>() : s.floor.value_or(0);
        if (const auto t = first_number(f, {"thickness_m", "ground_thickness_m"})) thickness[id] = *t;
        if (!f.is_object() || !f.contains("bowl")) continue;
        FloorFlatness& b = flatness[id];
        b.bowl_m = first_number(f, {"ground_bowl_m"});
        const json detail = f["bowl"].is_object() ? f["bowl"] : json::object();
        b.near_m = first_number(detail, {"near_m"}).value_or(b.near_m);
        b.far_m = first_number(detail, {"far_m"}).value_or(b.far_m);
      }
  }

  // signed: distances to a plane, white on it; heights: a top view coloured
  // by z; counts: a side view's points per cell on a log scale, so a few
  // dense cells (walls seen edge-on) do not leave the rest black.
  enum class Style { signed_distance, heights, counts };
  // Signed rasters share one colour scale across floors (±m: the largest |2 %| or |98 %| of any).
  auto signed_range = [&](const std::string& kind) {
    std::vector<std::vector<double>> values;
    for (const auto& n : rasters) {
      Raster r;
      if (n.kind != kind || !parse_raster(n.raw, r).empty()) continue;
      values.emplace_back();
      for (const auto& c : r.values)
        if (c) values.back().push_back(*c);
    }
    return shared_signed_range(values);
  };
  auto render = [&](const std::string& kind, Style style, std::string& body) {
    std::string errors;
    body += "<div class=\"figs\">";
    const double signed_m = style == Style::signed_distance ? signed_range(kind) : 0.0;
    for (const auto& n : rasters) {
      if (n.kind != kind) continue;
      if (style == Style::heights && !n.floor) continue;  // the site's is drawn under the loops
      Raster r;
      const std::string error = parse_raster(n.raw, r);
      if (!error.empty()) {
        errors += "<p class=\"flag\">" + escape(n.origin + ": raster '" + n.name + "': " + error) + "</p>\n";
        qa_.warn(n.origin + ": raster '" + n.name + "': " + error);
        continue;
      }
      const bool log_scale = style == Style::counts && n.unit == "points";
      if (log_scale)
        for (auto& c : r.values)
          if (c) *c = std::log10(1.0 + std::max(0.0, *c));
      std::vector<double> v;
      for (const auto& c : r.values)
        if (c) v.push_back(*c);
      double lo = percentile(v, 0.02), hi = percentile(v, 0.98);
      if (log_scale) lo = 0.0, hi = v.empty() ? 1.0 : *std::max_element(v.begin(), v.end());
      if (style == Style::signed_distance) {  // symmetric about zero, so white is on the plane
        lo = -signed_m, hi = signed_m;
        if (n.floor && !thickness.count(*n.floor) && v.size() >= 2)
          thickness[*n.floor] = percentile(v, 0.95) - percentile(v, 0.05);
      }
      const bool from_above = style != Style::counts;
      const std::string xl = n.axes.size() > 0 ? n.axes[0] : "x [m]";
      const std::string yl = n.axes.size() > 1 ? n.axes[1] : from_above ? "y [m]" : "z [m]";
      Plot p(xl, yl, 600, 480);
      p.equal_aspect();
      p.fit_height();
      // A bare unit names its quantity on the colour bar.
      const std::string bar = style == Style::signed_distance && n.unit == "m" ? "distance to the floor plane [m]"
                              : style == Style::heights && n.unit == "m"       ? "height z [m]"
                              : log_scale                                      ? "log10(1 + points per cell)"
                                                                               : n.unit;
      p.raster(r, style == Style::signed_distance ? ColourMap::diverging : ColourMap::viridis, lo, hi, bar);
      const bool named_floor = lower(n.name).find("floor") != std::string::npos;
      body += figure_html(p.svg(), n.name +
                                       (n.floor && !named_floor ? " (floor " + std::to_string(*n.floor) + ")" : "") +
                                       " — " + std::to_string(r.width) + " × " +
                                       std::to_string(r.height) + " cells of " + num(r.cell, 2) +
                                       " m, from " + n.origin + "; grey: no data.");
      ++plots_;
    }
    body += "</div>\n" + errors;
  };
  auto count = [&](const std::string& kind) {
    return std::count_if(rasters.begin(), rasters.end(), [&](const Named& n) { return n.kind == kind; });
  };

  std::string ground;
  if (!assembled) {
    ground = note("The map hasn't been assembled: WORK/assemble-map/qa.json is absent.");
    sections_["ground_residual"] = "skipped: assemble-map hasn't run";
  } else if (!count("ground_residual")) {
    ground = note("assemble-map's qa.json holds no quality.rasters of kind ground_residual.");
    sections_["ground_residual"] = "skipped: no ground_residual raster";
  } else {
    ground += "<p>Distance of the ground points to their floor plane, seen from above (the "
              "paper's Fig. 1): a bowl shows as a ring of one colour around another; a flat "
              "floor is white. One colour scale for every floor: ±" +
              num(signed_range("ground_residual"), 3) + " m.</p>\n";
    const std::string bowl = bowl_sentence(flatness, config_.max_bowl_m);
    if (!bowl.empty()) ground += "<p>" + escape(bowl) + "</p>\n";
    render("ground_residual", Style::signed_distance, ground);
    sections_["ground_residual"] = "shown";
  }
  // Floor thickness: the figure behind "floors with thick ground".
  if (!thickness.empty()) {
    std::vector<std::vector<Cell>> rows;
    const bool with_bowl = !flatness.empty();
    for (const auto& [floor, t] : thickness) {
      const bool thick = t > config_.max_floor_thickness_m;
      rows.push_back({std::to_string(floor), Cell(num(t, 3), thick ? "bad" : "")});
      if (with_bowl) {
        const auto it = flatness.find(floor);
        const std::optional<double> b = it == flatness.end() ? std::nullopt : it->second.bowl_m;
        rows.back().push_back(Cell(b ? num(*b, 3) : "–", b && std::abs(*b) > config_.max_bowl_m ? "bad" : ""));
      }
      if (thick)
        flag("assemble-map", "floor " + std::to_string(floor) + ": ground " + num(t, 3) +
                                 " m thick, above " + num(config_.max_floor_thickness_m, 3) + " m");
    }
    std::vector<std::string> head = {"floor", "ground thickness [m]"};
    if (with_bowl) {
      const FloorFlatness& f = flatness.begin()->second;
      head.push_back("bowl [m] (median residual beyond " + num(f.far_m, 0) + " m of the path − within " +
                     num(f.near_m, 0) + " m)");
    }
    ground += table(head, rows);
  }

  if (!assembled) {
    side_view = note("The map hasn't been assembled: WORK/assemble-map/qa.json is absent.");
    sections_["side_view"] = "skipped: assemble-map hasn't run";
  } else if (!count("side_view")) {
    side_view = note("assemble-map's qa.json holds no quality.rasters of kind side_view.");
    sections_["side_view"] = "skipped: no side_view raster";
  } else {
    side_view = "<p>The floors seen from the side (the paper's Fig. 10): parallel, separate "
                "bands mean the floors are consistent.</p>\n";
    render("side_view", Style::counts, side_view);
    sections_["side_view"] = "shown";
  }
  // Each floor's map from above, coloured by height: the map without a viewer.
  if (assembled && std::any_of(rasters.begin(), rasters.end(),
                               [](const Named& n) { return n.kind == "top_view" && n.floor; })) {
    side_view += "<h3>Each floor's map from above</h3>\n<p>The assembled floor maps seen from above, "
                 "coloured by height: ramps show as gradients, clutter above the floor as bright cells.</p>\n";
    render("top_view", Style::heights, side_view);
  }
  return ground;
}

std::string Builder::loops_section() {
  const std::string title = "Loops";
  const fs::path loops_file = work_ / "loop-close" / "loops.json";
  // The key-frames where the map puts them: loop-close's result, else the odometry's.
  fs::path kf_file = work_ / "loop-close" / "keyframes_optimized.json";
  if (!fs::exists(kf_file)) kf_file = work_ / "keyframe-export" / "keyframes.json";
  if (!fs::exists(loops_file)) {
    sections_["loops"] = "skipped: no loops.json";
    return section("loops", title,
                   note("Loop closure hasn't run: WORK/loop-close/loops.json is absent."));
  }
  json loops, kfs;
  try {
    loops = json::parse(read_file(loops_file));
    input(loops_file, "loops");
  } catch (const std::exception& e) {
    sections_["loops"] = "skipped: unreadable loops.json";
    qa_.warn(rel(loops_file.string()) + ": " + e.what());
    return section("loops", title,
                   "<p class=\"flag\">" + escape(rel(loops_file.string()) + ": " + e.what()) + "</p>");
  }
  // loop-close writes {"candidates": [...]}; {"loops": [...]} and a bare array are read too.
  if (loops.is_object()) loops = loops.contains("candidates") ? loops["candidates"] : loops.value("loops", json::array());
  if (!loops.is_array()) loops = json::array();

  // Key-frame positions.
  std::map<long long, Eigen::Vector3d> position;
  std::vector<Eigen::Vector3d> path;
  std::string o;
  if (!fs::exists(kf_file)) {
    o += note("No key-frames (WORK/loop-close/keyframes_optimized.json, "
              "WORK/keyframe-export/keyframes.json): the loops are listed, not drawn.");
  } else {
    try {
      kfs = json::parse(read_file(kf_file));
      input(kf_file, "keyframes");
      const json list = kfs.is_object() ? kfs.value("keyframes", json::array()) : kfs;
      for (const auto& k : list) {
        if (!k.is_object() || !k.contains("T_world_kf") || !k["T_world_kf"].is_array() ||
            k["T_world_kf"].size() != 7 || !k["T_world_kf"][0].is_number())
          continue;
        const auto& T = k["T_world_kf"];
        const Eigen::Vector3d p(T[0].get<double>(), T[1].get<double>(), T[2].get<double>());
        position[k.value("id", (long long)path.size())] = p;
        path.push_back(p);
      }
    } catch (const std::exception& e) {
      o += "<p class=\"flag\">" + escape(rel(kf_file.string()) + ": " + e.what()) + "</p>\n";
    }
  }

  std::vector<std::array<double, 4>> accepted, rejected;
  std::vector<std::vector<Cell>> rows;
  size_t n_rejected = 0;
  for (const auto& l : loops) {
    if (!l.is_object()) continue;
    const long long a = l.value("from_kf", -1LL), b = l.value("to_kf", -1LL);
    const bool ok = l.value("accepted", false);
    n_rejected += !ok;
    if (position.count(a) && position.count(b)) {
      const auto &pa = position[a], &pb = position[b];
      (ok ? accepted : rejected).push_back({pa.x(), pa.y(), pb.x(), pb.y()});
    }
    if (rows.size() < 200)
      rows.push_back({std::to_string(a), std::to_string(b),
                      Cell(ok ? "accepted" : "rejected", ok ? "good" : "warn"),
                      l.value("reason", std::string())});
  }
  o += "<p>" + escape(std::to_string(loops.size()) + " loop candidates: " +
                      std::to_string(loops.size() - n_rejected) + " accepted, " +
                      std::to_string(n_rejected) + " rejected.") + "</p>\n";
  if (!loops.empty()) {
    const double share = double(n_rejected) / double(loops.size());
    if (share > config_.max_rejected_loop_share)
      flag("loop-close", std::to_string(n_rejected) + " of " + std::to_string(loops.size()) +
                             " loop candidates rejected (" + num(100 * share, 0) + " %, above " +
                             num(100 * config_.max_rejected_loop_share, 0) + " %)");
  }
  if (!path.empty()) {
    Plot p("x [m]", "y [m]", 900, 640);
    p.equal_aspect();
    p.fit_height();
    if (map_top_) {
      std::vector<double> v;
      for (const auto& c : map_top_->values)
        if (c) v.push_back(*c);
      p.raster(*map_top_, ColourMap::grey, percentile(v, 0.02), percentile(v, 0.98),
               "map top view: " + (map_top_unit_ == "m" ? std::string("height [m]") : map_top_unit_));
    }
    std::vector<double> x, y;
    for (const auto& q : path) x.push_back(q.x()), y.push_back(q.y());
    p.line(x, y, "#60a5fa", "key-frame path", false, 1.0);
    // A loop joins nearby places: its ends are marked, so a short one still shows on a big map.
    auto ends = [&](const std::vector<std::array<double, 4>>& segs, const std::string& colour, double radius) {
      std::vector<double> ex, ey;
      for (const auto& e : segs) ex.insert(ex.end(), {e[0], e[2]}), ey.insert(ey.end(), {e[1], e[3]});
      p.scatter(ex, ey, colour, "", radius);
    };
    if (!rejected.empty()) {
      p.segments(rejected, "#dc2626", "rejected (" + std::to_string(rejected.size()) + ")", true, 1.8);
      ends(rejected, "#dc2626", 2.5);
    }
    if (!accepted.empty()) {
      p.segments(accepted, "#15803d", "accepted (" + std::to_string(accepted.size()) + ")", false, 2.6);
      ends(accepted, "#15803d", 3.5);
    }
    o += "<div class=\"figs\">" +
         figure_html(p.svg(), "Loop candidates between key-frames (positions from " + rel(kf_file.string()) +
                                  (map_top_ ? ") over the assembled map seen from above" : ")") +
                                  ": accepted in green, rejected dashed red.") +
         "</div>\n";
    ++plots_;
  }
  if (!rows.empty()) {
    o += "<details><summary>" + escape("loop candidates (" + std::to_string(loops.size()) + ")") +
         "</summary>";
    o += table({"from key-frame", "to key-frame", "decision", "reason"}, rows);
    if (loops.size() > rows.size()) o += note("The first " + std::to_string(rows.size()) + " are listed.");
    o += "</details>\n";
  }
  sections_["loops"] = "shown";
  return section("loops", title, o);
}

}  // namespace gs::report::internal
