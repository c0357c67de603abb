#include <gtest/gtest.h>
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>
#include <set>

#include "io/session.hpp"
#include "io/trajectory.hpp"
#include "pipeline/files.hpp"
#include "stages/report/floors.hpp"
#include "stages/report/report.hpp"
#include "stages/report/svg.hpp"
#include "stages/report/verdict.hpp"
#include "tests/testing.hpp"

#ifdef GS_HAVE_ZLIB
#include <zlib.h>
#endif

namespace gs::report {
namespace {
namespace fs = std::filesystem;
using nlohmann::json;

void write(const fs::path& file, const std::string& text) {
  fs::create_directories(file.parent_path());
  std::ofstream(file) << text;
}

// ---- Units. ----

TEST(Escape, EscapesMarkupAndQuotes) {
  EXPECT_EQ(escape("<a href=\"x\">Tom & Jerry's</a>"),
            "&lt;a href=&quot;x&quot;&gt;Tom &amp; Jerry&#39;s&lt;/a&gt;");
}

TEST(Csv, FindsColumnsByNameAndToleratesMissingOnes) {
  testing::TempDir dir;
  write(dir / "scans.csv", "scan, stamp ,points_in,map_points,residual_m,time_ms\n0,1.0,100,50,0.01,12\n1,1.1,x,60,0.02\n");
  const Csv csv = read_csv(dir / "scans.csv");
  ASSERT_EQ(csv.rows(), 2u);
  EXPECT_EQ(csv.header[1], "stamp");
  EXPECT_EQ(find_column(csv, {"map_size"}, {"map"}), 3);
  EXPECT_EQ(find_column(csv, {"ms"}, {"_ms"}), 5);
  EXPECT_EQ(find_column(csv, {"iterations"}, {"iter"}), -1);
  EXPECT_TRUE(std::isnan(csv.columns[2][1]));  // "x"
  EXPECT_TRUE(std::isnan(csv.columns[5][1]));  // short row
  EXPECT_DOUBLE_EQ(csv.columns[4][1], 0.02);
  write(dir / "empty.csv", "");
  EXPECT_THROW(read_csv(dir / "empty.csv"), InputError);
}

TEST(Spikes, AboveFactorTimesMedian) {
  double median = 0;
  const auto s = spikes({1.0, 1.1, 0.9, 5.0, NAN, 1.0, 3.5}, 3.0, &median);
  EXPECT_DOUBLE_EQ(median, 1.05);
  EXPECT_EQ(s, (std::vector<size_t>{3, 6}));
  EXPECT_TRUE(spikes({0.0, 0.0, 1.0}, 3.0).empty());  // median 0: nothing to compare with
}

TEST(Plot, DrawsSeriesLegendAndRaster) {
  Plot p("x [m]", "y <m>");
  p.line({0, 1, 2}, {0, 1, 4}, "#1f77b4", "a & b");
  p.scatter({1}, {1}, "#d62728", "spike");
  Raster r{2, 2, 0.0, 0.0, 1.0, {0.1, std::nullopt, -0.1, 0.0}};
  p.raster(r, ColourMap::diverging, -0.1, 0.1, "m");
  const std::string svg = p.svg();
  EXPECT_NE(svg.find("<polyline"), std::string::npos);
  EXPECT_NE(svg.find("<circle"), std::string::npos);
  EXPECT_NE(svg.find("a &amp; b"), std::string::npos);
  EXPECT_NE(svg.find("y &lt;m&gt;"), std::string::npos);
  EXPECT_EQ(svg.find("y <m>"), std::string::npos);
  EXPECT_NE(svg.find("href=\"data:image/png;base64,iVBORw0KGgo"), std::string::npos);  // the raster, inline
  EXPECT_EQ(svg.find("http://www.w3.org/1999/xlink"), std::string::npos);
}

TEST(RasterPng, OnePaletteIndexACellTopRowFirstEmptyTransparent) {
  // 3 × 2 cells; row 0 (the bottom) holds lo, empty, hi.
  const Raster r{3, 2, 0.0, 0.0, 1.0, {-1.0, std::nullopt, 1.0, 0.0, 0.0, 0.0}};
  const std::string png = raster_png(r, ColourMap::diverging, -1.0, 1.0);
  ASSERT_EQ(png.substr(0, 8), std::string("\x89PNG\r\n\x1a\n", 8));
  auto u32 = [&](size_t at) {
    return uint32_t(uint8_t(png[at])) << 24 | uint32_t(uint8_t(png[at + 1])) << 16 |
           uint32_t(uint8_t(png[at + 2])) << 8 | uint32_t(uint8_t(png[at + 3]));
  };
  std::map<std::string, std::string> chunks;
  for (size_t at = 8; at + 12 <= png.size(); at += 12 + u32(at)) chunks[png.substr(at + 4, 4)] = png.substr(at + 8, u32(at));
  ASSERT_TRUE(chunks.count("IHDR") && chunks.count("PLTE") && chunks.count("tRNS") && chunks.count("IDAT") &&
              chunks.count("IEND"));
  EXPECT_EQ(chunks["IHDR"].substr(0, 8), std::string("\0\0\0\x03\0\0\0\x02", 8));  // width 3, height 2
  EXPECT_EQ(chunks["PLTE"].size(), 256u * 3);
  EXPECT_EQ(chunks["tRNS"], std::string(1, '\0'));  // index 0 transparent, the rest opaque
  // One stored deflate block after the 2-byte zlib header: the filtered rows as they are.
  const std::string& z = chunks["IDAT"];
  ASSERT_EQ(z.size(), 2u + 5u + 8u + 4u);
  const std::string rows = z.substr(7, 8);
  EXPECT_EQ(rows[0], '\0');  // filter none
  EXPECT_EQ(uint8_t(rows[1]), uint8_t(rows[2]));  // the top row: three cells at 0.0
  EXPECT_EQ(rows[4], '\0');
  EXPECT_EQ(uint8_t(rows[5]), 1);    // lo: the first colour
  EXPECT_EQ(uint8_t(rows[6]), 0);    // empty: transparent
  EXPECT_EQ(uint8_t(rows[7]), 255);  // hi: the last colour
  auto hex = [](const std::string& c, size_t i) {
    char buf[8];
    std::snprintf(buf, sizeof buf, "#%02x%02x%02x", uint8_t(c[3 * i]), uint8_t(c[3 * i + 1]), uint8_t(c[3 * i + 2]));
    return std::string(buf);
  };
  EXPECT_EQ(hex(chunks["PLTE"], 255), diverging((254 + 0.5) / 255));
  EXPECT_EQ(hex(chunks["PLTE"], 1), diverging(0.5 / 255));
}

// ---- A fake work dir, written here: what the stages will write. ----

json qa_doc(const std::string& stage, double wall_s, json counts = json::object(),
            json quality = json::object(), json warnings = json::array()) {
  return {{"schema", "groundslam.qa"},
          {"version", 1},
          {"stage", stage},
          {"status", "ok"},
          {"started_at", "2024-05-01T10:00:00Z"},
          {"version_groundslam", "0.1.0"},
          {"config", {{"example_parameter", 1.5}}},
          {"config_file", ""},
          {"threads", 2},
          {"inputs",
           {{{"role", "session"}, {"path", "/data/garage"}, {"kind", "folder"}, {"bytes", 123456789},
             {"files", 301}, {"hash", "0123456789abcdef"}, {"hash_of", "content"}}}},
          {"outputs", {{{"path", "/work/" + stage + "/out.bin"}, {"bytes", 4096}}}},
          {"timing", {{"wall_s", wall_s}, {"cpu_s", 1.7 * wall_s}}},
          {"peak_rss_mib", 210.5},
          {"counts", counts},
          {"quality", quality},
          {"warnings", warnings}};
}

json ate_row(const std::string& name, const std::string& folder, double scale) {
  const json stats = {{"rmse", scale}, {"mean", 0.8 * scale}, {"median", 0.7 * scale},
                      {"std", 0.3 * scale}, {"min", 0.0},     {"max", 2.0 * scale}};
  return {{"name", name},
          {"folder", folder},
          {"file", "/work/" + folder + "/trajectory.tum"},
          {"estimate_frames", 300},
          {"reference_frames", 300},
          {"matched_frames", 300},
          {"max_dt_s", 0.0},
          {"trans_x_m", 0.2 * scale},
          {"trans_y_m", 0.3 * scale},
          {"trans_z_m", 0.9 * scale},
          {"trans_m", scale},
          {"roll_deg", 0.1 * scale},
          {"pitch_deg", 0.2 * scale},
          {"yaw_deg", 0.5 * scale},
          {"rot_deg", 0.6 * scale},
          {"trans_error_m", stats},
          {"rot_error_deg", stats},
          {"alignment",
           {{"T_ref_est_translation_m", {0.0, 0.0, 0.0}},
            {"T_ref_est_quaternion_xyzw", {0.0, 0.0, 0.0, 1.0}},
            {"residual_rms_m", scale},
            {"singular_values", {10.0, 5.0, 0.1}},
            {"degenerate", false}}},
          {"rpe",
           {{"available", false},
            {"reason", "the path is 90 m long, shorter than 100 m"},
            {"path_length_m", 90.0},
            {"segments", 0},
            {"trans_pct", nullptr},
            {"rot_deg_per_m", nullptr},
            {"by_length", json::array()},
            {"skipped_lengths_m", {100, 200}}}}};
}

// A lap of a 30 × 15 m garage level at 10 Hz, and estimates drifting from it.
io::Trajectory lap(double z_per_pose, double yaw_per_pose) {
  io::Trajectory t;
  const double w = 30.0, h = 15.0, perimeter = 2 * (w + h);
  const int n = 300;
  double yaw_drift = 0.0;
  Eigen::Vector3d p(0, 0, 0), last(0, 0, 0);
  for (int i = 0; i < n; ++i) {
    const double s = perimeter * i / n;
    Eigen::Vector3d q = s < w           ? Eigen::Vector3d(s, 0, 0)
                        : s < w + h     ? Eigen::Vector3d(w, s - w, 0)
                        : s < 2 * w + h ? Eigen::Vector3d(w - (s - w - h), h, 0)
                                        : Eigen::Vector3d(0, h - (s - 2 * w - h), 0);
    // The estimate integrates the true steps turned by a growing yaw error.
    const Eigen::Vector3d step = q - last;
    last = q;
    yaw_drift += yaw_per_pose;
    p += Eigen::AngleAxisd(yaw_drift, Eigen::Vector3d::UnitZ()) * step;
    p.z() = z_per_pose * i;
    Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
    T.translation() = p;
    t.push_back({100.0 + 0.1 * i, T});
  }
  return t;
}

// A minimal native session: only what the report reads (its ground truth).
fs::path write_session(const fs::path& dir) {
  const fs::path s = dir / "garage";
  fs::create_directories(s / "lidar");
  const io::Trajectory gt = lap(0.0, 0.0);
  std::vector<double> stamps;
  for (size_t i = 0; i < gt.size(); ++i) {
    char name[32];
    std::snprintf(name, sizeof name, "%06zu.pcd", i);
    std::ofstream(s / "lidar" / name);  // never read by the report
    stamps.push_back(gt[i].stamp);
  }
  io::write_stamps(s / "lidar" / "stamps.txt", stamps);
  io::write_tum(s / "ground_truth.tum", gt);
  io::SessionMeta meta;
  meta.name = "garage (report test)";
  meta.has_ground_truth = true;
  io::write_session_meta(s / "session.yaml", meta);
  return s;
}

// The work dir: QA of a few stages (valid against qa.schema.json), two
// trajectories, scans.csv, ate.json (valid against ate.schema.json), and the
// planned artifacts of assemble-map, keyframe-export and loop-close.
void write_work(const fs::path& work) {
  auto qa = [&](const fs::path& file, const json& doc) {
    const std::string errors = testing::schema_errors(doc, "qa.schema.json");
    ASSERT_EQ(errors, "") << file;
    write(file, doc.dump(2));
  };
  qa(work / "deskew" / "qa.json", qa_doc("deskew", 2.1, {{"scans", 300}, {"imu_samples", 3000}}));
  qa(work / "odometry" / "qa.json",
     qa_doc("odometry", 41.3, {{"scans", 300}, {"keyframes", 30}}, {{"nees", 1.08}},
            {"scan 120: overlap with the map 31 % <script>alert('x')</script>"}));
  qa(work / "ground-fit" / "qa.json",
     qa_doc("ground-fit", 3.2, {{"keyframes", 30}, {"failed", 9}}));
  qa(work / "keyframe-export" / "qa.json", qa_doc("keyframe-export", 6.8, {{"keyframes", 30}}));
  qa(work / "optimize" / "qa.json", qa_doc("optimize", 5.4, {{"iterations", 14}, {"landmarks", 2}}));
  qa(work / "evaluate" / "qa.json", qa_doc("evaluate", 0.3, {{"trajectories", 2}}));

  // Rasters: a bowl-shaped ground (Fig. 1) and two floors seen from the side (Fig. 10).
  json ground = {{"name", "ground residual, floor 0"}, {"kind", "ground_residual"}, {"floor", 0},
                 {"unit", "distance to the floor plane [m]"}, {"width", 70}, {"height", 40},
                 {"x0", -2.5}, {"y0", -2.5}, {"cell_m", 0.5}};
  json side = {{"name", "side view"}, {"kind", "side_view"}, {"unit", "points per cell"},
               {"axes", {"x [m]", "z [m]"}}, {"width", 70}, {"height", 24}, {"x0", -2.5},
               {"y0", -2.25}, {"cell_m", 0.5}};
  ground["values"] = json::array();
  for (int row = 0; row < 40; ++row)
    for (int col = 0; col < 70; ++col) {
      const double x = -2.5 + 0.5 * (col + 0.5), y = -2.5 + 0.5 * (row + 0.5);
      const bool courtyard = x > 4 && x < 26 && y > 4 && y < 11;  // no ground seen
      const double r2 = (x - 15) * (x - 15) + 4 * (y - 7.5) * (y - 7.5);
      ground["values"].push_back(courtyard ? json(nullptr) : json(0.0004 * r2 - 0.06));
    }
  side["values"] = json::array();
  for (int row = 0; row < 24; ++row)
    for (int col = 0; col < 70; ++col) {
      // Two floors 3 m apart, joined by a ramp between x = 20 and 30 m.
      const double x = -2.5 + 0.5 * (col + 0.5), z = -2.25 + 0.5 * (row + 0.5);
      const double ramp = std::clamp((x - 20.0) / 10.0, 0.0, 1.0) * 3.0;
      const double d = std::min({std::abs(z), std::abs(z - 3.0), std::abs(z - ramp)});
      side["values"].push_back(d < 0.4 ? json(std::round(900.0 * std::exp(-d * d * 20))) : json(nullptr));
    }
  // The site seen from above: the height of the highest point in each cell.
  json top = {{"name", "top"}, {"kind", "top_view"}, {"floor", nullptr}, {"unit", "m"}, {"width", 70},
              {"height", 40}, {"x0", -2.5}, {"y0", -2.5}, {"cell_m", 0.5}};
  top["values"] = json::array();
  for (int row = 0; row < 40; ++row)
    for (int col = 0; col < 70; ++col) {
      const double x = -2.5 + 0.5 * (col + 0.5), y = -2.5 + 0.5 * (row + 0.5);
      const bool wall = std::abs(x) < 1.5 || std::abs(x - 30) < 1.5 || std::abs(y) < 1.5 || std::abs(y - 15) < 1.5;
      top["values"].push_back(x > 4 && x < 26 && y > 4 && y < 11 ? json(nullptr) : json(wall ? 2.6 : 0.2));
    }
  qa(work / "assemble-map" / "qa.json",
     qa_doc("assemble-map", 12.0, {{"floors", 2}},
            {{"rasters", {top, side}},
             {"floors", {{{"floor", 0}, {"ground_thickness_m", 0.14}, {"ground_bowl_m", 0.066},
                          {"bowl", {{"near_m", 5.0}, {"far_m", 20.0}}}},
                         {{"floor", 1}, {"ground_thickness_m", 0.03}, {"ground_bowl_m", -0.004},
                          {"bowl", {{"near_m", 5.0}, {"far_m", 20.0}}}}}}}));

  // A per-floor run repeating the site's raster (shown once).
  json floor0 = qa_doc("assemble-map", 4.0, {{"points", 1.2e6}}, {{"rasters", {ground}}});
  floor0["floor"] = 0;
  qa(work / "assemble-map" / "floor_0.qa.json", floor0);
  // Floor 1: flat within ±1 cm, drawn on floor 0's colour scale.
  json ground1 = ground;
  ground1["name"] = "ground residual, floor 1";
  ground1["floor"] = 1;
  for (auto& v : ground1["values"])
    if (!v.is_null()) v = 0.1 * v.get<double>();
  json floor1 = qa_doc("assemble-map", 4.0, {{"points", 1.0e6}}, {{"rasters", {ground1}}});
  floor1["floor"] = 1;
  qa(work / "assemble-map" / "floor_1.qa.json", floor1);

  io::write_tum(work / "odometry" / "trajectory.tum", lap(0.004, 0.0004));
  io::write_tum(work / "optimize" / "trajectory.tum", lap(0.0003, 0.0001));

  std::string csv = "scan,stamp,points_in,points_used,map_points,icp_iterations,residual_m,ms\n";
  for (int i = 0; i < 300; ++i) {
    const double residual = (i == 120 || i == 121) ? 0.09 : 0.02 + 0.003 * std::sin(0.3 * i);
    csv += std::to_string(i) + "," + std::to_string(100.0 + 0.1 * i) + ",28000," +
           std::to_string(9000 + (i * 37) % 800) + "," + std::to_string(int(40000 + 30000 * (1 - std::exp(-i / 60.0)))) +
           "," + std::to_string(4 + i % 5) + "," + std::to_string(residual) + "," +
           std::to_string(30.0 + 8.0 * std::sin(0.1 * i) + (i % 7)) + "\n";
  }
  write(work / "odometry" / "scans.csv", csv);
  // make ablation's ICP-Odom*: a bigger sliding map, slower, drifting more.
  io::write_tum(work / "ablation" / "range" / "odometry" / "trajectory.tum", lap(0.006, 0.0008));
  std::string range_csv = "scan,stamp,points_in,points_used,map_points,icp_iterations,residual_m,ms\n";
  for (int i = 0; i < 300; ++i)
    range_csv += std::to_string(i) + "," + std::to_string(100.0 + 0.1 * i) + ",28000,9000," +
                 std::to_string(int(60000 + 50000 * (1 - std::exp(-i / 40.0)))) + ",6,0.021," +
                 std::to_string(45.0 + 10.0 * std::sin(0.13 * i) + (i % 5)) + "\n";
  write(work / "ablation" / "range" / "odometry" / "scans.csv", range_csv);

  json ate = {{"schema", "groundslam.ate"},
              {"version", 1},
              {"reference", "/data/garage/ground_truth.tum"},
              {"matching", "stamp"},
              {"match_tolerance_s", 0.02},
              {"columns", {"trans-x", "trans-y", "trans-z", "trans", "roll", "pitch", "yaw", "rot"}},
              {"trajectories", {ate_row("ICP-Odom", "odometry", 0.62), ate_row("Ground-Odom", "optimize", 0.11)}}};
  ASSERT_EQ(testing::schema_errors(ate, "ate.schema.json"), "");
  write(work / "evaluate" / "ate.json", ate.dump(2));
  json range_ate = ate;
  range_ate["trajectories"] = {ate_row("ICP-Odom", "odometry", 0.93)};
  write(work / "ablation" / "range" / "evaluate" / "ate.json", range_ate.dump(2));
  write(work / "ablation.md",
        "# Ablation\n\nSliding-map point number:\n\n| Approach | Mean-num |\n|---|---|\n| ICP-Odom* | 28348.6 |\n"
        "| ICP-Odom | 14507.1 |\n");

  // Key-frames every 10th scan of the odometry, three loop candidates.
  const io::Trajectory odo = lap(0.004, 0.0004);
  json kfs = json::array();
  for (int i = 0; i < 30; ++i) {
    const auto& p = odo[size_t(10 * i)].T.translation();
    kfs.push_back({{"id", i}, {"scan", 10 * i}, {"stamp", odo[size_t(10 * i)].stamp},
                   {"T_world_kf", {p.x(), p.y(), p.z(), 0, 0, 0, 1}}});
  }
  write(work / "keyframe-export" / "keyframes.json",
        json({{"schema", "groundslam.keyframes"}, {"version", 1}, {"keyframes", kfs}}).dump());
  // loop-close's key-frames, corrected onto the true lap: the loops are drawn there.
  const io::Trajectory truth = lap(0.0, 0.0);
  json corrected = json::array();
  for (int i = 0; i < 30; ++i) {
    const auto& p = truth[size_t(10 * i)].T.translation();
    corrected.push_back({{"id", i}, {"scan", 10 * i}, {"T_world_kf", {p.x(), p.y(), p.z(), 0, 0, 0, 1}}});
  }
  write(work / "loop-close" / "keyframes_optimized.json",
        json({{"schema", "groundslam.keyframes_optimized"}, {"version", 1}, {"keyframes", corrected}}).dump());
  json loops = {{{"from_kf", 29}, {"to_kf", 0}, {"accepted", true}, {"reason", "fitness 0.92"}},
                {{"from_kf", 28}, {"to_kf", 1}, {"accepted", true}, {"reason", "fitness 0.88"}},
                {{"from_kf", 18}, {"to_kf", 6}, {"accepted", false}, {"reason", "fitness 0.41 < 0.6 <b>"}}};
  write(work / "loop-close" / "loops.json",
        json({{"schema", "groundslam.loops"}, {"version", 1}, {"loops", loops}}).dump());
  // A stage that started and did not finish.
  write(work / "loop-close" / "trajectory.tum.tmp", "");
}

std::string read(const fs::path& file) { return gs::read_file(file); }

TEST(Floors, BowlInWords) {
  std::map<int, FloorFlatness> f;
  f[0].bowl_m = 0.066, f[1].bowl_m = 0.004, f[2] = {};
  const std::string s = bowl_sentence(f, 0.01);
  EXPECT_NE(s.find("A bowl remains on floor 0: the ground beyond 20 m of the path lies 6.6 cm above"), std::string::npos) << s;
  EXPECT_NE(s.find("Floor 1 within it."), std::string::npos) << s;
  EXPECT_NE(s.find("Floor 2 without a bowl metric"), std::string::npos) << s;
  f[1].bowl_m = -0.03;
  EXPECT_NE(bowl_sentence(f, 0.01).find("floors 0 and 1: the ground beyond 20 m of the path lies 6.6 cm above and 3.0 cm below"),
            std::string::npos) << bowl_sentence(f, 0.01);
  f[0].bowl_m = 0.005, f[1].bowl_m = -0.009;
  EXPECT_EQ(bowl_sentence(f, 0.01).rfind("No bowl remains: on every floor", 0), 0u) << bowl_sentence(f, 0.01);
  EXPECT_EQ(bowl_sentence({{3, {}}}, 0.01), "");  // no floor with a metric: nothing to say
}

// One colour scale for every floor: the widest floor's 2–98 % range.
TEST(Floors, SharedSignedRange) {
  std::vector<double> wide, narrow;
  for (int i = -100; i <= 100; ++i) wide.push_back(0.001 * i), narrow.push_back(0.0001 * i);
  EXPECT_NEAR(shared_signed_range({narrow, wide}), 0.096, 1e-9);
  EXPECT_NEAR(shared_signed_range({wide, narrow}), 0.096, 1e-9);
  EXPECT_NEAR(shared_signed_range({narrow}), 0.0096, 1e-9);
  EXPECT_DOUBLE_EQ(shared_signed_range({}), 1e-3);
}

TEST(ReportStage, WritesThePageAndItsQa) {
  testing::TempDir dir;
  const fs::path work = dir / "work";
  write_work(work);
  const fs::path session = write_session(dir.path());
  const auto r = testing::run(testing::bin("report").string() + " --work " + work.string() +
                              " --session " + session.string() + " --log-level warn");
  ASSERT_EQ(r.exit_code, 0) << r.out;

  const std::string html = read(work / "report" / "index.html");
  for (const char* id : {"overview", "trajectories", "odometry", "accuracy", "ground", "floors",
                         "loops", "stages"})
    EXPECT_NE(html.find(std::string("<section id=\"") + id + "\">"), std::string::npos) << id;
  EXPECT_NE(html.find("ground truth"), std::string::npos);
  EXPECT_NE(html.find("Ground-Odom (optimize)"), std::string::npos);
  EXPECT_NE(html.find("ICP-Odom* (range-based map)"), std::string::npos);  // make ablation's variant
#ifndef __clang__  // a simulated fixture's figure, from gcc's floating point (make sanitize builds with clang)
  EXPECT_NE(html.find("0.930"), std::string::npos);  // its ATE trans
#endif
  EXPECT_NE(html.find("WORK/ablation/range/odometry/scans.csv"), std::string::npos);
  EXPECT_NE(html.find("WORK/loop-close/keyframes_optimized.json) over the assembled map"), std::string::npos);
  EXPECT_EQ(html.find("<script"), std::string::npos);  // a page without scripts
  EXPECT_NE(html.find("floor 0: ground 0.140 m thick"), std::string::npos);  // quality.floors[].ground_thickness_m
  // The bowl in words and in the table (quality.floors[].ground_bowl_m), one colour scale for the floors.
  EXPECT_NE(html.find("A bowl remains on floor 0: the ground beyond 20 m of the path lies 6.6 cm above the ground "
                      "within 5 m"), std::string::npos);
  EXPECT_NE(html.find("Floor 1 within it."), std::string::npos);
  EXPECT_NE(html.find("bowl [m]"), std::string::npos);
  EXPECT_NE(html.find("-0.004"), std::string::npos);
  // Floor 0's range (floor 1's is a tenth of it) sets the scale of both.
  const size_t scale_at = html.find("One colour scale for every floor: ±");
  ASSERT_NE(scale_at, std::string::npos);
  EXPECT_GT(std::stod(html.substr(scale_at + std::string("One colour scale for every floor: ±").size())), 0.1);
  EXPECT_NE(html.find("ICP-Odom"), std::string::npos);
  EXPECT_NE(html.find("0.620"), std::string::npos);  // ATE trans of ICP-Odom
  // Text from the files is escaped: no markup gets through.
  EXPECT_EQ(html.find("<script>"), std::string::npos);
  EXPECT_EQ(html.find("<b>"), std::string::npos);
  EXPECT_NE(html.find("&lt;script&gt;"), std::string::npos);
  // No network: nothing is loaded from elsewhere.
  EXPECT_EQ(html.find("src=\"http"), std::string::npos);
  EXPECT_EQ(html.find("href=\"http"), std::string::npos);
  EXPECT_NE(html.find("not run"), std::string::npos);      // deskew... associate never ran
  EXPECT_NE(html.find("incomplete"), std::string::npos);   // loop-close: no qa.json
  EXPECT_NE(html.find("assemble-map (floor 0)"), std::string::npos);
  EXPECT_NE(html.find("<td>14507.1</td>"), std::string::npos);  // the ablation table
  size_t grounds = 0;
  for (size_t at = html.find("ground residual, floor 0 —"); at != std::string::npos;
       at = html.find("ground residual, floor 0 —", at + 1))
    ++grounds;
  EXPECT_EQ(grounds, 1u) << "the floor's raster is drawn once";

  const json qa = json::parse(read(work / "report" / "qa.json"));
  EXPECT_EQ(testing::schema_errors(qa, "qa.schema.json"), "");
  EXPECT_EQ(qa["stage"], "report");
  EXPECT_EQ(qa["counts"]["trajectories"], 4);  // ground truth, ICP-Odom*, ICP-Odom, Ground-Odom
  EXPECT_GE(qa["counts"]["plots"].get<int>(), 8);
  // The thresholds crossed: the residual spikes, 30 % failed ground fits, floor 0's 0.14 m thick
  // ground, and loop-close's folder without a qa.json (the verdict's "stage finished").
  std::set<std::string> flagged;
  for (const auto& f : qa["quality"]["flags"]) flagged.insert(f["stage"].get<std::string>());
  EXPECT_EQ(flagged, (std::set<std::string>{"odometry", "ground-fit", "assemble-map", "loop-close"}));
  EXPECT_FALSE(qa["quality"]["trusted"].get<bool>());
  EXPECT_NE(html.find("Do not trust this map"), std::string::npos);
  const std::string verdict = read(work / "report" / "verdict.txt");
  EXPECT_NE(verdict.find("FAIL ground-fit: ground fits: no ground fit on 9 of 30"), std::string::npos) << verdict;
  EXPECT_NE(verdict.find("\nflag assemble-map: floor 0: ground 0.140 m thick"), std::string::npos) << verdict;
  for (const auto& [k, v] : qa["quality"]["sections"].items()) EXPECT_EQ(v, "shown") << k;
}

TEST(ReportStage, AnEmptyWorkDirSaysWhatHasNotRun) {
  testing::TempDir dir;
  const fs::path work = dir / "work";
  fs::create_directories(work);
  const auto r = testing::run(testing::bin("report").string() + " --work " + work.string() +
                              " --log-level warn");
  ASSERT_EQ(r.exit_code, 0) << r.out;
  const std::string html = read(work / "report" / "index.html");
  EXPECT_NE(html.find("The odometry hasn&#39;t run"), std::string::npos);
  EXPECT_NE(html.find("The evaluation hasn&#39;t run"), std::string::npos);
  EXPECT_NE(html.find("Loop closure hasn&#39;t run"), std::string::npos);
  EXPECT_NE(html.find("The map hasn&#39;t been assembled"), std::string::npos);
  EXPECT_NE(html.find("No --session given"), std::string::npos);
  const json qa = json::parse(read(work / "report" / "qa.json"));
  EXPECT_EQ(testing::schema_errors(qa, "qa.schema.json"), "");
  EXPECT_EQ(qa["counts"]["plots"], 0);
}

TEST(ReportStage, ShowsBrokenInputsInsteadOfFailing) {
  testing::TempDir dir;
  const fs::path work = dir / "work";
  write(work / "associate" / "qa.json", "{ not json");
  write(work / "odometry" / "trajectory.tum", "100.0 0 0 0 0 0 0 1\n99.0 1 0 0 0 0 0 1\n");
  write(work / "odometry" / "scans.csv", "scan,foo\n0,1\n");
  json bad_raster = qa_doc("assemble-map", 1.0, json::object(),
                           {{"rasters", {{{"name", "g"}, {"kind", "ground_residual"}, {"width", 2},
                                          {"height", 2}, {"x0", 0}, {"y0", 0}, {"cell_m", 1},
                                          {"values", {1, 2, 3}}}}}});
  write(work / "assemble-map" / "qa.json", bad_raster.dump());
  const auto r = testing::run(testing::bin("report").string() + " --work " + work.string() +
                              " --log-level error");
  ASSERT_EQ(r.exit_code, 0) << r.out;
  const std::string html = read(work / "report" / "index.html");
  EXPECT_NE(html.find("not valid JSON"), std::string::npos);          // associate's qa.json
  EXPECT_NE(html.find("line 2"), std::string::npos);                  // the trajectory's bad stamp
  EXPECT_NE(html.find("Not in scans.csv: sliding-map size"), std::string::npos);
  EXPECT_NE(html.find("&#39;values&#39; holds 3 cells"), std::string::npos);
  const json qa = json::parse(read(work / "report" / "qa.json"));
  EXPECT_EQ(testing::schema_errors(qa, "qa.schema.json"), "");
  EXPECT_GE(qa["warnings"].size(), 3u);
}

TEST(ReportStage, RejectsABadThreshold) {
  testing::TempDir dir;
  const auto r = testing::run(testing::bin("report").string() + " --work " + (dir / "w").string() +
                              " --set report.max_failed_ground_share=2 --log-level warn");
  EXPECT_EQ(r.exit_code, 2) << r.out;
  EXPECT_NE(r.out.find("max_failed_ground_share"), std::string::npos) << r.out;
}

// ---- The verdict. ----

// Each check against its threshold, from the stages' own QA figures: a run
// built to fail every one of them, then one that passes them all.
TEST(Verdict, EveryCheckAgainstItsThreshold) {
  testing::TempDir dir;
  const fs::path work = dir / "work";
  const fs::path session = write_session(dir.path());
  io::SessionMeta meta = io::read_session_meta(session / "session.yaml");
  meta.levels = {{0, 0.0}, {1, 3.0}};
  io::write_session_meta(session / "session.yaml", meta);
  auto write_run = [&](double failed_scans, double nis, double nees, double floors, double rejected_loops,
                       double noise_scale) {
    write(work / "odometry" / "qa.json",
          qa_doc("odometry", 1, {{"scans", 101}, {"not_converged_scans", failed_scans}},
                 {{"nees", {{"mean_per_dof", nees}}}}).dump());
    write(work / "deskew" / "qa.json",
          qa_doc("deskew", 1, json::object(),
                 {{"nis_mean_per_dof", nis}, {"noise_scale", {{"max", noise_scale}, {"bound", 25.0}}}}).dump());
    write(work / "associate" / "qa.json", qa_doc("associate", 1, {{"floors", floors}}).dump());
    write(work / "loop-close" / "qa.json",
          qa_doc("loop-close", 1, {{"candidates", 10}, {"rejected", rejected_loops}}).dump());
  };
  ReportConfig config;
  write_run(30, 9.4, 12.0, 1, 8, 25.0);
  auto checks = run_checks(config, work, session);
  ASSERT_EQ(checks.size(), 6u) << verdict_text(checks);
  for (const Check& c : checks) EXPECT_FALSE(c.passed) << c.stage << ": " << c.figure;
  EXPECT_FALSE(trusted(checks));
  const std::string text = verdict_text(checks);
  EXPECT_EQ(text.rfind("verdict: not trusted (6 of 6 checks failed)\n", 0), 0u) << text;
  EXPECT_NE(text.find("FAIL deskew: EKF noise model: the EKF scaled its noise up to 25.0x"), std::string::npos) << text;
  EXPECT_NE(text.find("FAIL odometry: odometry failed: ICP failed on 30 of 100 scans (30.0 %"), std::string::npos) << text;
  EXPECT_NE(text.find("FAIL associate: floors: 1 floor(s) found, the session states 2 level(s)"), std::string::npos)
      << text;
  EXPECT_NE(text.find("[" + (work / "deskew" / "qa.json").string() + "]"), std::string::npos) << text;

  write_run(2, 1.1, 0.9, 2, 3, 3.0);
  checks = run_checks(config, work, session);
  EXPECT_TRUE(trusted(checks)) << verdict_text(checks);
  EXPECT_EQ(checks.size(), 6u);
  // A stage that left its folder without a qa.json fails the verdict.
  fs::create_directories(work / "optimize");
  checks = run_checks(config, work, session);
  EXPECT_FALSE(trusted(checks));
  EXPECT_NE(verdict_text(checks).find("FAIL optimize: stage finished"), std::string::npos);
}

// ---- In a real browser. ----

// The number of distinct colours of a PNG (8-bit RGB or RGBA, not
// interlaced); -1 when it cannot be decoded.
long png_colours(const std::string& png, long* width = nullptr, long* height = nullptr) {
#ifdef GS_HAVE_ZLIB
  auto u32 = [&](size_t at) {
    return (uint32_t(uint8_t(png[at])) << 24) | (uint32_t(uint8_t(png[at + 1])) << 16) |
           (uint32_t(uint8_t(png[at + 2])) << 8) | uint32_t(uint8_t(png[at + 3]));
  };
  if (png.size() < 33 || png.compare(1, 3, "PNG") != 0) return -1;
  const uint32_t w = u32(16), h = u32(20);
  const int depth = uint8_t(png[24]), type = uint8_t(png[25]), interlace = uint8_t(png[28]);
  if (depth != 8 || (type != 2 && type != 6) || interlace != 0) return -1;
  const size_t bpp = type == 6 ? 4 : 3;
  std::string idat;
  for (size_t at = 8; at + 8 <= png.size();) {
    const uint32_t len = u32(at);
    const std::string kind = png.substr(at + 4, 4);
    if (kind == "IDAT") idat += png.substr(at + 8, len);
    at += 12 + len;
  }
  const size_t stride = size_t(w) * bpp;
  std::vector<uint8_t> raw((stride + 1) * h);
  uLongf n = uLongf(raw.size());
  if (uncompress(raw.data(), &n, reinterpret_cast<const Bytef*>(idat.data()), uLong(idat.size())) != Z_OK)
    return -1;
  // Undo the per-row filters (PNG spec, section 9).
  std::vector<uint8_t> img(stride * h), zero(stride, 0);
  for (size_t y = 0; y < h; ++y) {
    const uint8_t f = raw[y * (stride + 1)];
    const uint8_t* in = &raw[y * (stride + 1) + 1];
    uint8_t* out = &img[y * stride];
    const uint8_t* up = y ? &img[(y - 1) * stride] : zero.data();
    for (size_t x = 0; x < stride; ++x) {
      const int a = x >= bpp ? out[x - bpp] : 0, b = up[x], c = x >= bpp ? up[x - bpp] : 0;
      int p = 0;
      switch (f) {
        case 0: p = 0; break;
        case 1: p = a; break;
        case 2: p = b; break;
        case 3: p = (a + b) / 2; break;
        case 4: {
          const int q = a + b - c, pa = std::abs(q - a), pb = std::abs(q - b), pc = std::abs(q - c);
          p = pa <= pb && pa <= pc ? a : pb <= pc ? b : c;
          break;
        }
        default: return -1;
      }
      out[x] = uint8_t(in[x] + p);
    }
  }
  std::set<uint32_t> colours;
  for (size_t i = 0; i + 2 < img.size(); i += bpp)
    colours.insert((uint32_t(img[i]) << 16) | (uint32_t(img[i + 1]) << 8) | img[i + 2]);
  if (width) *width = w;
  if (height) *height = h;
  return long(colours.size());
#else
  (void)png, (void)width, (void)height;
  return -1;
#endif
}

// Run in the page before anything else (a copy of it, probe.html): records
// console errors, failed loads and every resource fetched, then on load the
// page's size and, per <figure>, how many marks its plot area holds, into a
// <pre id="gs-probe"> that --dump-dom shows. The report itself has no script.
const char* kProbe = R"JS(<script>
(function () {
  var errors = [];
  console.error = function () { errors.push('console.error: ' + Array.prototype.join.call(arguments, ' ')); };
  window.addEventListener('error', function (e) {
    errors.push('error: ' + (e.message || (e.target && (e.target.src || e.target.href || e.target.tagName)) || '?'));
  }, true);
  window.addEventListener('load', function () {
    var out = {errors: errors, width: document.documentElement.scrollWidth,
               height: document.documentElement.scrollHeight, figures: [],
               resources: performance.getEntriesByType('resource').map(function (r) { return r.name; })};
    document.querySelectorAll('figure').forEach(function (f) {
      var plot = f.querySelector('svg svg');  // the plot area, clipped
      var box = f.querySelector('svg') ? f.querySelector('svg').getBoundingClientRect() : {width: 0, height: 0};
      var images = plot ? plot.querySelectorAll('image') : [];
      var loaded = 0;
      images.forEach(function (i) { if (i.getBBox().width > 0) loaded++; });
      out.figures.push({caption: (f.querySelector('figcaption') || {}).textContent || '',
                        marks: plot ? plot.querySelectorAll('polyline, circle, line, rect, image').length : 0,
                        images: images.length, loaded: loaded, width: box.width, height: box.height});
    });
    var pre = document.createElement('pre');
    pre.id = 'gs-probe';
    pre.textContent = JSON.stringify(out);
    document.body.appendChild(pre);
  });
})();
</script>)JS";

// The text of <pre id="gs-probe"> in a dumped DOM, unescaped; "" when absent.
std::string probe_text(const std::string& dom) {
  const std::string open = "<pre id=\"gs-probe\">";
  const size_t a = dom.find(open);
  if (a == std::string::npos) return "";
  const size_t b = dom.find("</pre>", a);
  std::string t = dom.substr(a + open.size(), b - a - open.size()), out;
  for (size_t i = 0; i < t.size(); ++i) {
    if (t.compare(i, 5, "&amp;") == 0) out += '&', i += 4;
    else if (t.compare(i, 4, "&lt;") == 0) out += '<', i += 3;
    else if (t.compare(i, 4, "&gt;") == 0) out += '>', i += 3;
    else if (t.compare(i, 6, "&nbsp;") == 0) out += ' ', i += 5;
    else out += t[i];
  }
  return out;
}

TEST(ReportBrowser, RendersInHeadlessChromiumWithoutErrors) {
  if (!fs::exists("/usr/bin/chromium"))
    GTEST_SKIP() << "/usr/bin/chromium is not installed (scripts/install-deps installs it)";
  testing::TempDir dir;
  const fs::path work = dir / "work";
  write_work(work);
  const fs::path session = write_session(dir.path());
  const auto r = testing::run(testing::bin("report").string() + " --work " + work.string() +
                              " --session " + session.string() + " --log-level warn");
  ASSERT_EQ(r.exit_code, 0) << r.out;
  const fs::path page = work / "report" / "index.html";
  const std::string html = read(page);
  const std::string chromium =
      "timeout 120 /usr/bin/chromium --headless --no-sandbox --disable-gpu --disable-quic "
      "--no-first-run --disable-background-networking --disable-component-update --disable-sync "
      "--hide-scrollbars --user-data-dir=" + (dir / "profile").string() + " ";
  const int width = 1400;

  // The page as it is: Chromium logs every console message ("CONSOLE") and
  // uncaught error on stderr; the page has no script, so there must be none.
  const auto d = testing::run(chromium + "--window-size=1400,1000 --enable-logging=stderr --v=0 --dump-dom file://" +
                              page.string());
  EXPECT_EQ(d.out.find("CONSOLE"), std::string::npos) << d.out.substr(0, 4000);
  EXPECT_EQ(d.out.find("Uncaught"), std::string::npos) << d.out.substr(0, 4000);
  for (const char* id : {"overview", "trajectories", "odometry", "accuracy", "ablation", "ground", "floors",
                         "loops", "stages"})
    EXPECT_NE(d.out.find(std::string("<section id=\"") + id + "\">"), std::string::npos) << id;

  // The probe: errors, fetches, the page's height, and a mark count per plot.
  const size_t head = html.find("<head>");
  ASSERT_NE(head, std::string::npos);
  const fs::path probe_page = page.parent_path() / "probe.html";
  write(probe_page, html.substr(0, head + 6) + kProbe + html.substr(head + 6));
  const auto pr = testing::run(chromium + "--window-size=1400,1000 --dump-dom file://" + probe_page.string());
  const std::string text = probe_text(pr.out);
  ASSERT_FALSE(text.empty()) << "no probe output in the dumped DOM:\n" << pr.out.substr(0, 4000);
  const json probe = json::parse(text);
  EXPECT_TRUE(probe["errors"].empty()) << probe["errors"].dump(2);
  EXPECT_TRUE(probe["resources"].empty()) << "the page fetches: " << probe["resources"].dump(2);
  EXPECT_LE(probe["width"].get<int>(), width) << "the page scrolls sideways";
  const int height = probe["height"].get<int>();
  EXPECT_GT(height, 2000);
  ASSERT_LT(height, 30000) << "taller than one screenshot can be";
  const json& figures = probe["figures"];
  EXPECT_GE(figures.size(), 9u) << figures.dump(2);
  std::set<std::string> kinds;
  for (const auto& f : figures) {
    const std::string caption = f["caption"].get<std::string>();
    EXPECT_GE(f["marks"].get<int>(), 1) << "an empty plot: " << caption;
    EXPECT_EQ(f["loaded"], f["images"]) << "a raster image did not render: " << caption;
    EXPECT_GT(f["width"].get<double>(), 100) << caption;
    EXPECT_GT(f["height"].get<double>(), 100) << caption;
    for (const char* k : {"Top view", "Height over", "Height error", "sliding map", "Odometry time",
                          "ICP residual", "ground residual", "side view", "Loop candidates"})
      if (caption.find(k) != std::string::npos) kinds.insert(k);
  }
  EXPECT_EQ(kinds.size(), 9u) << "plots present: " << json(kinds).dump();

  // The whole page in one screenshot beside the test binary (build/tests/),
  // for a person to look at, with the page it shows.
  const fs::path shot = fs::read_symlink("/proc/self/exe").parent_path() / "report_screenshot.png";
  fs::remove(shot);
  const auto s = testing::run(chromium + "--window-size=" + std::to_string(width) + "," + std::to_string(height) +
                              " --screenshot=" + shot.string() + " file://" + page.string());
  ASSERT_TRUE(fs::exists(shot)) << s.out;
  fs::copy_file(page, shot.parent_path() / "report_screenshot.html", fs::copy_options::overwrite_existing);
  long w = 0, h = 0;
  const long colours = png_colours(read(shot), &w, &h);
  if (colours >= 0) {
    EXPECT_EQ(w, width);
    EXPECT_EQ(h, height) << "the screenshot does not cover the page";
    EXPECT_GT(colours, 200) << "the screenshot looks blank: " << shot;
  }
}

}  // namespace
}  // namespace gs::report
