// groundslam-info --session DIR [--json]: what a recording holds.
#include <CLI/CLI.hpp>
#include <iostream>

#include "pipeline/errors.hpp"
#include "pipeline/runtime.hpp"
#include "stages/info/info.hpp"

int main(int argc, char** argv) {
  bool as_json = false;
  return gs::run_stage<gs::info::InfoConfig>(
      argc, argv, {"info", "what a recording holds: scans, rates, points, sensors, gaps", true, false},
      [&](const gs::info::InfoConfig& config, gs::StageContext& ctx) {
        const auto session = gs::io::open_session(ctx.session);
        const auto facts = gs::info::describe(session, config);
        std::cout << (as_json ? facts.dump(2) + "\n" : gs::info::to_text(facts)) << std::flush;
        if (facts["bad_scans"].get<size_t>() > 0)
          throw gs::InputError(ctx.session, std::to_string(facts["bad_scans"].get<size_t>()) +
                                                " scan(s) cannot be read (listed above)");
      },
      [&](CLI::App& app) { app.add_flag("--json", as_json, "print the facts as JSON"); });
}
