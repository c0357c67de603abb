// End to end: `make map` over a tiny session, through every stage that is
// built; a rerun does nothing; touching the config reruns nothing; editing
// one stage's section reruns exactly that stage and the stages after it; a
// stage whose done-marker is gone (a killed run) is run again.
#include <gtest/gtest.h>

#include <algorithm>
#include <fstream>
#include <regex>
#include <set>
#include <sstream>

#include "io/json_artifact.hpp"
#include "io/session.hpp"
#include "io/trajectory.hpp"
#include "pipeline/geometry.hpp"
#include "pipeline/files.hpp"
#include "tests/testing.hpp"

namespace fs = std::filesystem;
using gs::testing::run;
using gs::testing::TempDir;

namespace {

std::set<std::string> stages_run(const std::string& make_output) {
  std::set<std::string> ran;
  const std::regex line("groundslam: running ([a-z-]+)");
  for (std::sregex_iterator it(make_output.begin(), make_output.end(), line), end; it != end; ++it)
    ran.insert((*it)[1]);
  return ran;
}

bool built(const std::string& stage) { return fs::exists(gs::testing::bin(stage)); }

struct MapRun {
  int exit_code;
  std::set<std::string> ran;
  std::string out;
};

MapRun make_map(const fs::path& session, const fs::path& work, const fs::path& config,
             const std::string& set = "") {
  const std::string cmd = "make --no-print-directory -f " + (gs::testing::source_dir() / "pipeline/groundslam.mk").string() +
                          " map SESSION=" + session.string() + " WORK=" + work.string() +
                          " CONFIG=" + config.string() + " BIN=" + gs::testing::bin("x").parent_path().string() +
                          " LOG_LEVEL=warn" + (set.empty() ? "" : " SET='" + set + "'");
  const auto r = run(cmd);
  return {r.exit_code, stages_run(r.out), r.out};
}

// The effective config of every built stage, as one file.
std::string full_config(const std::vector<std::string>& stages) {
  std::string text;
  for (const auto& s : stages) {
    const auto r = run(gs::testing::bin(s).string() + " --print-config");
    EXPECT_EQ(r.exit_code, 0) << r.out;
    text += r.out;
  }
  return text;
}

// Changes the first non-zero decimal in `section` of a config text (adds 1 % to it).
std::string bump_first_number(const std::string& text, const std::string& section) {
  const auto at = text.find("\n" + section + ":\n") == std::string::npos ? text.find(section + ":\n")
                                                                         : text.find("\n" + section + ":\n");
  EXPECT_NE(at, std::string::npos) << section;
  const std::regex number(": ([1-9][0-9]*\\.[0-9]+|0\\.0*[1-9][0-9]*)  #");  // non-zero
  std::smatch m;
  std::string tail = text.substr(at);
  EXPECT_TRUE(std::regex_search(tail, m, number)) << section;
  const double v = std::stod(m[1]) * 1.01;
  return text.substr(0, at) + m.prefix().str() + ": " + std::to_string(v) + "  #" + m.suffix().str();
}

TEST(EndToEnd, MapIsIncremental) {
  std::vector<std::string> chain;
  for (const char* s : {"deskew", "odometry", "keyframe-export", "ground-fit", "associate", "optimize",
                        "loop-close", "calibrate", "assemble-map", "evaluate", "report"})
    if (built(s)) chain.push_back(s);
  if (chain.empty()) GTEST_SKIP() << "no pipeline stage is built yet";

  TempDir dir;
  const fs::path session = gs::testing::write_box_session(dir.path(), 3);
  const fs::path work = dir / "work", config = dir / "config.yaml";
  std::ofstream(config) << full_config(chain);

  auto first = make_map(session, work, config);
  ASSERT_EQ(first.exit_code, 0) << first.out;
  // Every built stage ran, but those whose upstream is not built yet (named by make).
  std::set<std::string> expected(chain.begin(), chain.end());
  const std::regex blocked_line("skipped \\(a stage they need is not built\\): ([a-z -]+)");
  std::smatch blocked;
  if (std::regex_search(first.out, blocked, blocked_line)) {
    std::istringstream names(blocked[1].str());
    for (std::string n; names >> n;) expected.erase(n);
  }
  EXPECT_EQ(first.ran, expected) << first.out;
  chain.erase(std::remove_if(chain.begin(), chain.end(), [&](const std::string& st) { return !first.ran.count(st); }),
              chain.end());
  for (const auto& s : first.ran) {
    const auto qa = nlohmann::json::parse(gs::read_file(work / s / "qa.json"));
    EXPECT_EQ(gs::testing::schema_errors(qa, "qa.schema.json"), "") << s;
  }

  auto again = make_map(session, work, config);
  ASSERT_EQ(again.exit_code, 0) << again.out;
  EXPECT_TRUE(again.ran.empty()) << again.out;

  // Touching the config without changing it reruns nothing.
  fs::last_write_time(config, fs::file_time_type::clock::now());
  auto touched = make_map(session, work, config);
  ASSERT_EQ(touched.exit_code, 0) << touched.out;
  EXPECT_TRUE(touched.ran.empty()) << touched.out;

  // Editing the last stage's section reruns just it.
  const std::string last = chain.back();
  std::ofstream(config) << bump_first_number(full_config(chain), last);
  auto edited = make_map(session, work, config);
  ASSERT_EQ(edited.exit_code, 0) << edited.out;
  EXPECT_EQ(edited.ran, std::set<std::string>{last}) << edited.out;

  // A stage killed before its done-marker: it runs again, and so does what reads it.
  fs::remove(work / last / "qa.json");
  auto resumed = make_map(session, work, config);
  ASSERT_EQ(resumed.exit_code, 0) << resumed.out;
  EXPECT_EQ(resumed.ran, std::set<std::string>{last}) << resumed.out;

  // An odometry edit reruns odometry and everything after it, not deskew.
  if (built("odometry")) {
    std::ofstream(config) << bump_first_number(full_config(chain), "odometry");
    auto odo = make_map(session, work, config);
    ASSERT_EQ(odo.exit_code, 0) << odo.out;
    EXPECT_TRUE(odo.ran.count("odometry")) << odo.out;
    EXPECT_FALSE(odo.ran.count("deskew")) << odo.out;
  }
}

TEST(EndToEnd, ConfigErrorStopsBeforeAnyStage) {
  if (!built("evaluate")) GTEST_SKIP() << "evaluate is not built yet";
  TempDir dir;
  const fs::path session = gs::testing::write_box_session(dir.path(), 2);
  std::ofstream(dir / "bad.yaml") << "evaluate:\n  no_such_key: 1\n";
  auto r = make_map(session, dir / "work", dir / "bad.yaml");
  EXPECT_NE(r.exit_code, 0);
  EXPECT_NE(r.out.find("no_such_key"), std::string::npos) << r.out;
  EXPECT_TRUE(r.ran.empty()) << r.out;
}

// The top-level `make map-only` (make map without the build step): the
// chain, the summary, and the failing step's exit code.
MapRun make_map_top(const fs::path& session, const fs::path& work, const std::string& set = "",
                    const std::string& extra = "") {
  const fs::path build = gs::testing::bin("x").parent_path().parent_path();
  const std::string cmd = "make --no-print-directory -C " + gs::testing::source_dir().string() +
                          " map-only SESSION=" + session.string() + " WORK=" + work.string() +
                          " BUILD=" + build.string() + " LOG_LEVEL=warn" + (set.empty() ? "" : " SET='" + set + "'") +
                          (extra.empty() ? "" : " " + extra);
  const auto r = run(cmd);
  return {r.exit_code, stages_run(r.out), r.out};
}

// make's own exit code is 2 whatever failed; the plugin hands on the stage's.
int expected_exit(int stage_code) {
  const fs::path plugin = gs::testing::bin("x").parent_path().parent_path() / "lib" / "groundslam_make_exit.so";
  return fs::exists(plugin) ? stage_code : 2;
}

bool chain_built() {
  for (const char* s : {"info", "deskew", "odometry", "keyframe-export", "ground-fit", "associate", "optimize",
                        "loop-close", "calibrate", "assemble-map", "evaluate", "report"})
    if (!built(s)) return false;
  return true;
}

// A scan truncated deep in the recording: the pre-flight stops the run before
// any stage, make exits 3, and the summary names the file.
TEST(EndToEnd, PreflightStopsATruncatedScanWithExit3) {
  if (!built("info") || !built("odometry")) GTEST_SKIP() << "info or odometry is not built yet";
  TempDir dir;
  const fs::path session = gs::testing::write_box_session(dir.path(), 12);
  const fs::path scan = session / "lidar" / "000010.pcd";
  fs::resize_file(scan, fs::file_size(scan) - 100);
  const auto r = make_map_top(session, dir / "work");
  EXPECT_EQ(r.exit_code, expected_exit(3)) << r.out;
  EXPECT_TRUE(r.ran.empty()) << r.out;  // not even deskew
  EXPECT_NE(r.out.find("FAILED: pre-flight (exit 3)"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("000010.pcd: truncated"), std::string::npos) << r.out;
  EXPECT_EQ(r.out.find("Entering directory"), std::string::npos) << r.out;
}

// A scan whose header and size are right but whose points are all NaN
// passes the pre-flight and stops the odometry: make exits with its 3, and
// the summary names the stage and carries its message (WORK/odometry/error.txt).
TEST(EndToEnd, AFailingStagesExitCodeAndMessagePassThrough) {
  if (!built("info") || !built("deskew") || !built("odometry")) GTEST_SKIP() << "info, deskew or odometry is not built yet";
  TempDir dir;
  const fs::path session = gs::testing::write_box_session(dir.path(), 4);
  const fs::path scan = session / "lidar" / "000002.pcd";
  std::string bytes = gs::read_file(scan);
  const size_t data = bytes.find("DATA binary\n") + 12;
  ASSERT_LT(data, bytes.size());
  std::fill(bytes.begin() + long(data), bytes.end(), '\xff');  // every float a NaN
  std::ofstream(scan, std::ios::binary) << bytes;
  const auto r = make_map_top(session, dir / "work");
  EXPECT_EQ(r.exit_code, expected_exit(3)) << r.out;
  EXPECT_TRUE(r.ran.count("odometry")) << r.out;
  EXPECT_FALSE(r.ran.count("keyframe-export")) << r.out;
  EXPECT_NE(r.out.find("FAILED: odometry (exit 3)"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("exit 3: " + scan.string()), std::string::npos) << r.out;  // error.txt, in the summary
  EXPECT_NE(r.out.find((dir / "work" / "odometry" / "error.txt").string()), std::string::npos) << r.out;
}

// --print-config runs the stage's own validation: an invalid value is exit 2
// there, and through make, before any stage writes a thing.
TEST(EndToEnd, PrintConfigRejectsAnInvalidValue) {
  if (!built("odometry")) GTEST_SKIP() << "odometry is not built yet";
  TempDir dir;
  const fs::path session = gs::testing::write_box_session(dir.path(), 2);
  const auto direct = run(gs::testing::bin("odometry").string() + " --session " + session.string() + " --work " +
                          (dir / "w1").string() + " --set odometry.icp.max_iterations=-3 --print-config");
  EXPECT_EQ(direct.exit_code, 2) << direct.out;
  EXPECT_NE(direct.out.find("max_iterations"), std::string::npos) << direct.out;
  EXPECT_FALSE(fs::exists(dir / "w1" / "odometry")) << direct.out;

  const auto r = make_map_top(session, dir / "work", "odometry.icp.max_iterations=-3");
  EXPECT_EQ(r.exit_code, expected_exit(2)) << r.out;
  EXPECT_TRUE(r.ran.empty()) << r.out;
  EXPECT_NE(r.out.find("FAILED: config of odometry (exit 2)"), std::string::npos) << r.out;
  EXPECT_FALSE(fs::exists(dir / "work" / "odometry" / "config.yaml")) << r.out;
}

// A session that states three levels in a one-floor box: the verdict says not
// to trust the map, in the report and in make map's summary; then SET reruns
// exactly the stages of its sections.
TEST(EndToEnd, VerdictFlagsARunBuiltToFailAndSetRerunsItsStages) {
  if (!chain_built()) GTEST_SKIP() << "the whole chain is not built yet";
  TempDir dir;
  const fs::path session = gs::testing::write_box_session(dir.path(), 4);
  auto meta = gs::io::read_session_meta(session / "session.yaml");
  meta.levels = {{0, 0.0}, {1, 3.0}, {2, 6.0}};
  gs::io::write_session_meta(session / "session.yaml", meta);
  const fs::path work = dir / "work";

  const auto first = make_map_top(session, work);
  ASSERT_EQ(first.exit_code, expected_exit(4)) << first.out;  // every stage ran, the map is not to be trusted
  EXPECT_TRUE(first.ran.count("report")) << first.out;
  EXPECT_NE(first.out.find("verdict: not trusted"), std::string::npos) << first.out;
  EXPECT_NE(first.out.find("FAIL associate: floors: "), std::string::npos) << first.out;
  EXPECT_NE(first.out.find("floor(s) found, the session states 3 level(s)"), std::string::npos) << first.out;
  EXPECT_NE(first.out.find("QA report: "), std::string::npos) << first.out;
  EXPECT_NE(first.out.find("site:"), std::string::npos) << first.out;
  const std::string html = gs::read_file(work / "report" / "index.html");
  EXPECT_NE(html.find("Do not trust this map"), std::string::npos);
  const auto qa = nlohmann::json::parse(gs::read_file(work / "report" / "qa.json"));
  EXPECT_FALSE(qa["quality"]["trusted"].get<bool>());

  // SET on the report's section reruns the report only; on evaluate's, evaluate and the report.
  const auto report_only = make_map_top(session, work, "report.max_nis_per_dof=2.5");
  ASSERT_EQ(report_only.exit_code, expected_exit(4)) << report_only.out;
  EXPECT_EQ(report_only.ran, std::set<std::string>{"report"}) << report_only.out;
  const auto same = make_map_top(session, work, "report.max_nis_per_dof=2.5");
  EXPECT_TRUE(same.ran.empty()) << same.out;
  const auto two = make_map_top(session, work, "report.max_nis_per_dof=2.5 evaluate.rpe_step_frames=5");
  ASSERT_EQ(two.exit_code, expected_exit(4)) << two.out;
  EXPECT_EQ(two.ran, (std::set<std::string>{"evaluate", "report"})) << two.out;
  // Back to no SET: the same two again (their sections are back to CONFIG's).
  const auto back = make_map_top(session, work);
  EXPECT_EQ(back.ran, (std::set<std::string>{"evaluate", "report"})) << back.out;
  EXPECT_EQ(back.out.find("Nothing to be done"), std::string::npos) << back.out;

  // A SET for no stage is a usage error.
  const auto typo = make_map_top(session, work, "odometri.icp.max_iterations=3");
  EXPECT_NE(typo.exit_code, 0);
  EXPECT_NE(typo.out.find("no stage named 'odometri'"), std::string::npos) << typo.out;
}

// PASSES=2: with the identity calibration pass 2 is skipped and says why;
// with a calibration it runs the chain in WORK/pass2 on calibrated scans,
// incrementally, and reruns from its odometry when calibrate reruns.
TEST(EndToEnd, ASecondPassRunsTheChainOnCalibratedScans) {
  if (!chain_built()) GTEST_SKIP() << "the whole chain is not built yet";
  TempDir dir;
  const fs::path session = gs::testing::write_box_session(dir.path(), 4);
  const fs::path work = dir / "work";
  const auto skipped = make_map_top(session, work, "", "PASSES=2");
  const int exit_code = skipped.exit_code;  // the box's verdict, the same for both passes
  EXPECT_TRUE(skipped.ran.count("calibrate")) << skipped.out;
  EXPECT_NE(skipped.out.find("pass 2 skipped"), std::string::npos) << skipped.out;
  EXPECT_TRUE(fs::exists(work / "pass2" / "SKIPPED.txt"));
  EXPECT_FALSE(fs::exists(work / "pass2" / "odometry"));

  // A calibration as calibrate writes one when it accepts.
  const fs::path cal = work / "calibrate" / "calibration.json";
  auto doc = nlohmann::json::parse(gs::read_file(cal));
  doc["identity"] = false;
  doc["beams_from"] = "single";
  doc["elevation_offset_deg"] = {0.05};
  std::ofstream(cal) << doc.dump(2);
  const auto pass1_odometry = fs::last_write_time(work / "odometry" / "qa.json");
  const auto second = make_map_top(session, work, "", "PASSES=2");
  EXPECT_EQ(second.exit_code, exit_code) << second.out;
  EXPECT_NE(second.out.find("pass 2 on calibrated scans"), std::string::npos) << second.out;
  EXPECT_FALSE(fs::exists(work / "pass2" / "SKIPPED.txt"));
  for (const char* stage : {"odometry", "keyframe-export"}) {
    const auto qa = nlohmann::json::parse(gs::read_file(work / "pass2" / stage / "qa.json"));
    EXPECT_NE(qa["inputs"].dump().find(cal.string()), std::string::npos) << stage << ": " << qa["inputs"].dump();
  }
  EXPECT_TRUE(fs::exists(work / "pass2" / "report" / "index.html"));
  // Pass 2's calibrate takes pass 1's calibration (its assemble-map applies the scans' own).
  EXPECT_EQ(nlohmann::json::parse(gs::read_file(work / "pass2" / "calibrate" / "calibration.json"))["elevation_offset_deg"],
            doc["elevation_offset_deg"]);
  EXPECT_EQ(fs::last_write_time(work / "odometry" / "qa.json"), pass1_odometry);  // pass 1 untouched
  EXPECT_FALSE(fs::exists(work / "pass2" / "pass2"));  // pass 2 runs one pass, whatever PASSES the caller's make passes on

  const auto again = make_map_top(session, work, "", "PASSES=2");
  EXPECT_TRUE(again.ran.empty()) << again.out;
  // calibrate reran: pass 1's assemble-map, and pass 2 from its odometry on.
  fs::last_write_time(work / "calibrate" / "qa.json", fs::file_time_type::clock::now());
  const auto rerun = make_map_top(session, work, "", "PASSES=2");
  EXPECT_TRUE(rerun.ran.count("odometry")) << rerun.out;
  EXPECT_FALSE(rerun.ran.count("deskew")) << rerun.out;
  EXPECT_TRUE(fs::exists(work / "pass2" / "odometry" / "qa.json"));
  const auto bad = make_map_top(session, work, "", "PASSES=3");
  EXPECT_NE(bad.exit_code, 0);
  EXPECT_NE(bad.out.find("PASSES=3: 1 or 2"), std::string::npos) << bad.out;
}

TEST(EndToEnd, MapsRunsEverySessionAndSummarizes) {
  if (!built("evaluate")) GTEST_SKIP() << "evaluate is not built yet";
  TempDir dir;
  gs::testing::write_box_session(dir / "sessions" / "a", 2);
  gs::testing::write_box_session(dir / "sessions" / "b", 2);
  const fs::path broken = gs::testing::write_box_session(dir / "sessions" / "broken", 2);
  std::ofstream(broken / "session.yaml") << "format: nonsense\n";
  const std::string cmd = "make --no-print-directory -C " + gs::testing::source_dir().string() +
                          " -k -j2 maps-only SESSIONS=" + (dir / "sessions").string() + " OUT=" + (dir / "out").string() +
                          " BIN=" + gs::testing::bin("x").parent_path().string();
  const auto r = run(cmd);
  EXPECT_EQ(r.exit_code, 3) << r.out;  // one session failed, on bad input: its step's own code
  EXPECT_NE(r.out.find("a_box-session: ok"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("b_box-session: ok"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("broken_box-session: FAILED"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("expected groundslam.session"), std::string::npos) << r.out;  // the cause, in the summary
  EXPECT_TRUE(fs::exists(dir / "out" / "a_box-session" / "evaluate" / "qa.json"));

  // PASSES=2 reaches every session's chain (the box's calibration is the identity: skipped, and said).
  fs::remove_all(broken);
  const auto two = run("make --no-print-directory -C " + gs::testing::source_dir().string() + " -k -j2 maps-only SESSIONS=" +
                       (dir / "sessions").string() + " OUT=" + (dir / "out2").string() +
                       " BIN=" + gs::testing::bin("x").parent_path().string() + " PASSES=2");
  EXPECT_EQ(two.exit_code, 0) << two.out;
  EXPECT_NE(two.out.find("a_box-session: ok"), std::string::npos) << two.out;
  EXPECT_NE(two.out.find("pass 2 skipped"), std::string::npos) << two.out;
  EXPECT_TRUE(fs::exists(dir / "out2" / "b_box-session" / "pass2" / "SKIPPED.txt"));
  const auto slurm = run("make --no-print-directory -C " + gs::testing::source_dir().string() + " maps-only SESSIONS=" +
                         (dir / "sessions").string() + " OUT=" + (dir / "out3").string() + " ENGINE=slurm PASSES=2");
  EXPECT_NE(slurm.exit_code, 0);
  EXPECT_NE(slurm.out.find("PASSES=2 runs with ENGINE=local only"), std::string::npos) << slurm.out;
}

}  // namespace

namespace {

// Mean frame-to-frame error of a trajectory against the ground truth [m, deg].
std::pair<double, double> frame_to_frame_error(const gs::io::Trajectory& est, const gs::io::Trajectory& gt) {
  EXPECT_EQ(est.size(), gt.size());
  double trans = 0, rot = 0;
  const size_t n = std::min(est.size(), gt.size());
  for (size_t k = 1; k < n; ++k) {
    const Eigen::Isometry3d err = (gt[k - 1].T.inverse() * gt[k].T).inverse() * (est[k - 1].T.inverse() * est[k].T);
    trans += err.translation().norm() / double(n - 1);
    rot += gs::rotation_angle(err.linear()) * 180.0 / M_PI / double(n - 1);
  }
  return {trans, rot};
}

// Real data (issue 16): on the KITTI 05 head every key-frame has a ground fit
// (the first ones have under 5 m of path, so the ground comes from the local
// map's disc), each plane lies near the KITTI setup's 1.73 m below the
// Velodyne, and the ground constraints leave Ground-Odom's frame-to-frame
// error no worse than ICP-Odom's.
TEST(KittiRealData, Kitti05HeadEveryKeyframeHasAGroundFit) {
  GS_REQUIRE_SHARED_DATA();
  for (const char* s : {"odometry", "keyframe-export", "ground-fit", "associate", "optimize"})
    if (!built(s)) GTEST_SKIP() << s << " is not built";
  const fs::path session = gs::testing::shared_data() / "kitti-05-head" / "sequences" / "05";
  ASSERT_TRUE(fs::exists(session / "velodyne")) << session;
  TempDir dir;
  const fs::path work = dir / "work";
  const auto r = make_map(session, work, gs::testing::source_dir() / "config" / "kitti.yaml");
  ASSERT_EQ(r.exit_code, 0) << r.out;

  const auto planes = gs::io::read_artifact(work / "ground-fit" / "planes.json", "groundslam.planes", 1);
  EXPECT_EQ(gs::testing::schema_errors(planes, "planes.schema.json"), "");
  ASSERT_GE(planes["keyframes"].size(), 5u);
  EXPECT_EQ(planes["rejected"], 0);
  for (const auto& kf : planes["keyframes"]) {
    ASSERT_FALSE(kf["rejected"].get<bool>()) << kf.dump();
    const Eigen::Vector3d cp(kf["cp_lidar"][0].get<double>(), kf["cp_lidar"][1].get<double>(),
                             kf["cp_lidar"][2].get<double>());
    EXPECT_NEAR(cp.norm(), 1.73, 0.05) << "key-frame " << kf["id"];  // the KITTI setup's Velodyne height
  }
  const auto qa = nlohmann::json::parse(gs::read_file(work / "ground-fit" / "qa.json"));
  const auto& by_region = qa["quality"]["accepted_by_region"];
  EXPECT_EQ(by_region["path"].get<int>() + by_region["local_map"].get<int>(), int(planes["keyframes"].size()));
  EXPECT_GT(by_region["local_map"].get<int>(), 0);  // the first key-frame's path is too short

  const auto gt = gs::io::read_ground_truth(gs::io::open_session(session));
  const auto icp = frame_to_frame_error(gs::io::read_tum(work / "odometry" / "trajectory.tum"), gt);
  const auto ground = frame_to_frame_error(gs::io::read_tum(work / "optimize" / "trajectory.tum"), gt);
  EXPECT_LE(ground.first, icp.first * 1.05) << "Ground-Odom " << ground.first << " m, ICP-Odom " << icp.first;
  EXPECT_LE(ground.second, icp.second * 1.05) << "Ground-Odom " << ground.second << " deg, ICP-Odom " << icp.second;
}

const char* kAllStages[] = {"simulate", "deskew", "odometry", "keyframe-export", "ground-fit", "associate",
                            "optimize", "loop-close", "calibrate", "assemble-map", "evaluate", "report", "info", "import"};

// config/default.yaml documents every key of every built stage with its
// default: it holds each stage's --print-config verbatim.
TEST(ConfigFiles, DefaultYamlIsInStepWithTheStructs) {
  const std::string text = gs::read_file(gs::testing::source_dir() / "config" / "default.yaml");
  int checked = 0;
  for (const char* s : kAllStages) {
    if (!built(s)) continue;
    const auto r = run(gs::testing::bin(s).string() + " --print-config");
    ASSERT_EQ(r.exit_code, 0) << s << ": " << r.out;
    EXPECT_NE(text.find(r.out), std::string::npos)
        << "config/default.yaml is stale for " << s << " (run scripts/gen-default-config):\n" << r.out;
    ++checked;
  }
  EXPECT_GT(checked, 0);
}

// Every profile loads in every built stage.
TEST(ConfigFiles, EveryProfileLoads) {
  for (const auto& e : fs::directory_iterator(gs::testing::source_dir() / "config")) {
    if (e.path().extension() != ".yaml") continue;
    for (const char* s : kAllStages) {
      if (!built(s)) continue;
      const auto r = run(gs::testing::bin(s).string() + " --config " + e.path().string() + " --print-config");
      EXPECT_EQ(r.exit_code, 0) << e.path() << " in " << s << ": " << r.out;
    }
  }
}

}  // namespace
