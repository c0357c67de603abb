// groundslam-evaluate: ATE and RPE against ground truth.
//   groundslam-evaluate --session DIR --work DIR [--json]        every WORK/*/trajectory.tum
//   groundslam-evaluate --reference FILE --estimate FILE [--format tum|kitti|auto] [--json]
#include <CLI/CLI.hpp>
#include <cstring>
#include <iostream>

#include "stages/evaluate/evaluate.hpp"

namespace {

bool has_option(int argc, char** argv, const char* name) {
  const size_t n = std::strlen(name);
  for (int i = 1; i < argc; ++i)
    if (std::strncmp(argv[i], name, n) == 0 && (argv[i][n] == '\0' || argv[i][n] == '=')) return true;
  return false;
}

void print(const gs::evaluate::Evaluation& ev, bool as_json) {
  if (as_json)
    std::cout << gs::evaluate::to_json(ev).dump(2) << "\n";
  else
    std::cout << gs::evaluate::table(ev);
}

}  // namespace

int main(int argc, char** argv) {
  using gs::evaluate::EvaluateConfig;
  const char* summary =
      "absolute trajectory error (the paper's Tables III-VI, after an SE(3) alignment over all "
      "frames) and KITTI's relative error, against ground truth";
  std::string reference, estimate, format = "auto";
  bool as_json = false;

  // Two files: no session, no work dir, nothing written.
  if (has_option(argc, argv, "--reference")) {
    const gs::StageSpec spec{"evaluate", summary, false, false, false};
    return gs::run_stage<EvaluateConfig>(
        argc, argv, spec,
        [&](const EvaluateConfig& config, gs::StageContext&) {
          print(gs::evaluate::run_files(config, reference, estimate, format), as_json);
        },
        [&](CLI::App& app) {
          app.add_option("--reference", reference, "reference (ground-truth) trajectory file")->required();
          app.add_option("--estimate", estimate, "estimated trajectory file")->required();
          app.add_option("--format", format,
                         "tum (matched by stamp) | kitti (line by line) | auto (by column count)")
              ->check(CLI::IsMember({"tum", "kitti", "auto"}));
          app.add_flag("--json", as_json, "print the result as JSON, full precision");
        });
  }

  const gs::StageSpec spec{"evaluate", summary};
  return gs::run_stage<EvaluateConfig>(
      argc, argv, spec,
      [&](const EvaluateConfig& config, gs::StageContext& ctx) {
        print(gs::evaluate::run(config, ctx), as_json);
      },
      [&](CLI::App& app) {
        app.add_flag("--json", as_json, "print ate.json's content instead of the table (full precision)");
        app.footer(
            "Two trajectory files instead of a work dir (no --session or --work):\n"
            "  groundslam-evaluate --reference FILE --estimate FILE [--format tum|kitti|auto] [--json]\n"
            "TUM files are matched by nearest stamp (evaluate.match_tolerance_s), KITTI files line by line.");
      });
}
