// groundslam-report: one self-contained HTML page from a work dir.
//   groundslam-report --work DIR [--session DIR]     writes WORK/report/index.html
#include <CLI/CLI.hpp>

#include "stages/report/report.hpp"

int main(int argc, char** argv) {
  using gs::report::ReportConfig;
  const gs::StageSpec spec{"report",
                           "one self-contained HTML page (WORK/report/index.html) from every "
                           "stage's qa.json and artifacts, with plots and thresholds marked",
                           /*needs_session=*/false};
  // The runtime parses --session for every stage; the report takes it when
  // given (for the ground truth) and reads it back from the parsed options.
  CLI::App* app = nullptr;
  return gs::run_stage<ReportConfig>(
      argc, argv, spec,
      [&](const ReportConfig& config, gs::StageContext& ctx) {
        const CLI::Option* opt = app->get_option("--session");
        const std::string session = opt->count() ? opt->results().front() : std::string();
        gs::report::run(config, ctx, session);
      },
      [&](CLI::App& a) {
        app = &a;
        a.get_option("--session")
            ->description("recorded session (optional): its ground truth is drawn beside the "
                          "trajectories");
        a.footer(
            "Reads WORK/*/qa.json and WORK/*/floor_*.qa.json, WORK/*/trajectory.tum,\n"
            "WORK/odometry/scans.csv, WORK/evaluate/ate.json, assemble-map's quality.rasters,\n"
            "WORK/loop-close/loops.json and WORK/keyframe-export/keyframes.json; a section whose\n"
            "input is absent says so. Thresholds past which a figure is marked: report.* (see\n"
            "--print-config). Formats: stages/report/report.hpp.");
      });
}
