#include "pipeline/runtime.hpp"

#include <omp.h>

#include <CLI/CLI.hpp>
#include <chrono>
#include <cstdlib>
#include <ctime>
#include <iostream>

#include "pipeline/errors.hpp"
#include "pipeline/files.hpp"
#include "pipeline/log.hpp"
#include "pipeline/parallel.hpp"

#ifndef GROUNDSLAM_CONFIG_DIR
#define GROUNDSLAM_CONFIG_DIR "config"
#endif
#ifndef GROUNDSLAM_VERSION
#define GROUNDSLAM_VERSION "0.0.0"
#endif

namespace gs {
namespace fs = std::filesystem;

fs::path StageContext::artifact(const std::string& suffix) const {
  return out / (floor ? "floor_" + std::to_string(*floor) + "." + suffix : suffix);
}

fs::path config_dir() {
  if (const char* dir = std::getenv("GROUNDSLAM_CONFIG_DIR")) return dir;
  return GROUNDSLAM_CONFIG_DIR;
}

fs::path default_profile(const fs::path& session) {
  if (fs::exists(session / "times.txt") && fs::is_directory(session / "velodyne"))
    return config_dir() / "kitti.yaml";
  return {};
}

static std::string utc_now() {
  std::time_t now = std::time(nullptr);
  char buf[32];
  std::strftime(buf, sizeof buf, "%Y-%m-%dT%H:%M:%SZ", std::gmtime(&now));
  return buf;
}

int run_stage(int argc, char** argv, const StageSpec& spec, const ConfigHooks& hooks,
              const std::function<void(StageContext&)>& body,
              const std::function<void(CLI::App&)>& add_options) {
  CLI::App app{"groundslam-" + spec.name + ": " + spec.summary};
  std::string session, work, config_file, log_level = "info";
  std::vector<std::string> sets;
  int threads = 0, floor = -1;
  bool print_config = false;
  // --session and --work are accepted by every stage (the make rules pass
  // them alike) and required where the stage needs them, except with
  // --print-config.
  app.add_option("--session", session,
                 std::string("recorded session: a native session folder or a KITTI sequence folder") +
                     (spec.needs_session ? " (required)" : " (unused by this stage)"));
  app.add_option("--work", work,
                 spec.needs_work ? "work dir: one folder per stage; this stage writes WORK/" + spec.name + "/ (required)"
                                 : "work dir (unused by this stage)");
  app.add_option("--config", config_file,
                 "YAML config, one section per stage (default: config/kitti.yaml for KITTI "
                 "folders, the built-in defaults otherwise)");
  app.add_option("--set", sets, "override one config key: key=value (repeatable; typed and checked)");
  app.add_option("--threads", threads, "worker threads (default: all cores)")->check(CLI::NonNegativeNumber);
  app.add_option("--log-level", log_level, "debug | info | warn | error | quiet");
  app.add_flag("--print-config", print_config, "print the effective config as YAML and exit");
  if (spec.per_floor)
    app.add_option("--floor", floor, "run for floor K only (writes floor_K.*)")->check(CLI::NonNegativeNumber);
  if (add_options) add_options(app);

  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e) == 0 ? kExitOk : kExitUsage;
  }

  log::set_prefix(spec.name);
  const auto wall_start = std::chrono::steady_clock::now();
  const double cpu_start = cpu_seconds();
  // WORK/<stage>/[floor_K.]error.txt: the error that stopped the last run,
  // for make map's summary (removed when a run starts).
  fs::path error_file;
  const auto fail = [&](int code, const std::string& message) {
    log::error(message);
    if (!error_file.empty()) {
      try {
        write_file_atomic(error_file, strf("exit %d: %s\n", code, message.c_str()));
      } catch (const std::exception&) {
      }
    }
    return code;
  };
  try {
    log::set_level(log::parse_level(log_level));
    config::Source source{config_file, sets};
    if (source.file.empty() && !session.empty()) source.file = default_profile(session);
    hooks.load(source);
    if (print_config) {
      std::cout << hooks.yaml();
      return kExitOk;
    }
    if (spec.needs_session && session.empty()) throw ConfigError("--session is required (see --help)");
    if (spec.needs_work && work.empty()) throw ConfigError("--work is required (see --help)");

    StageContext ctx{session, work, {}, std::nullopt, 1, Qa(spec.name)};
    if (floor >= 0) ctx.floor = floor;
    if (spec.needs_session) {
      if (!fs::is_directory(session)) throw InputError(session, "session folder does not exist");
      ctx.session = fs::absolute(session).lexically_normal();
    }
    ctx.threads = threads > 0 ? threads : omp_get_num_procs();
    omp_set_num_threads(ctx.threads);
    parallel::set_threads(ctx.threads);  // the ICP's loops (pipeline/parallel.hpp)

    fs::path qa_path;
    if (spec.needs_work) {
      ctx.work = fs::absolute(work).lexically_normal();
      ctx.out = ctx.work / spec.name;
      create_folder(ctx.out);
      if (const size_t stale = remove_stale_temporaries(ctx.out))
        log::info(strf("removed %zu temporary file(s) a killed run left in %s", stale, ctx.out.c_str()));
      qa_path = ctx.artifact("qa.json");
      error_file = ctx.artifact("error.txt");
      fs::remove(error_file);
      // The QA file is the stage's done-marker: gone until this run succeeds.
      std::error_code ec;
      fs::remove(qa_path, ec);
      if (ec) throw InputError(qa_path, "cannot remove the previous run's QA file: " + ec.message());
      write_file_atomic(ctx.artifact("config.yaml"), hooks.yaml());
    }
    ctx.qa.doc()["started_at"] = utc_now();
    ctx.qa.doc()["version_groundslam"] = GROUNDSLAM_VERSION;
    ctx.qa.doc()["config"] = hooks.json();
    ctx.qa.doc()["config_file"] = source.file.empty() ? "" : fs::absolute(source.file).string();
    ctx.qa.doc()["threads"] = ctx.threads;
    if (ctx.floor) ctx.qa.doc()["floor"] = *ctx.floor;

    body(ctx);

    const double wall = std::chrono::duration<double>(std::chrono::steady_clock::now() - wall_start).count();
    ctx.qa.doc()["status"] = "ok";
    ctx.qa.doc()["timing"] = {{"wall_s", wall}, {"cpu_s", cpu_seconds() - cpu_start}};
    ctx.qa.doc()["peak_rss_mib"] = peak_rss_mib();
    if (spec.needs_work) write_file_atomic(qa_path, ctx.qa.doc().dump(2) + "\n");
    log::info(strf("done in %.2f s", wall));
    return kExitOk;
  } catch (const ConfigError& e) {
    return fail(kExitUsage, e.what());
  } catch (const InputError& e) {
    return fail(kExitBadInput, e.what());
  } catch (const UnreliableError& e) {
    return fail(kExitUnreliable, e.what());
  } catch (const fs::filesystem_error& e) {
    // The system refused a file operation: permissions, a read-only or full
    // disk are the environment's problem (exit 3), anything else ours.
    const std::errc c = std::errc(e.code().value());
    const bool environment = c == std::errc::permission_denied || c == std::errc::read_only_file_system ||
                             c == std::errc::no_space_on_device || c == std::errc::operation_not_permitted;
    return fail(environment ? kExitBadInput : kExitInternal,
                std::string(environment ? "" : "internal error: ") + e.what());
  } catch (const std::exception& e) {
    return fail(kExitInternal, std::string("internal error: ") + e.what());
  }
}

}  // namespace gs
